"""What a decoded log is made of, for the modules that read one: :class:`MessageTable` (the
columns of one message type) and :class:`LogTables` (what a per-vehicle view needs of a log).

Its own module so that :mod:`gcs_ptpf.tlog.vehicle` depends on these, not on the reader that
builds them: the reader imports the vehicle view (``TelemetryLog.vehicle``), never the reverse.
"""

from __future__ import annotations

from collections.abc import Set
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.tlog.framing import Frames


@dataclass(frozen=True)
class MessageTable:
    """All decoded messages of one type (optionally of one system), one row per message."""

    name: str
    msgid: int
    record: NDArray[np.int64]  # index of each row's record in ``TelemetryLog.frames``
    time_us: NDArray[np.int64]  # tlog stamp (wall clock of the writer), microseconds
    sysid: NDArray[np.uint8]
    compid: NDArray[np.uint8]
    columns: dict[str, NDArray[Any]]
    decoder: str  # "native" or "pymavlink"

    def __len__(self) -> int:
        return len(self.record)

    def __getitem__(self, field: str) -> NDArray[Any]:
        try:
            return self.columns[field]
        except KeyError:
            raise KeyError(f"{self.name} has no field {field!r}; fields: {self.fields}") from None

    def __contains__(self, field: object) -> bool:
        return field in self.columns

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self.columns)

    def select(self, rows: NDArray[np.bool_] | NDArray[np.intp]) -> MessageTable:
        """The rows picked by a boolean mask or an index array."""
        return MessageTable(
            name=self.name,
            msgid=self.msgid,
            record=self.record[rows],
            time_us=self.time_us[rows],
            sysid=self.sysid[rows],
            compid=self.compid[rows],
            columns={k: v[rows] for k, v in self.columns.items()},
            decoder=self.decoder,
        )


class LogTables(Protocol):
    """The part of a :class:`~gcs_ptpf.tlog.reader.TelemetryLog` a per-vehicle view reads."""

    @property
    def name(self) -> str: ...

    @property
    def frames(self) -> Frames: ...

    @property
    def gcs_sysids(self) -> Set[int]: ...

    @property
    def systems(self) -> list[int]: ...

    @property
    def start_us(self) -> int: ...

    def table(self, name_or_id: str | int, sysid: int | None = None,
              compid: int | None = None) -> MessageTable: ...
