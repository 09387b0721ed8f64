"""Synthetic swarm logs, fast: a vectorised MAVLink 2 encoder and a tlog generator.

Used by the benchmark (a 1-hour, 6-vehicle, 50 Hz log of about 2.2 million messages in a few
seconds) and by tests that need multi-vehicle logs. Packets are encoded exactly as pymavlink
encodes them (little-endian payload in wire order, trailing zero bytes of the payload truncated,
CRC-16/MCRF4XX with CRC_EXTRA); the tests check that against pymavlink.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.crc import crc16_columns
from gcs_ptpf.tlog.dialect import MessageSpec, msgid_of, specs
from gcs_ptpf.tlog.framing import HEADER_V2, MAGIC_V2, STAMP_BYTES


def encode_v2(
    spec: MessageSpec,
    values: NDArray,
    sysid: NDArray[np.uint8] | int,
    compid: NDArray[np.uint8] | int,
    seq: NDArray[np.uint8] | int,
) -> tuple[NDArray[np.uint8], NDArray[np.int64]]:
    """MAVLink 2 packets for ``values`` (a structured array of ``spec.dtype``).

    Returns ``(packets, lengths)``: an ``(n, 10 + length + 2)`` byte matrix, each row a packet
    left-aligned and zero-padded, and each packet's true length after zero-truncation.
    """
    n = len(values)
    length = spec.length
    payload = np.ascontiguousarray(values, dtype=spec.dtype).view(np.uint8).reshape(n, length)
    nonzero = payload != 0
    # Truncate trailing zeros but keep at least one payload byte (MAVLink 2 rule).
    last = length - np.argmax(nonzero[:, ::-1], axis=1)
    plen = np.where(nonzero.any(axis=1), last, 1).astype(np.int64)
    width = HEADER_V2 + length + 2
    out = np.zeros((n, width), dtype=np.uint8)
    out[:, 0] = MAGIC_V2
    out[:, 1] = plen
    out[:, 4] = seq
    out[:, 5] = sysid
    out[:, 6] = compid
    out[:, 7] = spec.msgid & 0xFF
    out[:, 8] = (spec.msgid >> 8) & 0xFF
    out[:, 9] = (spec.msgid >> 16) & 0xFF
    cols = np.arange(length)[None, :]
    out[:, HEADER_V2 : HEADER_V2 + length] = np.where(cols < plen[:, None], payload, 0)
    extra = np.full(n, spec.crc_extra, dtype=np.uint8)
    rows_all = np.arange(n)
    for pl in np.unique(plen):
        rows = rows_all[plen == pl]
        covered = np.ascontiguousarray(out[rows, 1 : HEADER_V2 + int(pl)].T)
        crc = crc16_columns(covered, extra[rows])
        out[rows, HEADER_V2 + int(pl)] = crc & 0xFF
        out[rows, HEADER_V2 + int(pl) + 1] = crc >> 8
    return out, HEADER_V2 + plen + 2


def tlog_bytes(
    stamps_us: NDArray[np.int64], packets: NDArray[np.uint8], lengths: NDArray[np.int64]
) -> bytes:
    """Records (stamp + packet) concatenated; ``packets`` rows are left-aligned and padded."""
    n, width = packets.shape
    rec = np.zeros((n, STAMP_BYTES + width), dtype=np.uint8)
    rec[:, :STAMP_BYTES] = stamps_us.astype(">u8").view(np.uint8).reshape(n, STAMP_BYTES)
    rec[:, STAMP_BYTES:] = packets
    keep = np.arange(STAMP_BYTES + width)[None, :] < (STAMP_BYTES + lengths)[:, None]
    return rec[keep].tobytes()


@dataclass
class SynthInfo:
    """What a synthetic log holds."""

    path: Path
    records: int
    bytes: int
    counts: dict[str, int] = field(default_factory=dict)
    vehicles: list[int] = field(default_factory=list)


def _values(name: str, n: int) -> NDArray:
    return np.zeros(n, dtype=specs()[msgid_of(name)].dtype)


def synthesise_swarm_log(
    path: str | Path,
    *,
    vehicles: int = 6,
    duration_s: float = 3600.0,
    rate_hz: float = 50.0,
    heartbeat_hz: float = 1.0,
    setpoints: bool = True,
    gcs_sysid: int = 255,
    gcs_compid: int = 190,
    start_us: int = 1_700_000_000_000_000,
    seed: int = 0,
    chunk: int = 1 << 18,
) -> SynthInfo:
    """Write a swarm flight: per vehicle LOCAL_POSITION_NED at ``rate_hz`` and a PX4 OFFBOARD
    HEARTBEAT at ``heartbeat_hz``; from the GCS a HEARTBEAT and, with ``setpoints``,
    SET_POSITION_TARGET_LOCAL_NED to every vehicle at ``rate_hz``.

    Vehicle ``k`` (sysid ``k + 1``) flies a 20 m circle at 10 m altitude with a slow vertical
    wobble; its messages arrive 2-10 ms late, batched to 10 ms (bursty stamps). Setpoints lead
    the reported position by one period. Deterministic for a given ``seed``.
    """
    rng = np.random.default_rng(seed)
    p = Path(path)
    msgs: list[dict] = []  # one dict of parallel arrays per (type, source)
    n_pos = int(duration_s * rate_hz)
    n_hb = int(duration_s * heartbeat_hz)
    t_pos = np.arange(n_pos) / rate_hz
    t_hb = np.arange(n_hb) / heartbeat_hz
    for k in range(vehicles):
        sysid = k + 1
        boot0 = 30.0 + 7.0 * k  # each vehicle booted at a different time before the log
        phase = 2 * np.pi * k / max(vehicles, 1)
        w = 2 * np.pi / 60.0
        lp = _values("LOCAL_POSITION_NED", n_pos)
        lp["time_boot_ms"] = np.round((boot0 + t_pos) * 1000).astype(np.uint32)
        lp["x"] = 20 * np.cos(w * t_pos + phase)
        lp["y"] = 20 * np.sin(w * t_pos + phase)
        lp["z"] = -10 - 0.5 * np.sin(0.3 * t_pos + phase) + rng.normal(0, 0.01, n_pos)
        lp["vx"] = -20 * w * np.sin(w * t_pos + phase)
        lp["vy"] = 20 * w * np.cos(w * t_pos + phase)
        lp["vz"] = -0.15 * np.cos(0.3 * t_pos + phase) + rng.normal(0, 0.01, n_pos)
        delay = 0.002 + rng.exponential(0.004, n_pos)
        msgs.append(
            dict(
                name="LOCAL_POSITION_NED", values=lp, sysid=sysid, compid=1, send=t_pos, delay=delay
            )
        )
        hb = _values("HEARTBEAT", n_hb)
        hb["custom_mode"] = 6 << 16  # PX4 OFFBOARD
        hb["type"], hb["autopilot"], hb["base_mode"] = 2, 12, 0x81 | 0x1C
        hb["system_status"], hb["mavlink_version"] = 4, 3
        msgs.append(
            dict(
                name="HEARTBEAT",
                values=hb,
                sysid=sysid,
                compid=1,
                send=t_hb + 0.013 * k,
                delay=0.002 + rng.exponential(0.004, n_hb),
            )
        )
        if setpoints:
            sp = _values("SET_POSITION_TARGET_LOCAL_NED", n_pos)
            tn = t_pos + 1 / rate_hz
            sp["time_boot_ms"] = np.round(t_pos * 1000).astype(np.uint32)
            sp["x"], sp["y"] = 20 * np.cos(w * tn + phase), 20 * np.sin(w * tn + phase)
            sp["z"] = -10 - 0.5 * np.sin(0.3 * tn + phase)
            sp["vx"], sp["vy"] = -20 * w * np.sin(w * tn + phase), 20 * w * np.cos(w * tn + phase)
            sp["vz"] = -0.15 * np.cos(0.3 * tn + phase)
            sp["afx"] = -20 * w * w * np.cos(w * tn + phase)
            sp["afy"] = -20 * w * w * np.sin(w * tn + phase)
            sp["type_mask"] = 0x0C00  # ignore yaw and yaw rate
            sp["target_system"], sp["target_component"], sp["coordinate_frame"] = sysid, 1, 1
            msgs.append(
                dict(
                    name="SET_POSITION_TARGET_LOCAL_NED",
                    values=sp,
                    sysid=gcs_sysid,
                    compid=gcs_compid,
                    send=t_pos + 0.001 * (k + 1),
                    delay=None,
                )
            )
    ghb = _values("HEARTBEAT", n_hb)
    ghb["type"], ghb["autopilot"], ghb["mavlink_version"] = 6, 8, 3
    msgs.append(
        dict(
            name="HEARTBEAT",
            values=ghb,
            sysid=gcs_sysid,
            compid=gcs_compid,
            send=t_hb + 0.5,
            delay=None,
        )
    )

    # Sequence numbers per source in send order; arrival stamps batched to 10 ms.
    seqs: dict[tuple[int, int], list[tuple[int, NDArray]]] = {}
    for i, m in enumerate(msgs):
        seqs.setdefault((m["sysid"], m["compid"]), []).append((i, m["send"]))
    for group in seqs.values():
        send = np.concatenate([s for _, s in group])
        owner = np.concatenate([np.full(len(s), i) for i, s in group])
        order = np.argsort(send, kind="stable")
        seq = np.empty(len(send), dtype=np.int64)
        seq[order] = np.arange(len(send)) % 256
        for i, _ in group:
            msgs[i]["seq"] = seq[owner == i].astype(np.uint8)
    for m in msgs:
        arrival = (
            m["send"] if m["delay"] is None else np.ceil((m["send"] + m["delay"]) / 0.01) * 0.01
        )
        m["stamp"] = start_us + np.round(arrival * 1e6).astype(np.int64)

    stamps = np.concatenate([m["stamp"] for m in msgs])
    which = np.concatenate([np.full(len(m["stamp"]), i) for i, m in enumerate(msgs)])
    row = np.concatenate([np.arange(len(m["stamp"])) for m in msgs])
    order = np.argsort(stamps, kind="stable")
    counts: dict[str, int] = {}
    for m in msgs:
        counts[m["name"]] = counts.get(m["name"], 0) + len(m["stamp"])
    total = 0
    with open(p, "wb") as f:
        for lo in range(0, len(order), chunk):
            sel = order[lo : lo + chunk]
            width = max(HEADER_V2 + specs()[msgid_of(m["name"])].length + 2 for m in msgs)
            pkts = np.zeros((len(sel), width), dtype=np.uint8)
            lens = np.zeros(len(sel), dtype=np.int64)
            for i, m in enumerate(msgs):
                pick = np.flatnonzero(which[sel] == i)
                if not len(pick):
                    continue
                r = row[sel[pick]]
                spec = specs()[msgid_of(m["name"])]
                enc, ln = encode_v2(spec, m["values"][r], m["sysid"], m["compid"], m["seq"][r])
                pkts[pick, : enc.shape[1]] = enc
                lens[pick] = ln
            data = tlog_bytes(stamps[sel], pkts, lens)
            f.write(data)
            total += len(data)
    return SynthInfo(p, len(order), total, counts, list(range(1, vehicles + 1)))
