"""Fuzz: >= 100 000 random and mutated frames through the generated unpack/check C under ASan+UBSan.

The verdict of every frame is compared with an oracle that shares no code with the C or with
codegen.canbus.e2e: cantools decodes the DBC text, the CRC comes from polynomial division, and
the counter rule is re-implemented here. No frame the oracle calls bad may be accepted.
"""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import cantools
import numpy as np
import pytest

from codegen.canbus import dbc, frames
from codegen.params import load

from can_common import crc8_p01_by_division

N_FRAMES = 120_000
HERE = Path(__file__).parent


def _cc() -> str:
    for cc in ("clang", "gcc"):
        if shutil.which(cc):
            return cc
    pytest.fail("no C compiler: install gcc or clang (scripts/setup.sh)", pytrace=False)


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    d = tmp_path_factory.mktemp("canfuzz")
    net = dbc.network(load(None))
    for name, data in frames.frame_sources(net).items():
        (d / name).write_bytes(data)
    (d / "suspension.dbc").write_text(dbc.dbc_text(net))
    exe = d / "fuzz"
    cmd = [_cc(), *frames.CFLAGS_STRICT, "-O1", "-g", "-fsanitize=address,undefined",
           "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-I", str(d), "-o", str(exe),
           str(HERE / "can_fuzz_harness.c"), str(d / "susp_can.c"), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(f"cannot build the sanitized harness (install clang/gcc with libasan, libubsan): "
                    f"{r.stderr[-800:]}", pytrace=False)
    return net, d, exe


def _frames(net, rng):
    """(id, dlc, data8) records: pure noise, valid frames, and valid frames with one mutation."""
    db = dbc.database(net)
    msgs = net.messages
    recs = []
    counters = {m.frame_id: 0 for m in msgs}
    for i in range(N_FRAMES):
        m = msgs[i % 3]
        kind = rng.integers(0, 6)
        if kind == 0:                                    # noise on a network ID
            recs.append((m.frame_id, int(rng.integers(0, 9)), rng.bytes(8)))
            continue
        if kind == 1:                                    # noise on any ID
            recs.append((int(rng.integers(0, 0x800)), int(rng.integers(0, 16)), rng.bytes(8)))
            continue
        # a valid frame, next counter
        cm = db.get_message_by_frame_id(m.frame_id)
        raw = {}
        for s in m.signals:
            lo, hi = frames.raw_limits(s)
            raw[s.name] = int(rng.integers(lo, hi + 1))
            if s.choices:
                raw[s.name] = int(rng.integers(0, 3))
        raw["AliveCounter"] = counters[m.frame_id]
        raw["Crc"] = 0
        data = bytearray(cm.encode(raw, scaling=False, strict=False))
        data[0] = crc8_p01_by_division(m.data_id, bytes(data[1:]))
        dlc = m.dlc
        if kind == 3:                                    # flip 1..3 random bits
            for _ in range(int(rng.integers(1, 4))):
                bit = int(rng.integers(0, 8 * m.dlc))
                data[bit // 8] ^= 1 << (bit % 8)
        elif kind == 4:                                  # counter replay or jump, CRC fixed up
            data[1] = (data[1] & 0xF0) | int(rng.integers(0, 16))
            data[0] = crc8_p01_by_division(m.data_id, bytes(data[1:]))
        elif kind == 5:                                  # wrong DLC
            dlc = int(rng.choice([d for d in range(0, 9) if d != m.dlc]))
        if kind == 2 or rng.random() < 0.5:
            counters[m.frame_id] = (counters[m.frame_id] + 1) % 15
        recs.append((m.frame_id, dlc, bytes(data) + bytes(8 - len(data))))
    return recs


def _oracle(net, recs):
    db = cantools.database.load_string(dbc.dbc_text(net), database_format="dbc")
    spec = {m.frame_id: m for m in net.messages}
    last: dict[int, int | None] = {i: None for i in spec}
    out = []
    for ident, dlc, data8 in recs:
        m = spec.get(ident)
        if m is None:
            out.append(0xFF)
            continue
        data = data8[:min(dlc, 8)]
        if dlc != m.dlc:
            out.append(4)
            continue
        if data[0] != crc8_p01_by_division(m.data_id, data[1:]):
            out.append(3)
            continue
        ctr = data[1] & 0x0F
        if ctr == 15:
            out.append(5)
            continue
        cm = db.get_message_by_frame_id(ident)
        used = 0
        for s in cm.signals:
            used |= ((1 << s.length) - 1) << s.start
        if int.from_bytes(data, "little") & ~used:
            out.append(7)
            continue
        phys = cm.decode(data, decode_choices=False)
        bad = False
        for s in cm.signals:
            if s.scale != 1 or s.offset != 0:
                tol = 1e-6 * s.scale   # a millionth of one raw step: only the float rounding of min/max x scale
                bad |= not (s.minimum - tol <= phys[s.name] <= s.maximum + tol)
            if s.choices and s.choices.get(int(phys[s.name])) == "INVALID":
                bad = True
        if bad:
            out.append(7)
            continue
        if last[ident] is None:
            last[ident] = ctr
            out.append(6)
            continue
        delta = (ctr - last[ident]) % 15
        if delta == 0:
            out.append(1)
            continue
        last[ident] = ctr
        out.append(0 if delta <= net.max_delta_counter else 2)
    return np.array(out, dtype=np.uint8)


def test_random_frames_under_sanitizers_match_independent_oracle(harness):
    net, d, exe = harness
    rng = np.random.default_rng(20261213)
    recs = _frames(net, rng)
    assert len(recs) >= 100_000
    blob = b"".join(struct.pack("<IB", i, dl) + data for i, dl, data in recs)
    (d / "in.bin").write_bytes(blob)
    r = subprocess.run([str(exe), str(d / "in.bin"), str(d / "out.bin")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr
    got = np.frombuffer((d / "out.bin").read_bytes(), dtype=np.uint8)
    want = _oracle(net, recs)
    assert got.size == len(recs)
    accepted = (got == 0) | (got == 6)
    good = (want == 0) | (want == 6)
    assert not np.any(accepted & ~good), "a bad frame was accepted"
    np.testing.assert_array_equal(got, want)
    # the mix exercised every verdict
    assert set(np.unique(got)) >= {0, 1, 2, 3, 4, 5, 6, 7, 0xFF}
