"""Generated frame C against cantools on the same DBC text, strict builds, CRC and determinism."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess

import cantools
import numpy as np
import pytest

from codegen.canbus import dbc, e2e, frames
from codegen.params import load, override

from can_common import crc8_p01_by_division

P = load(None)


class Sensor(ctypes.Structure):
    _fields_ = [("alive_counter", ctypes.c_uint8), ("stroke", ctypes.c_double),
                ("body_velocity", ctypes.c_double)]


class Command(ctypes.Structure):
    _fields_ = [("alive_counter", ctypes.c_uint8), ("mode", ctypes.c_uint8), ("current_ref", ctypes.c_double),
                ("sensor_timeout", ctypes.c_uint8), ("degraded", ctypes.c_uint8),
                ("limit_active", ctypes.c_uint8), ("drive_fault", ctypes.c_uint8)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    cc = shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.fail("no C compiler: install gcc (scripts/setup.sh)", pytrace=False)
    d = tmp_path_factory.mktemp("canframes")
    net = dbc.network(P)
    for name, data in frames.frame_sources(net).items():
        (d / name).write_bytes(data)
    so = d / "libsusp_can.so"
    subprocess.run([cc, *frames.CFLAGS_STRICT, "-O2", "-fPIC", "-shared", "-o", str(so), str(d / "susp_can.c"),
                    "-lm"], check=True, capture_output=True)
    L = ctypes.CDLL(str(so))
    L.susp_can_susp_sensor_pack.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.POINTER(Sensor)]
    L.susp_can_susp_sensor_unpack.argtypes = [ctypes.POINTER(Sensor), ctypes.c_char_p, ctypes.c_size_t]
    L.susp_can_motor_command_pack.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.POINTER(Command)]
    L.susp_can_motor_command_unpack.argtypes = [ctypes.POINTER(Command), ctypes.c_char_p, ctypes.c_size_t]
    L.susp_can_crc8_sae_j1850.argtypes = [ctypes.c_char_p, ctypes.c_size_t]
    L.susp_can_crc8_sae_j1850.restype = ctypes.c_uint8
    L.susp_can_e2e_p01_crc.argtypes = [ctypes.c_uint16, ctypes.c_char_p, ctypes.c_size_t]
    L.susp_can_e2e_p01_crc.restype = ctypes.c_uint8
    db = cantools.database.load_string(dbc.dbc_text(net), database_format="dbc")
    return L, net, db, d


def test_crc_check_value_and_profile1_crc_agree_with_independent_division(lib):
    L, net, _, _ = lib
    assert L.susp_can_crc8_sae_j1850(b"123456789", 9) == 0x4B   # catalogue check value
    rng = np.random.default_rng(1)
    for _ in range(500):
        n = int(rng.integers(1, 9))
        data = rng.bytes(n)
        did = int(rng.integers(0, 0x10000))
        want = crc8_p01_by_division(did, data[1:])
        assert L.susp_can_e2e_p01_crc(did, data, n) == want == e2e.e2e_p01_crc(did, data)


def test_packed_sensor_and_command_decode_with_cantools(lib):
    L, net, db, _ = lib
    rng = np.random.default_rng(2)
    sm, cm = net.message("SuspSensor"), net.message("MotorCommand")
    s_st, s_v, s_i = sm.signal("Stroke"), sm.signal("BodyVelocity"), cm.signal("CurrentRef")
    buf = ctypes.create_string_buffer(8)
    for k in range(2000):
        # half inside the range, half beyond it (the encoder must saturate)
        span = 1.0 if k % 2 else 1.6
        st = float(rng.uniform(-span, span) * s_st.maximum)
        v = float(rng.uniform(-span, span) * s_v.maximum)
        f = Sensor(k % 15, st, v)
        assert L.susp_can_susp_sensor_pack(buf, 8, ctypes.byref(f)) == sm.dlc
        data = buf.raw[:sm.dlc]
        dec = db.decode_message(sm.frame_id, data)
        assert dec["AliveCounter"] == k % 15
        assert dec["Stroke"] == frames.quantise(s_st, st)
        assert dec["BodyVelocity"] == frames.quantise(s_v, v)
        assert s_st.minimum <= dec["Stroke"] <= s_st.maximum
        assert abs(dec["Stroke"] - min(max(st, s_st.minimum), s_st.maximum)) <= s_st.factor
        assert data[0] == crc8_p01_by_division(sm.data_id, data[1:])
        i_ref = float(rng.uniform(-span, span) * s_i.maximum)
        c = Command(k % 15, k % 3, i_ref, k & 1, (k >> 1) & 1, (k >> 2) & 1, (k >> 3) & 1)
        assert L.susp_can_motor_command_pack(buf, 8, ctypes.byref(c)) == cm.dlc
        dec = db.decode_message(cm.frame_id, buf.raw[:cm.dlc], decode_choices=False)
        assert dec["CurrentRef"] == frames.quantise(s_i, i_ref)
        assert (dec["Mode"], dec["SensorTimeout"], dec["Degraded"], dec["LimitActive"], dec["DriveFault"]) == \
            (k % 3, k & 1, (k >> 1) & 1, (k >> 2) & 1, (k >> 3) & 1)
    # NaN encodes as 0 (the in-range value nearest 0)
    c = Command(0, 0, math.nan, 0, 0, 0, 0)
    L.susp_can_motor_command_pack(buf, 8, ctypes.byref(c))
    assert db.decode_message(cm.frame_id, buf.raw[:cm.dlc])["CurrentRef"] == 0.0


def test_cantools_encoded_frames_unpack_in_c(lib):
    L, net, db, _ = lib
    rng = np.random.default_rng(3)
    sm = net.message("SuspSensor")
    msg = db.get_message_by_name("SuspSensor")
    for k in range(1000):
        st = float(rng.uniform(-0.99, 0.99) * sm.signal("Stroke").maximum)
        v = float(rng.uniform(-0.99, 0.99) * sm.signal("BodyVelocity").maximum)
        data = msg.encode({"Crc": 0, "AliveCounter": k % 15, "Stroke": st, "BodyVelocity": v})
        f = Sensor()
        assert L.susp_can_susp_sensor_unpack(ctypes.byref(f), data, len(data)) == 0
        dec = msg.decode(data)
        assert (f.stroke, f.body_velocity, f.alive_counter) == (dec["Stroke"], dec["BodyVelocity"], k % 15)
    assert L.susp_can_susp_sensor_unpack(ctypes.byref(Sensor()), bytes(5), 5) == -1


@pytest.fixture(scope="module")
def emission():
    from codegen import emit
    return emit.build(P, "S1")


@pytest.mark.parametrize("cc", ["gcc", "clang", "arm-none-eabi-gcc"])
def test_frame_and_node_logic_c_build_warning_free_on_host_and_cortex_m(tmp_path, cc, emission):
    from codegen.canbus.nodes import node_sources
    if shutil.which(cc) is None:
        pytest.fail(f"{cc} not installed: scripts/setup.sh installs gcc, clang, gcc-arm-none-eabi", pytrace=False)
    net = dbc.network(P)
    for name, data in node_sources(net, emission).items():
        (tmp_path / name).write_bytes(data)
    extra = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"] if cc.startswith("arm") else []
    from codegen.canbus.nodes import PORTABLE
    portable = list(PORTABLE)       # no OS: frame C, node logic and its frame steps go onto the ECUs
    assert "susp_step.c" in portable
    linux = [] if cc.startswith("arm") else ["can_socket.c", "susp_report.c", "susp_ecu_main.c",
                                             "susp_drive_main.c"]
    for src in portable + linux:
        r = subprocess.run([cc, *frames.CFLAGS_STRICT, *extra, "-O2", "-I", str(tmp_path), "-c", "-o",
                            str(tmp_path / (src + ".o")), str(tmp_path / src)], capture_output=True, text=True)
        assert r.returncode == 0, (src, r.stderr)


def test_generation_is_deterministic_and_follows_the_limits():
    a = frames.frame_sources(dbc.network(P))
    b = frames.frame_sources(dbc.network(load(None)))
    assert a == b
    p2 = override(P, "limits", umax=1500.0)
    c = frames.frame_sources(dbc.network(p2))
    assert c != a
    assert repr(1500.0 / P.motor.phi) in c["susp_can.h"].decode()
