"""The portable node logic (susp_nodes.c) on the host, with non-default timeouts (ctypes)."""

from __future__ import annotations

import ctypes
import shutil
import subprocess

import cantools
import pytest

from codegen import emit
from codegen.canbus import dbc, e2e
from codegen.canbus.frames import CFLAGS_STRICT
from codegen.canbus.nodes import node_sources
from codegen.params import load

P = load(None)
OPTS = {"cmd_timeout_cycles": 5, "sensor_hold_cycles": 2, "recover_cycles": 2}


@pytest.fixture(scope="module")
def nodes(tmp_path_factory):
    cc = shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.fail("no C compiler: install gcc (scripts/setup.sh)", pytrace=False)
    d = tmp_path_factory.mktemp("cannodes")
    net = dbc.network(P, **OPTS)
    em = emit.build(P, "S1")
    for name, data in node_sources(net, em).items():
        (d / name).write_bytes(data)
    so = d / "libnodes.so"
    srcs = ["susp_can.c", "susp_nodes.c", f"{em.prefix}_upper.c", f"{em.prefix}_current.c"]
    subprocess.run([cc, *CFLAGS_STRICT, "-O2", "-fPIC", "-shared", "-I", str(d), "-o", str(so),
                    *[str(d / s) for s in srcs], "-lm"], check=True, capture_output=True)
    L = ctypes.CDLL(str(so))
    vp, u8p = ctypes.c_void_p, ctypes.c_char_p
    L.susp_drive_init.argtypes = [vp]
    L.susp_drive_rx.argtypes = [vp, ctypes.c_uint32, u8p, ctypes.c_size_t]
    L.susp_drive_cycle.argtypes = [vp]
    L.susp_drive_sample.argtypes = [vp, ctypes.c_double, ctypes.c_double]
    L.susp_drive_sample.restype = ctypes.c_double
    L.susp_drive_status.argtypes = [vp, ctypes.c_double, u8p, ctypes.c_size_t]
    L.susp_ecu_init.argtypes = [vp, ctypes.c_uint8]
    L.susp_ecu_rx.argtypes = [vp, ctypes.c_uint32, u8p, ctypes.c_size_t]
    L.susp_ecu_cycle.argtypes = [vp, u8p, ctypes.c_size_t]
    db = cantools.database.load_string(dbc.dbc_text(net))
    return L, net, db


def _frame(db, net, name, counter, **values):
    m = db.get_message_by_name(name)
    sig = {s.name: 0 for s in m.signals} | values | {"AliveCounter": counter, "Crc": 0}
    return e2e.protect(net.message(name).data_id, m.encode(sig), counter)


def test_drive_timeout_and_recovery_follow_the_configured_cycles(nodes):
    L, net, db = nodes
    st = ctypes.create_string_buffer(1 << 16)
    L.susp_drive_init(st)
    out = ctypes.create_string_buffer(8)
    states = []
    valid = [True] * 10 + [False] * 8 + [True] * 5
    ctr = 0
    for k, ok in enumerate(valid):
        if ok:
            f = _frame(db, net, "MotorCommand", ctr, Mode=0, CurrentRef=2.0)
            L.susp_drive_rx(st, 0x111, f, len(f))
        ctr = (ctr + 1) % 15
        L.susp_drive_cycle(st)
        L.susp_drive_sample(st, 0.0, 0.1)
        n = L.susp_drive_status(st, 48.0, out, 8)
        states.append(db.decode_message(0x121, out.raw[:n], decode_choices=False))
    mode = [s["DriveState"] for s in states]
    # 5 cycles without a command: ACTIVE for 4 (held), SAFE from the 5th; 2 valid frames to recover
    assert mode[:14] == [0] * 14 and mode[14:19] == [2] * 5 and mode[19:] == [0] * 4
    assert [s["FaultCmdTimeout"] for s in states][14:19] == [1] * 5
    assert states[9]["CurrentMeasured"] == 0.0 and states[9]["BusVoltage"] == 48.0


def test_drive_regen_only_clamps_motoring_references(nodes):
    L, net, db = nodes
    st = ctypes.create_string_buffer(1 << 16)
    L.susp_drive_init(st)
    out = ctypes.create_string_buffer(8)
    f = _frame(db, net, "MotorCommand", 0, Mode=1, CurrentRef=3.0)
    L.susp_drive_rx(st, 0x111, f, len(f))
    L.susp_drive_cycle(st)
    u_motoring = L.susp_drive_sample(st, 0.0, +0.2)     # i_ref v > 0: clamped to 0 -> U = 0
    n = L.susp_drive_status(st, 48.0, out, 8)
    assert u_motoring == 0.0 and db.decode_message(0x121, out.raw[:n])["RegenClamp"] == 1
    L.susp_drive_sample(st, 0.0, -0.2)                  # i_ref v < 0: follows the reference:
    u_regen = L.susp_drive_sample(st, 0.0, -0.2)        # the integral of -3 A error drives U > 0
    n = L.susp_drive_status(st, 48.0, out, 8)
    assert u_regen > 0.0 and db.decode_message(0x121, out.raw[:n])["RegenClamp"] == 0


def test_ecu_holds_then_degrades_after_configured_cycles(nodes):
    L, net, db = nodes
    st = ctypes.create_string_buffer(1 << 16)
    L.susp_ecu_init(st, 0)
    out = ctypes.create_string_buffer(8)
    cmds = []
    have = [True] * 5 + [False] * 4 + [True] * 4
    for k, ok in enumerate(have):
        if ok:
            f = _frame(db, net, "SuspSensor", k % 15, Stroke=0.01, BodyVelocity=0.05)
            L.susp_ecu_rx(st, 0x101, f, len(f))
        n = L.susp_ecu_cycle(st, out, 8)
        cmds.append(db.decode_message(0x111, out.raw[:n], decode_choices=False))
    i = [c["CurrentRef"] for c in cmds]
    assert [c["SensorTimeout"] for c in cmds][5:7] == [1, 1] and i[5] == i[6] == i[4]
    # degraded from the 3rd missing cycle; the 1st valid frame back (cycle 9) does not recover yet
    assert [c["Mode"] for c in cmds][7:10] == [2, 2, 2] and i[7:10] == [0.0] * 3
    assert cmds[10]["Mode"] == 0 and cmds[10]["Degraded"] == 0       # 2nd valid frame: recovered
    assert [c["AliveCounter"] for c in cmds] == [k % 15 for k in range(len(have))]
