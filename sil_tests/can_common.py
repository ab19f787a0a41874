"""Shared helpers of the CAN tests: an independent CRC, candump logs (python-can), one vcan session."""

from __future__ import annotations

import fcntl
import json
from pathlib import Path

import cantools


def crc8_p01_by_division(data_id: int, payload_wo_crc: bytes) -> int:
    """E2E profile-1 CRC by polynomial long division over GF(2) on one big integer.

    Independent of codegen.canbus.e2e (bitwise shift register): message bits M(x) =
    [DataID low, DataID high, payload], CRC = M(x) x^8 mod (x^8 + x^4 + x^3 + x^2 + 1); start value
    0 and no final XOR make this the plain remainder.
    """
    msg = bytes([data_id & 0xFF, data_id >> 8]) + bytes(payload_wo_crc)
    m = int.from_bytes(msg, "big") << 8
    poly = 0x11D
    for shift in range(m.bit_length() - 9, -1, -1):
        if m >> (shift + 8) & 1:
            m ^= poly << shift
    return m & 0xFF


def read_candump(path: Path) -> list[tuple[float, str, int, bytes]]:
    """(timestamp s, channel, ID, data) of a candump -L log, read by python-can's ``LogReader``
    (independent of the project's code; CAN FD lines included)."""
    import can
    with can.LogReader(str(path)) as reader:
        return [(float(m.timestamp), str(m.channel), m.arbitration_id, bytes(m.data))
                for m in reader if not m.is_error_frame]


def databases(workdir: Path):
    db = cantools.database.load_file(str(workdir / "suspension.dbc"))
    harness = cantools.database.load_file(str(workdir / "harness.dbc"))
    return db, harness


class SharedSession:
    """Run the scenarios once per test session, even across xdist workers (file lock + marker)."""

    def __init__(self, root: Path):
        self.root = root
        root.mkdir(parents=True, exist_ok=True)

    def get(self, make_bench, scenarios, run, collect):
        lock = self.root / "lock"
        with open(lock, "w") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                bench = make_bench(self.root / "bench")
                marker = self.root / "done.json"
                if marker.exists():
                    return bench, collect(bench, scenarios)
                results = run(bench, scenarios)
                marker.write_text(json.dumps({"n": len(results)}))
                return bench, results
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)
