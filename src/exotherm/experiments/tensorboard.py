"""TensorBoard event files without TensorFlow: scalar summaries, hand-encoded.

An event file is a sequence of TFRecords (``uint64 length, uint32 masked-crc32c(length),
data, uint32 masked-crc32c(data)``), each holding an ``Event`` protobuf.  Only what scalar
logging needs is encoded here: ``Event{wall_time=1, step=2, file_version=3, summary=5}``,
``Summary{value=1}``, ``Summary.Value{tag=1, simple_value=2}``.

The run's file (``tb/events.out.tfevents.0.exotherm``) holds one event per epoch with
every numeric progress.csv column of that epoch.  It is rewritten atomically from the
rows whenever progress.csv is, so it always agrees with progress.csv (also after a resume).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Any

from exotherm.rundir.atomic import atomic_write_bytes
from exotherm.rundir.layout import TB_EVENT_FILE as EVENT_FILE


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc_table()


def crc32c(data: bytes) -> int:
    c = 0xFFFFFFFF
    for b in data:
        c = _TABLE[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def _masked(data: bytes) -> int:
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def _varint(n: int) -> bytes:
    out = bytearray()
    n &= (1 << 64) - 1
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _len_field(field: int, payload: bytes) -> bytes:
    return _varint((field << 3) | 2) + _varint(len(payload)) + payload


def record(event: bytes) -> bytes:
    """One TFRecord around a serialised Event."""
    head = struct.pack("<Q", len(event))
    return head + struct.pack("<I", _masked(head)) + event + struct.pack("<I", _masked(event))


def file_version_event(wall_time: float) -> bytes:
    return b"\x09" + struct.pack("<d", wall_time) + _len_field(3, b"brain.Event:2")


def scalars_event(step: int, wall_time: float, scalars: dict[str, float]) -> bytes:
    values = b""
    for tag, v in scalars.items():
        val = _len_field(1, tag.encode("utf-8")) + b"\x15" + struct.pack("<f", float(v))
        values += _len_field(1, val)
    return (b"\x09" + struct.pack("<d", wall_time) + b"\x10" + _varint(int(step))
            + _len_field(5, values))


def row_record(row: dict[str, Any], step_key: str = "TotalEnvSteps") -> bytes:
    """The TFRecord of one progress.csv row (numeric, finite columns), at step ``row[step_key]``."""
    scalars = {k: float(v) for k, v in row.items()
               if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))}
    step = int(row.get(step_key) or 0)
    wall = float(row.get("Time/Total") or 0.0)
    return record(scalars_event(step, wall, scalars))


class EventWriter:
    """Keeps the encoded records of one run and rewrites its event file atomically."""

    def __init__(self, run: Path):
        self.path = Path(run) / EVENT_FILE
        self._head = record(file_version_event(0.0))
        self._records: list[bytes] = []

    def set_rows(self, rows: list[dict[str, Any]]) -> None:
        """Encode the rows not encoded yet (rows are only ever appended or cut back)."""
        del self._records[len(rows):]
        for row in rows[len(self._records):]:
            self._records.append(row_record(row))

    def write(self) -> None:
        atomic_write_bytes(self.path, self._head + b"".join(self._records))


def read_events(path: Path) -> list[tuple[int, dict[str, float]]]:
    """Decode (step, scalars) of an event file written here (checks every CRC); for tests."""
    data = Path(path).read_bytes()
    out, i = [], 0
    while i < len(data):
        (n,) = struct.unpack_from("<Q", data, i)
        if struct.unpack_from("<I", data, i + 8)[0] != _masked(data[i:i + 8]):
            raise ValueError("bad length CRC")
        ev = data[i + 12:i + 12 + n]
        if struct.unpack_from("<I", data, i + 12 + n)[0] != _masked(ev):
            raise ValueError("bad data CRC")
        i += 16 + n
        fields = _parse(ev)
        if 5 in fields:
            scalars = {}
            for v in _parse_all(fields[5][0], 1):
                f = _parse(v)
                scalars[f[1][0].decode()] = struct.unpack("<f", f[2][0])[0]
            out.append((fields.get(2, [0])[0], scalars))
    return out


def _read_varint(b: bytes, i: int) -> tuple[int, int]:
    n = shift = 0
    while True:
        x = b[i]
        i += 1
        n |= (x & 0x7F) << shift
        shift += 7
        if not x & 0x80:
            return n, i


def _parse(b: bytes) -> dict[int, list]:
    fields: dict[int, list] = {}
    i = 0
    while i < len(b):
        key, i = _read_varint(b, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _read_varint(b, i)
        elif wire == 1:
            v, i = b[i:i + 8], i + 8
        elif wire == 5:
            v, i = b[i:i + 4], i + 4
        else:
            n, i = _read_varint(b, i)
            v, i = b[i:i + n], i + n
        fields.setdefault(field, []).append(v)
    return fields


def _parse_all(b: bytes, field: int) -> list:
    return _parse(b).get(field, [])
