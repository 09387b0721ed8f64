"""MAVLink 1 and 2 frame constants, defined once: the fast codec (mavlink/wire.py), the link
(mavlink/link.py) and the tlog reader and writer (tlog/framing.py, tlog/writer.py) use these.

A frame is ``magic, len, [incompat, compat,] seq, sysid, compid, msgid, payload, crc[, sig]``;
the numbers are the MAVLink serialization spec's (mavlink.io/en/guide/serialization.html).
No imports: the tlog package reads it without loading pymavlink.
"""

MAGIC_V1 = 0xFE  # MAVLink 1 start-of-frame
MAGIC_V2 = 0xFD  # MAVLink 2 start-of-frame
HEADER_V1 = 6  # magic len seq sysid compid msgid
HEADER_V2 = 10  # magic len incompat compat seq sysid compid msgid (24 bit)
CRC_BYTES = 2
SIGNATURE_BYTES = 13  # MAVLink 2 signature: link id (1), timestamp (6), signature (6)
IFLAG_SIGNED = 0x01  # incompat_flags bit: the frame carries a signature
