"""Comfort mode (codegen.synthesis.comfort): the W_k filter against ISO 2631-1, the road intensity
against ISO 8608, the power identity, predictions against the two-layer simulation of the generated
C, constraints, order reduction, and the synth --json keys."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from codegen import params as P
from codegen import road as R
from codegen.cli import main
from codegen.energy import metrics, wk_gain
from codegen.synthesis import comfort as C
from codegen.synthesis import synthesize_cached

# ISO 2631-1:1997, Table 3, column W_k (principal weighting, z-axis, seat): weighting factors x 1000
# at the one-third-octave band centres 0.1-400 Hz (the standard's nominal band frequencies).
# Checked against public sources (the standard itself is not public): all 37 values equal those of a
# public whole-body-vibration script that tabulates W_k x 1000 over 0.1-400 Hz, and the 0.5-80 Hz part
# equals the tables of several other public ride-comfort and vibration tools (Python and C#). Checked
# independently too: the W_k transfer function with the ISO 8041 parameters (band limits 0.4 and
# 100 Hz; a-v transition 12.5 Hz, Q 0.63; upward step 2.37/3.35 Hz, Q 0.91; as reprinted in the
# Larson Davis HVM200 manual, Table 3.1), evaluated at these nominal frequencies, gives every entry to
# within one unit of its last printed digit. One public table differs at 12 bands (0.125 Hz: 49.3,
# 16 Hz: 774, ...): it is that function at the exact centres 10^(n/10), not the printed table.
ISO_2631_TABLE3_WK = {
    0.1: 31.2, 0.125: 48.6, 0.16: 79.0, 0.2: 121, 0.25: 182, 0.315: 263, 0.4: 352, 0.5: 418,
    0.63: 459, 0.8: 477, 1.0: 482, 1.25: 484, 1.6: 494, 2.0: 531, 2.5: 631, 3.15: 804, 4.0: 967,
    5.0: 1039, 6.3: 1054, 8.0: 1036, 10.0: 988, 12.5: 902, 16.0: 768, 20.0: 636, 25.0: 513,
    31.5: 405, 40.0: 314, 50.0: 246, 63.0: 186, 80.0: 132, 100.0: 88.7, 125.0: 54.0, 160.0: 28.5,
    200.0: 15.2, 250.0: 7.90, 315.0: 3.98, 400.0: 1.95,
}


def _prm(**comfort):
    prm = P.load(None)
    return P.override(prm, "design.comfort", **comfort) if comfort else prm


def test_wk_filter_matches_iso_2631_table3():
    """The analog W_k (codegen.energy.wk_analog, used by wk_filter and the designs) reproduces the
    standard's tabulated factors within 0.1 dB (the table has 3 significant digits, +-0.05 dB)."""
    f = np.array(list(ISO_2631_TABLE3_WK))
    table = np.array(list(ISO_2631_TABLE3_WK.values())) / 1000.0
    err_db = 20 * np.log10(wk_gain(f) / table)
    assert np.max(np.abs(err_db)) < 0.1, dict(zip(f, err_db.round(3)))


def test_wk_state_space_realises_the_full_filter_and_the_design_fit_is_close():
    f = np.logspace(-1, 2.5, 60)
    for order, tol in ((8, 1e-6), (2, 0.11)):
        A, B, Cw, D = C.wk_state_space(order)
        g = np.array([abs((Cw @ np.linalg.solve(2j * math.pi * fi * np.eye(len(A)) - A, B) + D)[0, 0]) for fi in f])
        band = (f >= 1.0) & (f <= 20.0) if order == 2 else slice(None)
        assert np.max(np.abs(g[band] / wk_gain(f[band]) - 1)) < tol


def test_road_intensity_is_iso_8608_class_c_at_30_kmh():
    # q = S_w / 2, S_w = (2 pi n0)^2 Gd(n0) V: class C 256e-6 m^3, n0 = 0.1 /m, V = 30 / 3.6 m/s
    q = 0.5 * (2 * math.pi * 0.1) ** 2 * 256e-6 * (30 / 3.6)
    assert C.road_intensity(P.load(None)) == pytest.approx(q, rel=1e-12)
    assert q == pytest.approx(4.2110e-4, rel=1e-4)
    # the road's average power input ku q / 2 bounds any recovered power
    assert C.max_power_bound(P.load(None)) == pytest.approx(2e5 * q / 2, rel=1e-12)


def test_passive_lyapunov_matches_the_simulated_road():
    """Open circuit: the white-road Lyapunov W_k RMS agrees with 60 s of the synthesised ISO road."""
    from codegen.simulate import run
    prm = P.load(None)
    st = C.comfort_statistics(prm, None)
    m = metrics(run(prm, "passive", R.iso8608("C", 30.0, 60.0, 0)), prm)
    # the 60 s seed-0 record's RMS estimates the stationary value with a relative standard error of
    # about 1 / (2 sqrt(B T)), a few percent for a bandwidth B of a few Hz; measured 1.3 %, 3 % allowed
    assert st.rms_body_acc_wk == pytest.approx(m["rms_body_acc_wk"], rel=0.03)
    assert st.rms_body_acc == pytest.approx(m["rms_body_acc"], rel=0.03)


def test_power_identity_and_the_paper_design():
    """-E[u v] - R E[I^2] (direct) equals ku q / 2 - cs E[v^2] - R E[I^2] (road power input minus the
    damper) for S1, ideal and with the current loop; the current-loop prediction of S1's power is
    within 5 % of the two-layer simulation (the ideal loop over-predicts it)."""
    from codegen.designs import design_for
    from codegen.simulate import run
    prm = P.load(None)
    d = design_for(prm, "S1", "paper")
    ideal = C.comfort_statistics(prm, d.controller)
    cl = C.current_loop_statistics(prm, d.controller)
    for st in (ideal, cl):
        # two exact expressions of the same covariance: round-off of the Lyapunov solve (1e-6 slack)
        assert st.avg_power_regen_w == pytest.approx(st.avg_power_identity_w, rel=1e-6)
    m = metrics(run(prm, "S1", R.iso8608("C", 30.0, 60.0, 0)), prm)
    assert m["voltage_saturation_fraction"] < 0.01
    # issue 10's "within 5 %" for prediction vs simulation; the Wk RMS carries the finite-record error
    # of the test above (2 %)
    assert cl.avg_power_regen_w == pytest.approx(m["avg_power_regen_w"], rel=0.05)
    assert cl.rms_body_acc_wk == pytest.approx(m["rms_body_acc_wk"], rel=0.02)


@pytest.fixture(scope="module")
def low_voltage():
    """A comfort design whose supply limit stays inactive on the design road (12 V RMS budget)."""
    prm = _prm(voltage_rms_max=12.0, energy_weight=0.03)
    return prm, synthesize_cached(prm, "S1", "comfort")


def test_prediction_matches_sil_of_generated_c_where_supply_is_inactive(low_voltage):
    from codegen.pareto import simulate_design
    prm, d = low_voltage
    m = simulate_design(prm, d, R.iso8608("C", 30.0, 60.0, 0), R.bump(prm))
    assert m["voltage_saturation_fraction"] < 0.005
    e = d.extra
    assert e["design_model"] == "current_loop"  # the default: the PI loop is in the design model
    # issue 10's acceptance: prediction and simulation within 5 % where the supply limit is inactive
    # (the predictions are those of the continuous PI loop the design used; the sampling of the
    # 1 kHz upper layer is what remains, measured 1-3 %)
    assert e["rms_body_acc_wk_predicted"] == pytest.approx(m["rms_body_acc_wk"], rel=0.05)
    assert e["avg_power_regen_w_predicted"] == pytest.approx(m["avg_power_regen_w"], rel=0.05)
    assert e["avg_power_regen_w_predicted"] == e["avg_power_regen_w_predicted_current_loop"]
    assert m["avg_power_regen_w"] > 3.0  # a point that recovers power, so the relative check means something
    # the LMIs bound the first-order loop model's voltage; the exact loop's is within its 5 %
    # (codegen.synthesis.comfort.LOOP_MODEL_TOLERANCE)
    assert e["rms_voltage_predicted_v"] <= 12.0 * (1 + C.LOOP_MODEL_TOLERANCE)


@pytest.fixture(scope="module")
def s1_simulated():
    """S1 paper mode in the two-layer loop on the design road (class C, 30 km/h, 60 s, seed 0): the
    reference of issue 10's acceptance at S1's power, simulated here as report.md does (10.94 W,
    0.7474 m/s^2 when measured)."""
    from codegen.simulate import run
    prm = P.load(None)
    return metrics(run(prm, "S1", R.iso8608("C", 30.0, 60.0, 0)), prm)


def test_high_power_point_prediction_matches_sil(s1_simulated):
    """The front's point at S1's power (codegen.pareto: the demand at S1's simulated power, designed
    with fill_voltage_budget): the current-loop design model predicts the simulated power and W_k RMS
    of the generated C within 5 %, where the ideal-loop design over-predicted the power by 10-15 %
    (docs/design-notes.md#comfort-energy-design), and issue 10's acceptance holds: the simulated
    power at least S1's, the W_k RMS at least 5 % below S1's."""
    from codegen.pareto import simulate_design
    p_s1, wk_s1 = s1_simulated["avg_power_regen_w"], s1_simulated["rms_body_acc_wk"]
    prm = _prm(min_power_w=p_s1, fill_voltage_budget=True)
    d = synthesize_cached(prm, "S1", "comfort")
    assert any(n.startswith("fill_voltage_budget:") for n in d.notes)  # the redesign was kept
    m = simulate_design(prm, d, R.iso8608("C", 30.0, 60.0, 0), R.bump(prm))
    e = d.extra
    # issue 10's "within 5 %"; measured 1.5 % (power) and 0.8 % (W_k) at this point
    assert e["avg_power_regen_w_predicted"] == pytest.approx(m["avg_power_regen_w"], rel=0.05)
    assert e["rms_body_acc_wk_predicted"] == pytest.approx(m["rms_body_acc_wk"], rel=0.05)
    # the demand lands above S1's power: measured 11.03-11.07 W against 10.94 W over 8 perturbed
    # solves (demand x (1 +- 1e-4 ... 3e-3), tie_break +-2 %; docs/design-notes.md#comfort-energy-design)
    assert m["avg_power_regen_w"] >= p_s1
    # issue 10's 5 %: measured 0.7054-0.7059 m/s^2 over the same 8 solves against 0.95 x 0.7474 =
    # 0.7100, a margin of 0.6 %, ten times their spread (without fill_voltage_budget: 0.7065-0.7081)
    assert m["rms_body_acc_wk"] <= 0.95 * wk_s1
    assert m["constraints_ok_bump"]
    assert m["voltage_saturation_fraction"] <= 0.05  # the supply's 5 %; measured 4.1-4.4 %


def test_fill_voltage_budget_uses_the_voltage_left_unused_within_the_budget(s1_simulated):
    """fill_voltage_budget: where the first design's exact PI loop leaves part of the RMS voltage
    budget unused (the LMI certificate is loose where the solver stops), the redesign uses more of it
    but not more than the budget (exact loop, no tolerance), meets the power demand on its design
    model and on the exact loop, and has a lower W_k RMS (both verified with the full W_k)."""
    p_s1 = s1_simulated["avg_power_regen_w"]
    budget = P.load(None).design.comfort.voltage_rms_max
    plain = synthesize_cached(_prm(min_power_w=p_s1), "S1", "comfort").extra
    filled = synthesize_cached(_prm(min_power_w=p_s1, fill_voltage_budget=True), "S1", "comfort").extra
    assert plain["rms_voltage_predicted_v"] < C.FILL_BELOW * budget  # the precondition; measured 21.7 V
    assert plain["rms_voltage_predicted_v"] < filled["rms_voltage_predicted_v"] <= budget
    assert filled["rms_body_acc_wk_predicted"] < plain["rms_body_acc_wk_predicted"]
    # the exact loop meets the demand within the first-order loop model's error (measured 11.21 W)
    assert filled["avg_power_regen_w_predicted"] >= p_s1 * (1 - C.LOOP_MODEL_TOLERANCE)
    # without a budget there is nothing to fill: the same design as without the option
    free = synthesize_cached(_prm(min_power_w=p_s1, voltage_rms_max=None, fill_voltage_budget=True), "S1", "comfort")
    assert not any(n.startswith("fill_voltage_budget:") for n in free.notes)


def test_fill_voltage_budget_keeps_the_first_design_when_the_redesign_misses_the_budget(monkeypatch, s1_simulated):
    """The redesign is kept only if its exact loop meets the configured budget itself: forced here
    by reporting the redesign's exact-loop voltage 1 % above the budget; the first design comes back
    unchanged (the same W_k, no fill note)."""
    real = C._synthesize_comfort

    def over(params, scheme, voltage_scale=1.0):
        out = real(params, scheme, voltage_scale)
        if voltage_scale > 1.0:
            out["extra"]["rms_voltage_predicted_v"] = 1.01 * params.design.comfort.voltage_rms_max
        return out

    monkeypatch.setattr(C, "_synthesize_comfort", over)
    prm = _prm(min_power_w=s1_simulated["avg_power_regen_w"])
    first = C.synthesize_comfort(prm, "S1")
    kept = C.synthesize_comfort(P.override(prm, "design.comfort", fill_voltage_budget=True), "S1")
    assert not any(n.startswith("fill_voltage_budget:") for n in kept["notes"])
    assert kept["extra"]["rms_body_acc_wk_predicted"] == first["extra"]["rms_body_acc_wk_predicted"]


def _solve_and_verify(prm, settings=None):
    """(ComfortLmi, problem attempts, W_k RMS and power of the recovered full-order controller on
    the exact continuous loop with the full W_k): the LMIs as synthesize_comfort solves them (no
    damping sector), with clarabel's first settings replaced by ``settings`` if given."""
    from dataclasses import replace

    from codegen.synthesis.recover import recover
    cw = prm.design.comfort
    aug = C.augmented_plant(prm, "S1", cw, cw.wk_design_order)
    region = replace(prm.design.pole_region, max_angle_deg=0.0, min_damping_ratio=0.0)
    seen = {}
    solve = C._ComfortProblem.solve

    def spy(self, objective, solver):
        out = solve(self, objective, solver)
        seen["attempts"], seen["iterations"] = self.attempts, self.iterations
        return out

    old = C.FAST_SETTINGS
    try:
        C._ComfortProblem.solve = spy
        if settings is not None:
            C.FAST_SETTINGS = settings
        lm = C.solve_comfort(prm, "S1", aug, prm.rho, region)
    finally:
        C._ComfortProblem.solve, C.FAST_SETTINGS = solve, old
    k, _ = recover(lm.sol, lm.sp)
    st = C.current_loop_statistics(prm, k, 8)
    return lm, seen, st.rms_body_acc_wk, st.avg_power_regen_w


def test_unequilibrated_solve_is_faster_and_no_worse_than_the_equilibrated_one():
    """At S1's power (10.9 W demanded) the first, unequilibrated clarabel solve (FAST_SETTINGS)
    succeeds in a few dozen iterations and its recovered controller is at least as good, verified
    with the full W_k on the exact loop, as the equilibrated solve's (the fallback settings, which
    creep 150-190 iterations towards the infimum; docs/design-notes.md#comfort-energy-design)."""
    prm = _prm(min_power_w=10.9)
    _, fast, wk_fast, p_fast = _solve_and_verify(prm)
    _, slow, wk_slow, p_slow = _solve_and_verify(prm, C.FALLBACK_SETTINGS)
    assert fast["attempts"] == (C.FAST_SETTINGS,)  # no fallback needed
    assert slow["attempts"] == (C.FALLBACK_SETTINGS,)
    # measured 37 against 202 iterations; half asserted so a few iterations more on another
    # machine's BLAS cannot fail it
    assert fast["iterations"] < 0.5 * slow["iterations"]
    # measured 0.12-0.32 % lower W_k at demands 10.9 W x (1 - 1e-4 ... 1 + 3e-3) (0.22 % here): no
    # worse, with 5e-4 allowed for another machine's stall, a tenth of the front's 0.6 % margin at
    # S1's power (docs/design-notes.md#comfort-energy-design, "At S1's power")
    assert wk_fast <= wk_slow * (1 + 5e-4)
    # both meet the demand on the exact loop within the first-order loop model's error
    assert min(p_fast, p_slow) >= 10.9 * (1 - C.LOOP_MODEL_TOLERANCE)


def test_failed_first_solve_falls_back_to_the_equilibrated_one():
    """The most-power bound of a front (energy weight 1, docs/design-notes.md#comfort-energy-design):
    the unequilibrated solve stalls without reaching the reduced tolerances, the equilibrated one
    then solves it; a first solve that ends at its iteration limit falls back the same way."""
    lm, seen, _, p = _solve_and_verify(_prm(energy_weight=1.0))
    assert seen["attempts"] == (C.FAST_SETTINGS, C.FALLBACK_SETTINGS)
    assert lm.sol.status in ("optimal", "optimal_inaccurate")
    # the power a design can recover at all (ku q / 2, the road's input) is not reached; measured
    # 15.02 W of 42.1 W, 12 W asserted (the front's top demand in the design notes' table is 14.4 W)
    assert 12.0 < p < C.max_power_bound(_prm())
    lm2, seen2, wk2, _ = _solve_and_verify(_prm(min_power_w=10.9), {"max_iter": 1})
    assert seen2["attempts"] == ({"max_iter": 1}, C.FALLBACK_SETTINGS)
    assert lm2.sol.status in ("optimal", "optimal_inaccurate")


def test_ideal_loop_design_model_still_available():
    """current_loop_model = false: the ideal loop behind the input filter (controller order + 1)."""
    d = synthesize_cached(_prm(current_loop_model=False, reduced_order=0), "S1", "comfort")
    assert d.extra["design_model"] == "ideal_loop"
    assert d.extra["controller_order"]["before"] == 8  # 4 car + 1 input + 2 W_k + 1 appended filter
    assert not d.controller.D.any()  # strictly proper: the appended filter


def test_comfort_constraints_hold_on_the_recovered_controller():
    prm = _prm(min_power_w=5.0, reduced_order=0)
    d = synthesize_cached(prm, "S1", "comfort")
    cw = prm.design.comfort
    # the LMIs guarantee the demand on their own model (first-order loop, W_k design filter), for
    # the full-order controller (1e-3: rounding slack of the Lyapunov solve)
    aug = C.augmented_plant(prm, "S1", cw, cw.wk_design_order)
    assert aug.current_loop
    dm = C.design_model_statistics(prm, aug, d.controller)
    assert dm.avg_power_regen_w >= 5.0 - 1e-3
    assert dm.rms_voltage <= cw.voltage_rms_max * (1 + 1e-3)
    # the exact continuous loop's Lyapunov figures within LOOP_MODEL_TOLERANCE of them
    tol = C.LOOP_MODEL_TOLERANCE
    assert d.extra["avg_power_regen_w_predicted"] >= 5.0 * (1 - tol)
    assert d.extra["rms_voltage_predicted_v"] <= cw.voltage_rms_max * (1 + tol)
    best = synthesize_cached(_prm(reduced_order=0), "S1", "comfort")
    assert best.extra["avg_power_regen_w_predicted"] < 5.0  # the constraint was active
    assert best.extra["rms_body_acc_wk_predicted"] < d.extra["rms_body_acc_wk_predicted"]


def test_power_demand_above_the_road_input_is_refused():
    from codegen.errors import ConfigError
    with pytest.raises(ConfigError, match="design.comfort.min_power_w"):
        synthesize_cached(_prm(min_power_w=50.0), "S1", "comfort")


def test_balanced_truncation_error_bound_and_reverified_loop():
    """Reduced controller: the stable part obeys the balanced-truncation bound
    ||K - Kr||_inf <= 2 sum(discarded Hankel singular values); the reduced loop is verified again."""
    from codegen.synthesis.verify import hinf_norm
    full = synthesize_cached(_prm(reduced_order=0), "S1", "comfort")
    n = full.extra["controller_order"]["after"]
    assert n == full.extra["controller_order"]["before"] == 7  # 4 car + 1 current (loop model) + 2 W_k
    k = full.controller
    red, hsv = C.hankel_and_reduce(k, n - 2)
    assert red.A.shape[0] == n - 2 and hsv.size == n  # every pole of this controller is stable
    # error system K - Kr (both stable)
    A = np.block([[k.A, np.zeros((n, n - 2))], [np.zeros((n - 2, n)), red.A]])
    B = np.vstack([k.B, red.B])
    Ce = np.hstack([k.C, -red.C])
    err, _ = hinf_norm(A, B, Ce, k.D - red.D)
    assert err <= 2 * hsv[n - 2:].sum() * (1 + 1e-6)
    d = synthesize_cached(_prm(), "S1", "comfort")  # the default reduces to 6 states
    assert d.extra["controller_order"] == {"before": n, "after": 6}
    assert d.controller.A.shape[0] == 6
    assert d.extra["rms_body_acc_wk_predicted"] == pytest.approx(full.extra["rms_body_acc_wk_predicted"], rel=0.02)
    assert d.to_json()["min_damping_ratio"] >= 0.05


def test_synth_comfort_json_has_the_keys_of_the_other_modes(capsys):
    assert main(["synth", "--scheme", "S1", "--mode", "paper", "--json"]) == 0
    paper = json.loads(capsys.readouterr().out)
    assert main(["synth", "--scheme", "S1", "--mode", "comfort", "--json"]) == 0
    comfort = json.loads(capsys.readouterr().out)
    assert set(paper) <= set(comfort)
    for key in ("rms_body_acc_wk_predicted", "avg_power_regen_w_predicted", "controller_order"):
        assert key in comfort
    assert set(comfort["controller_order"]) == {"before", "after"}
    assert comfort["min_damping_ratio"] >= 0.05
    # W_k RMS better than the open-circuit car's, on the same Lyapunov model
    assert comfort["rms_body_acc_wk_predicted"] < C.comfort_statistics(P.load(None), None).rms_body_acc_wk


def test_numerical_failure_of_the_current_loop_model_falls_back_to_the_ideal_loop(monkeypatch):
    """A solver_error on the current-loop design model (seen with a 1 uH winding and a 1 kV supply,
    whose loop is decades faster than the car) is not an infeasibility: the design falls back to the
    ideal-loop model and says so; a real infeasibility on either model is reported as such."""
    from codegen.errors import InfeasibleDesign
    real = C.solve_comfort

    def failing(params, scheme, aug, rho, region=None, status="solver_error: Solver 'CLARABEL' failed.", **kw):
        if aug.current_loop:
            raise InfeasibleDesign("forced", {"solver": {"name": "clarabel", "status": status}})
        return real(params, scheme, aug, rho, region, **kw)

    monkeypatch.setattr(C, "solve_comfort", failing)
    prm = _prm()
    out = C.synthesize_comfort(prm, "S1")
    assert out["extra"]["design_model"] == "ideal_loop"
    assert "failed numerically on the current-loop design model" in out["notes"][0]
    # the fallback is the ideal-loop design itself, verified as such
    ref = C.synthesize_comfort(P.override(prm, "design.comfort", current_loop_model=False), "S1")
    assert out["extra"]["rms_body_acc_wk_predicted"] == ref["extra"]["rms_body_acc_wk_predicted"]
    monkeypatch.setattr(C, "solve_comfort", lambda *a, **k: failing(*a, **{**k, "status": "infeasible"}))
    with pytest.raises(InfeasibleDesign, match="forced"):
        C.synthesize_comfort(prm, "S1")


def test_solver_error_is_not_called_infeasible(monkeypatch):
    """The one-line error of a numerical failure says the solver failed, not that the LMIs are
    infeasible (with the ideal-loop model there is no fallback)."""
    from codegen.errors import InfeasibleDesign
    monkeypatch.setattr(C._ComfortProblem, "solve", lambda self, obj, solver: ("solver_error: forced", 0.0))
    with pytest.raises(InfeasibleDesign, match="the solver failed numerically on the LMIs"):
        C.synthesize_comfort(P.override(_prm(), "design.comfort", current_loop_model=False), "S1")


def test_exact_loop_voltage_above_the_budget_redesigns_at_a_tighter_model_budget(monkeypatch):
    """Where the exact PI loop needs more RMS voltage than the first-order loop model promised
    (11 % on class E at 60 km/h), the design is redone at a model budget scaled by the observed
    ratio; the exact loop then meets the configured budget (within the loop-model tolerance), and
    the design says so. Forced here by inflating the exact loop's voltage by 12 %."""
    from dataclasses import replace as dc_replace
    real = C.current_loop_statistics
    def inflated(*a, **k):
        st = real(*a, **k)
        return dc_replace(st, rms_voltage=1.12 * st.rms_voltage)
    monkeypatch.setattr(C, "current_loop_statistics", inflated)
    prm = _prm()
    out = C.synthesize_comfort(prm, "S1")
    budget = prm.design.comfort.voltage_rms_max
    assert "designed at a model budget of" in out["notes"][0]
    # the reported prediction is the (inflated) exact loop's, and it meets the configured budget
    assert out["extra"]["rms_voltage_predicted_v"] <= budget * (1 + C.LOOP_MODEL_TOLERANCE)
    # without the redesign the inflated exact loop misses it (the default design sits at the budget)
    with pytest.raises(C.LoopModelVoltageError):
        C._synthesize_comfort(prm, "S1")
