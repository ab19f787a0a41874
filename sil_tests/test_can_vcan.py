"""The closed loop over SocketCAN vcan (host vcan or one user-mode-linux boot for the whole session).

Scenarios on the paper's bump (1 s, 1 000 cycles, lock-step unless stated): nominal; command
frames lost; sensor frames lost; forged and malformed frames; regenerative-only mode; real time.
"""

from __future__ import annotations

import os
import subprocess

import can
import numpy as np
import pytest

from codegen import road as R
from codegen.canbus import dbc, e2e, reference, scenario as S, vcan
from codegen.params import load
from codegen.simulate import metrics

from can_common import SharedSession, crc8_p01_by_division, databases, read_candump

pytestmark = [pytest.mark.vcan]

P = load(None)
N_CYCLES = 1000
LOSS = (300, 309)
CMD = 0x111
FORGED_I = 7.0   # A: a value the genuine ECU never commands exactly


def _cmd_frame(net, counter: int, i_ref: float, mode: int = 0, dlc: int | None = None,
               raw_i: int | None = None) -> bytes:
    m = net.message("MotorCommand")
    db = dbc.database(net)
    msg = db.get_message_by_name("MotorCommand")
    raw = {"Crc": 0, "AliveCounter": counter, "Mode": mode,
           "CurrentRef": raw_i if raw_i is not None else round(i_ref / m.signal("CurrentRef").factor),
           "SensorTimeout": 0, "Degraded": 0, "LimitActive": 0, "DriveFault": 0}
    data = bytearray(msg.encode(raw, scaling=False, strict=False))
    if dlc is not None:
        data = bytearray(bytes(data) + bytes(max(0, dlc - len(data))))[:dlc]
    data[0] = e2e.e2e_p01_crc(m.data_id, bytes(data))
    return bytes(data)


def _scenarios(net):
    # counter of the genuine command of cycle k is k mod 15 (the ECU starts at 0, one per cycle)
    c = lambda k: k % 15  # noqa: E731
    bad_crc = bytearray(_cmd_frame(net, c(100), FORGED_I))
    bad_crc[0] ^= 0x5A
    inject = {
        100: [(CMD, bytes(bad_crc).hex(), "data")],
        150: [(CMD, "", "replay")],
        200: [(CMD, _cmd_frame(net, (c(199) + 7) % 15, FORGED_I).hex(), "data")],
        250: [(CMD, _cmd_frame(net, c(250), FORGED_I, dlc=8).hex(), "data")],
        300: [(0x155, "0102030405060708", "data"), (0x111 | 0x10000, _cmd_frame(net, c(300), FORGED_I).hex(), "data")],
        350: [(CMD, _cmd_frame(net, c(350), 0.0, raw_i=32000).hex(), "data")],
        400: [(CMD, _cmd_frame(net, c(400), FORGED_I, mode=3).hex(), "data")],
        450: [(CMD, _cmd_frame(net, 15, FORGED_I).hex(), "data")],
    }
    sensor = net.message("SuspSensor")
    bad_sensor = bytearray(e2e.protect(sensor.data_id, bytes(6), 500 % 15))
    bad_sensor[0] ^= 0x01
    return [
        S.Scenario("nominal", candump=True),
        S.Scenario("cmd_loss", suppress_cmd=LOSS),
        S.Scenario("sensor_loss", drop_sensor=[LOSS]),
        S.Scenario("forged", inject_command=inject,
                   inject_sensor={500: [(sensor.frame_id, bytes(bad_sensor).hex(), "data")]}),
        S.Scenario("regen", regen=True, candump=False),
        S.Scenario("realtime", realtime=True, duration=0.3, candump=True),
    ]


@pytest.fixture(scope="session")
def session(tmp_path_factory):
    reason = vcan.unavailable_reason()
    if reason:
        pytest.fail(reason, pytrace=False)
    road = R.bump(P, duration=N_CYCLES / P.sampling.rate_upper)
    # one boot per test session: xdist workers of one run share a folder keyed by the run's uid
    uid = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    base = tmp_path_factory.getbasetemp()
    shared = SharedSession(base.parent / f"can-vcan-{uid}" if uid else base / "can-vcan")
    net = dbc.network(P)
    bench, results = shared.get(lambda wd: S.prepare(P, "S1", road, wd), _scenarios(net),
                                lambda b, sc: S.run(b, sc, timeout=170), S.collect)
    return bench, {r.scenario.name: r for r in results}


def _commands(log, db):
    """Decoded MotorCommand frames of a candump log, in bus order (cantools, not our decoder)."""
    return [db.decode_message(CMD, data) for _, _, ident, data in read_candump(log) if ident == CMD]


def test_lockstep_matches_in_process_sil_bit_for_bit_with_bus_quantisation(session):
    bench, res = session
    bus = res["nominal"].sim
    q = reference.in_process(P, bench.road, bench.emission, bench.net)
    plain = reference.in_process(P, bench.road, bench.emission)
    assert bus.states.shape == q.states.shape
    # the bench link hands the drive its inputs through the plant's linear response over the
    # cycle (susp_hil.h); the plant checked them against its own integration: rounding only
    for r in res.values():
        i_err, v_err = r.prediction_error
        assert i_err <= 1e-9 and v_err <= 1e-9, (r.scenario.name, i_err, v_err)
    # same generated C, same inputs after the DBC scaling: identical trajectories (the float
    # current loop rounds i_meas to single precision, which absorbs the ~1e-15 A above)
    np.testing.assert_array_equal(bus.states, q.states)
    np.testing.assert_array_equal(bus.current, q.current)
    np.testing.assert_array_equal(bus.lower_u, q.lower_u)
    mb, mq, mp = metrics(bus), metrics(q), metrics(plain)
    lsb = dbc.quantisation(bench.net)
    for k in ("peak_body_acc", "rms_body_acc", "peak_stroke_ratio", "peak_tyre_load_ratio",
              "peak_force_ratio", "avg_power_regen_w", "energy_terminal_j"):
        # bound of the bus effect = the in-process loop with the same quantisation
        bound = abs(mq[k] - mp[k])
        assert abs(mb[k] - mp[k]) <= bound + 1e-12 * max(1.0, abs(mp[k])), k
        # and the DBC scaling is fine enough not to matter: < 0.1 % of each metric
        assert bound <= 1e-3 * abs(mp[k]) + 1e-9, (k, bound, lsb)


def test_candump_log_decodes_with_cantools_ids_counts_counters_crcs(session):
    bench, res = session
    log = res["nominal"].log
    assert log is not None and log.exists()
    frames = read_candump(log)
    db, harness = databases(bench.workdir)
    by_id: dict[int, list[bytes]] = {}
    for _, iface, ident, data in frames:
        by_id.setdefault(ident, []).append(data)
    ids = {m.frame_id for m in db.messages} | {m.frame_id for m in harness.messages}
    assert set(by_id) <= ids, {hex(i) for i in set(by_id) - ids}
    for m in db.messages:
        datas = by_id[m.frame_id]
        assert len(datas) == N_CYCLES, m.name          # one frame per cycle
        assert m.cycle_time == 1                         # DBC attribute, ms
        data_id = m.dbc.attributes["E2E_DataID"].value
        counters = []
        for d in datas:
            assert len(d) == m.length
            sig = m.decode(d, decode_choices=False)
            assert d[0] == crc8_p01_by_division(data_id, d[1:]), m.name
            counters.append(int(sig["AliveCounter"]))
        assert counters == [k % 15 for k in range(N_CYCLES)], m.name
    done = [harness.decode_message(0x7F1, d)["Cycle"] for d in by_id[0x7F1]]
    assert done == list(range(N_CYCLES))
    assert 0x7F0 not in by_id                       # SimSyncA only stands in for a dropped sensor frame
    # the log is readable by python-can and by can-utils
    assert sum(1 for _ in can.LogReader(str(log))) == len(frames)
    out = subprocess.run(["log2long"], stdin=open(log), capture_output=True, text=True, check=True).stdout
    assert len(out.splitlines()) == len(frames)


def _applied_per_cycle(r):
    """(mode, applied i_ref) the drive used at the first sample of each cycle (bench-link echo)."""
    ratio = int(round(P.sampling.rate_lower / P.sampling.rate_upper))
    return r.applied_mode[::ratio], r.sim.lower_i_ref[::ratio]


def _bounded(r):
    st = r.sim.states
    assert np.all(np.isfinite(st))
    assert metrics(r.sim)["peak_stroke_ratio"] < 1.0


def test_command_loss_drive_goes_safe_within_timeout_and_recovers(session):
    bench, res = session
    r = res["cmd_loss"]
    net = bench.net
    a, b = LOSS
    mode, iref = _applied_per_cycle(r)
    t = net.cmd_timeout_cycles
    # holds the last reference for timeout-1 cycles, safe from the timeout-th missing cycle
    assert all(mode[k] == dbc.MODES["ACTIVE"] for k in range(a, a + t - 1))
    assert np.all(iref[a:a + t - 1] == iref[a - 1])
    assert all(mode[k] == dbc.MODES["SAFE"] for k in range(a + t - 1, b + net.recover_cycles))
    assert np.all(iref[a + t - 1:b + net.recover_cycles] == 0.0)
    assert mode[b + net.recover_cycles] == dbc.MODES["ACTIVE"]     # recovered
    assert np.all(mode[b + net.recover_cycles:] == dbc.MODES["ACTIVE"])
    assert r.drive["safe_entries"] == 1
    assert r.ecu["suppressed_tx"] == b - a + 1
    _bounded(r)


def test_sensor_loss_ecu_holds_then_degrades_to_safe_and_recovers(session):
    bench, res = session
    r = res["sensor_loss"]
    net = bench.net
    a, b = LOSS
    db, _ = databases(bench.workdir)
    _, iref = _applied_per_cycle(r)
    hold = net.sensor_hold_cycles
    # the commands the drive applied: held value, then zero in SAFE, then active again
    assert np.all(iref[a:a + hold] == iref[a - 1])
    assert np.all(iref[a + hold:b + net.recover_cycles] == 0.0)
    mode, _ = _applied_per_cycle(r)
    assert np.all(mode[a + hold:b + net.recover_cycles] == dbc.MODES["SAFE"])
    assert mode[b + net.recover_cycles] == dbc.MODES["ACTIVE"]
    assert r.ecu["hold_cycles"] == hold and r.ecu["degrade_events"] == 1 and r.ecu["degraded"] == 0
    assert r.ecu["sensor"]["accepted"] == N_CYCLES - (b - a + 1)
    _bounded(r)


def test_forged_and_malformed_frames_rejected_counted_never_applied(session):
    bench, res = session
    r = res["forged"]
    nominal = res["nominal"]
    cmd = r.drive["command"]
    assert cmd["bad_crc"] == 1
    assert cmd["repeated"] == 1                   # replay of the previous command
    assert cmd["jump"] == 2                       # the forged jump and the genuine frame after it
    assert cmd["bad_dlc"] == 1
    assert cmd["bad_value"] == 2                  # out-of-range current, invalid mode
    assert cmd["bad_counter_value"] == 1          # counter 15
    assert r.drive["unknown_id"] == 2             # 0x155 and an extended-ID frame
    assert r.ecu["sensor"]["bad_crc"] == 1
    assert cmd["accepted"] == N_CYCLES - 1        # only the genuine frame after the jump is lost
    _, iref = _applied_per_cycle(r)
    # 1e-9 A: far below one float ulp near 7 A (4.8e-7 A), so only a command of exactly the forged value
    # matches
    assert not np.any(np.isclose(r.sim.lower_i_ref, FORGED_I, atol=1e-9, rtol=0))
    _, iref_nominal = _applied_per_cycle(nominal)
    # before the first rejected genuine frame the loop is the nominal one, frame for frame
    np.testing.assert_array_equal(iref[:200], iref_nominal[:200])
    assert iref[200] == iref[199]                 # held, not the forged value
    _bounded(r)


def test_regen_only_never_delivers_mechanical_power(session):
    _, res = session
    r = res["regen"]
    sim = r.sim
    ratio = sim.substeps
    v = sim.suspension_velocity[:-1][::ratio]
    assert v.size == sim.lower_i_ref.size
    assert np.all(sim.lower_i_ref * v <= 0.0)     # every applied reference absorbs power
    assert np.any(r.applied_flags & 2)            # the clamp was active at some samples
    # judged by the power the actuator actually delivers to the car, u v = phi I v (W), computed here
    # from the plant's current and velocity series (docs/design-notes.md#recovered-power-sign: the
    # actuator pushes +u on the body, -u on the wheel): over the run it only absorbs, and it delivers
    # power only while the current decays after its reference was clamped to 0 A
    nominal = res["nominal"].sim
    def delivered(s):
        p = P.motor.phi * s.current * (s.states[:, 1] - s.states[:, 3])
        return float(np.trapezoid(p, s.t)), float(np.trapezoid(np.maximum(p, 0.0), s.t))
    net, pos = delivered(sim)
    net_a, pos_a = delivered(nominal)
    assert net < 0
    assert pos_a > 0                              # the active controller does motor: the check can fail
    # measured: 0.0021 J against the active run's 4.8 J (4e-4); 0.1 leaves 250 x for the bus timing
    # (a drive that motors like the active controller delivers ~1 x)
    assert pos <= 0.1 * pos_a
    _bounded(r)


def test_realtime_mode_runs_and_reports_latency(session):
    bench, res = session
    r = res["realtime"]
    lat = r.rt["latency_s"]
    n = int(round(0.3 * P.sampling.rate_upper))
    assert lat.size == n and r.ecu["cycles"] >= 1
    assert r.drive["samples"] == r.sim.lower_u.size   # every sample served
    got = lat[np.isfinite(lat)]
    # how many arrive in time, and how late, depends on the machine (bench/can.py measures it; a
    # loaded user-mode-linux host shows 0.2 s): no bound on the latency is asserted here. What does
    # not depend on timing: a latency is a positive time, and a cycle is missed exactly when no
    # command came within the budget or the cycle overran
    assert np.all(got > 0)
    missed, overrun = r.rt["missed"], r.rt["overrun"]
    assert missed.size == n and overrun.size == n
    np.testing.assert_array_equal(missed, ~np.isfinite(lat) | overrun)
    # a missed command is not invented: where the plant saw no command within its budget the drive
    # applied either the previous cycle's reference (nothing arrived) or a command that reached it
    # after the plant's budget but before the cycle's bench-link exchange (a race of the two
    # sockets on a loaded host); that one must be a MotorCommand the ECU sent, as decoded by
    # cantools from the candump log (the applied reference is the decoded CurrentRef, so equal
    # to it within half a bus LSB)
    db, _ = databases(bench.workdir)
    sent = np.array([c["CurrentRef"] for c in _commands(r.log, db)])
    assert sent.size >= int(np.sum(np.isfinite(lat)))
    lsb = dbc.quantisation(bench.net)["i_ref"]
    mode, iref = _applied_per_cycle(r)
    for k in np.flatnonzero(~np.isfinite(lat))[:50]:
        if 0 < k < iref.size and iref[k] != iref[k - 1]:
            safe = mode[k] == dbc.MODES["SAFE"] and iref[k] == 0.0   # the drive's own command timeout
            assert safe or np.min(np.abs(sent - iref[k])) <= lsb / 2, (k, iref[k])
    _bounded(r)
