"""The vehicle network: DBC content via cantools, scaling from the limits, bus load, E2E reference."""

from __future__ import annotations

import math

import cantools
import pytest

from codegen.canbus import dbc, e2e, frames
from codegen.errors import ConfigError
from codegen.params import load, override

P = load(None)


def test_dbc_parses_and_carries_cycle_times_data_ids_and_timeouts():
    net = dbc.network(P)
    db = cantools.database.load_string(dbc.dbc_text(net), database_format="dbc")
    names = {m.name for m in db.messages}
    assert names == {"SuspSensor", "MotorCommand", "MotorStatus"}
    for m in db.messages:
        assert m.cycle_time == 1                                   # ms at 1 kHz
        assert m.dbc.attributes["CycleTimeUs"].value == 1000
        assert m.dbc.attributes["E2E_Profile"].value == "P01"
        assert m.dbc.attributes["E2E_DataID"].value == net.message(m.name).data_id
        assert m.signal_tree[:2] == ["Crc", "AliveCounter"]
    cmd = db.get_message_by_name("MotorCommand")
    assert cmd.dbc.attributes["RxTimeoutCycles"].value == 3
    assert cmd.get_signal_by_name("Mode").choices[2] == "SAFE"
    assert {n.name for n in db.nodes} == {"SENSOR", "SUSP_ECU", "MOTOR_DRIVE"}
    harness = cantools.database.load_string(dbc.dbc_text(net, harness=True), database_format="dbc")
    assert {m.frame_id for m in harness.messages}.isdisjoint({m.frame_id for m in db.messages})


def test_signal_ranges_follow_the_configured_limits():
    p2 = override(override(P, "limits", hmax=0.05, umax=2000.0), "motor", supply_voltage=60.0)
    for prm in (P, p2):
        db = dbc.database(dbc.network(prm))
        i_max = prm.limits.umax / prm.motor.phi
        s = db.get_message_by_name("MotorCommand").get_signal_by_name("CurrentRef")
        assert (s.minimum, s.maximum) == (-i_max, i_max)
        assert s.scale * 32767 >= i_max > s.scale * 32767 / 2.5    # smallest nice factor
        st = db.get_message_by_name("SuspSensor").get_signal_by_name("Stroke")
        # decimal parameters through one product: a few ulps; approx's default rel 1e-6 is slack only
        assert st.maximum == pytest.approx(2 * prm.limits.hmax)
        bv = db.get_message_by_name("MotorStatus").get_signal_by_name("BusVoltage")
        # decimal parameters through one product: a few ulps; approx's default rel 1e-6 is slack only
        assert bv.maximum == pytest.approx(1.25 * prm.motor.supply_voltage)
    rate = override(P, "sampling", rate_upper=500.0, rate_lower=5000.0)
    db = dbc.database(dbc.network(rate))
    assert all(m.cycle_time == 2 for m in db.messages)


def test_nice_factor_is_the_smallest_covering_step():
    for span in (0.16, 2.09, 11.11, 22.2, 60.0, 1600.0, 1e-3):
        f = dbc.nice_factor(span, 32767)
        assert f * 32767 >= span
        mant = f / 10 ** math.floor(math.log10(f))
        assert round(mant, 9) in (1.0, 2.0, 2.5, 5.0)


def test_bus_load_worst_case_stuffing_matches_hand_count():
    # classic frame, 11-bit ID, n data bytes: 1 SOF + 11 ID + RTR + IDE + r0 + 4 DLC + 8n + 15 CRC
    # = 34 + 8n stuffable bits (at most one stuff bit per 4 after the first), then CRC delimiter,
    # ACK slot + delimiter, 7 EOF, 3 IFS = 13 bits.
    for n in range(9):
        stuffable = 1 + 11 + 1 + 1 + 1 + 4 + 8 * n + 15
        assert dbc.frame_bits_worst_case(n) == stuffable + (stuffable - 1) // 4 + 13
    assert dbc.frame_bits_worst_case(8) == 135                    # textbook value
    net = dbc.network(P)
    load_ = dbc.bus_load(net)
    expect = sum(dbc.frame_bits_worst_case(m.dlc) * 1000.0 for m in net.messages)
    # sums and quotients of small integers: equal to a few ulps; approx's default rel 1e-6 is slack only
    assert load_["bits_per_second"] == pytest.approx(expect)
    assert load_["load"][500_000] == pytest.approx(expect / 500e3)
    assert load_["load"][1_000_000] == pytest.approx(expect / 1e6)
    text = dbc.bus_load_report(net)
    assert "500 kbit/s" in text and "1000 kbit/s" in text


def test_bad_network_options_give_one_line_errors():
    with pytest.raises(ConfigError) as ei:
        dbc.network(P, cmd_timeout_cycles=0)
    assert "cmd_timeout_cycles" in str(ei.value) and "\n" not in str(ei.value)
    with pytest.raises(ConfigError):
        dbc.network(P, max_delta_counter=15)


def _autosar_crc8(data: bytes, start: int, first: bool) -> int:
    """Crc_CalculateCRC8 as the AUTOSAR CRC library specifies it (start/XOR 0xFF, chaining)."""
    crc = 0xFF if first else start ^ 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_profile1_crc_equals_the_chained_autosar_computation():
    for data_id in (0x0A01, 0x0A11, 0x0A21, 0x1234, 0xFFFF):
        for payload in (bytes(6), bytes(range(1, 9)), b"\xff" * 5):
            crc = _autosar_crc8(bytes([data_id & 0xFF]), 0xFF, False)     # E2E_P01 DATAID_BOTH
            crc = _autosar_crc8(bytes([data_id >> 8]), crc, False)
            crc = _autosar_crc8(payload[1:], crc, False)
            assert crc ^ 0xFF == e2e.e2e_p01_crc(data_id, payload)
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B


def test_counter_check_classifies_repeats_jumps_and_wraps():
    c = e2e.CounterCheck(max_delta=3)
    assert c.check(14) == e2e.INITIAL
    assert c.check(0) == e2e.OK           # wraps 14 -> 0 (15 is not a counter value)
    assert c.check(0) == e2e.REPEATED
    assert c.check(3) == e2e.OK           # two lost frames tolerated
    assert c.check(10) == e2e.JUMP        # resynchronises on it
    assert c.check(11) == e2e.OK
    assert c.check(15) == e2e.BAD_COUNTER_VALUE
    frame = e2e.protect(0x0A11, bytes(5), 4)
    assert e2e.check_frame(0x0A11, frame, 5, e2e.CounterCheck()) == e2e.INITIAL
    assert e2e.check_frame(0x0A12, frame, 5, e2e.CounterCheck()) == e2e.BAD_CRC   # other data ID
    assert e2e.check_frame(0x0A11, frame[:4], 5, e2e.CounterCheck()) == e2e.BAD_DLC


def test_python_encoder_saturates_and_rounds_half_to_even():
    s = dbc.network(P).message("MotorCommand").signal("CurrentRef")
    lo, hi = frames.raw_limits(s)
    assert frames.encode_raw(s, 1e9) == hi and frames.encode_raw(s, -1e9) == lo
    assert frames.encode_raw(s, float("nan")) == 0
    assert frames.encode_raw(s, 2.5 * s.factor) == 2 and frames.encode_raw(s, 3.5 * s.factor) == 4
    assert hi * s.factor <= s.maximum < (hi + 1) * s.factor
