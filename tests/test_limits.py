"""codegen.limits: the lower bound on W_k RMS over all causal controllers, checked independently:
(a) the primal covariance SDP (cvxpy/clarabel) reaches the dual bound (strong duality), (b) python-
control's ``lqr`` gives the same LQR optimum at one multiplier pair, (c) every real design lies on the
feasible side of the bound (passive, S1-S3 paper mode, a comfort-mode design), (d) the bound is
monotone in the voltage budget and the power demand; input errors; the Gaussian saturation map."""

from __future__ import annotations

import math
import warnings
from statistics import NormalDist

import control as ct
import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg as sla

from codegen import limits as Lm
from codegen import params as P
from codegen.errors import ConfigError
from codegen.plant import quarter_car
from codegen.synthesis.comfort import road_intensity, wk_state_space

# The bound's own accuracy: the multipliers are found to ROOT_XTOL = 1e-9 in log, where the dual is
# flat (its error is second order), and the ARE / Lyapunov solutions of this 13-state model carry
# about 1e-12 relative round-off (condition ~1e3 after the state scaling): 1e-9 relative covers both.
BOUND_REL = 1e-9
# the clarabel SDP solved to 1e-9 gap/feasibility (below): its optimum agreed with the dual bound
# to 5e-8 relative at worst over the four cases here when measured; 1e-6 leaves a margin of 20
SDP_REL = 1e-6
SDP_SOLVER_TOL = 1e-9


@pytest.fixture(scope="module")
def prm():
    return P.load(None)


def _physics(prm):
    """The physical model written out here from the paper's equations (not codegen.limits):
    x = [stroke, body velocity, tyre deflection, wheel velocity, I, W_k (8)], input U (V):
    L dI/dt = U - R I - phi v, force phi I; road velocity white with intensity q."""
    A4, B1, B2 = quarter_car(prm)
    m, veh = prm.motor, prm.vehicle
    Aw, Bw, Cw, _ = wk_state_space(8)  # the full ISO 2631-1 W_k (tests/test_comfort.py checks it)
    n = 13
    A = np.zeros((n, n))
    A[:4, :4] = A4
    A[:4, 4] = m.phi * B2[:, 0]
    A[4, 1], A[4, 3], A[4, 4] = -m.phi / m.inductance, m.phi / m.inductance, -m.resistance / m.inductance
    acc = np.r_[A4[1], m.phi / veh.ms]           # body acceleration = A4[1] x + phi I / ms
    A[5:, :5] = np.outer(Bw[:, 0], acc)
    A[5:, 5:] = Aw
    B = np.zeros((n, 1))
    B[4, 0] = 1.0 / m.inductance
    G = np.zeros((n, 1))
    G[2, 0] = -math.sqrt(road_intensity(prm))      # tyre deflection' = ... - road velocity
    Cz = np.r_[np.zeros(5), Cw[0]][None, :]
    v = np.zeros(n)
    v[1], v[3] = 1.0, -1.0
    e_I = np.zeros(n)
    e_I[4] = 1.0
    Ql = veh.cs * np.outer(v, v) + m.resistance * np.outer(e_I, e_I)
    return A, B, G, Cz, Ql, veh.ku * road_intensity(prm) / 2


def _sdp_bound(prm, umax: float, pmin: float | None) -> float:
    """The primal: min E[a_wk^2] over state-feedback closed-loop covariances S (Y = K S) with
    A S + S A' + B Y + Y' B' + G G' <= 0, E[U^2] <= Y S^-1 Y' <= umax^2 (Schur complement) and
    E[cs v^2 + R I^2] <= ku q / 2 - pmin (the power identity); states scaled by their RMS with the
    winding shorted so that the SDP is well conditioned (the optimum does not depend on it)."""
    A, B, G, Cz, Ql, pin = _physics(prm)
    S0 = sla.solve_continuous_lyapunov(A, -G @ G.T)
    T = np.diag(np.sqrt(np.diag(S0)))
    Ti = np.linalg.inv(T)
    At, Bt, Gt, Czt, Qlt = Ti @ A @ T, Ti @ B * umax, Ti @ G, Cz @ T, T @ Ql @ T
    n = A.shape[0]
    S = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((1, n))
    z = cp.Variable((1, 1))
    cons = [At @ S + S @ At.T + Bt @ Y + Y.T @ Bt.T + Gt @ Gt.T << 0,
            cp.bmat([[z, Y], [Y.T, S]]) >> 0, z <= 1.0]
    if pmin is not None:
        cons.append(cp.trace(Qlt @ S) <= pin - pmin)
    pr = cp.Problem(cp.Minimize(cp.trace(Czt @ S @ Czt.T)), cons)
    with warnings.catch_warnings():  # "optimal_inaccurate" at 1e-9 is accepted: the value is compared below
        warnings.simplefilter("ignore", UserWarning)
        pr.solve(solver=cp.CLARABEL, tol_gap_abs=SDP_SOLVER_TOL, tol_gap_rel=SDP_SOLVER_TOL, tol_feas=SDP_SOLVER_TOL)
    assert pr.status in ("optimal", "optimal_inaccurate"), pr.status
    return math.sqrt(pr.value)


# S1 paper mode's simulated power on the design road (W; report.md, tests/test_comfort.py simulates
# it: 10.93802 W): the front's point at S1's power demands it
S1_POWER_W = 10.938


@pytest.mark.parametrize("umax, pmin", [(24.49, None), (24.49, 10.9), (22.0, 0.0), (48.0, None),
                                        (23.0, S1_POWER_W)])
def test_primal_sdp_reaches_the_dual_bound(prm, umax, pmin):
    """(a) Strong duality: the covariance SDP's optimum (the best linear state feedback, a primal
    feasible design) equals the dual bound; both constraints active at 10.9 W, at 0 W and at S1's
    power with the default 23 V budget (the bound the front's point at S1's power is measured against,
    docs/design-notes.md#comfort-limit)."""
    b = Lm.comfort_limit(prm, voltage_rms_max=umax, min_power_w=pmin)
    assert b["feasible"]
    assert _sdp_bound(prm, umax, pmin) == pytest.approx(b["rms_body_acc_wk_bound"], rel=SDP_REL)


def test_the_model_is_the_physics_written_out_here(prm):
    A, B, G, Cz, Ql, pin = _physics(prm)
    m = Lm.limit_model(prm, "voltage")
    # the same matrices assembled twice from exact parameter arithmetic: round-off only
    assert np.allclose(m.A, A, rtol=1e-12, atol=0) and np.allclose(m.B, B, rtol=1e-12, atol=0)
    assert np.allclose(m.Bw, G, rtol=1e-12, atol=0)  # same: round-off only
    assert m.power_input_w == pytest.approx(pin, rel=1e-12)  # same: round-off only


def test_python_control_lqr_gives_the_same_optimum(prm):
    """(b) J(lambda, mu) and the gain against python-control's lqr on the model written out here."""
    A, B, G, Cz, Ql, _ = _physics(prm)
    lam, mu = 3e-5, 0.018  # near the optimum at 24.5 V and 10.9 W
    K, X, _ = ct.lqr(A, B, Cz.T @ Cz + mu * Ql, np.array([[lam]]))
    J = float((G.T @ X @ G)[0, 0])
    pt = Lm.lqr_point(Lm.limit_model(prm), lam, mu)
    # two ARE solvers (SLICOT/scipy Schur methods) on a problem of condition ~1e6 unscaled
    # (gains in V per m up to 1e5 next to V per W_k state): 1e-6 relative
    assert pt.J == pytest.approx(J, rel=1e-6)
    assert np.allclose(pt.K, K, rtol=1e-6, atol=1e-6 * np.abs(K).max())  # same two solvers
    # the optimal cost is what the closed loop achieves: Lyapunov moments vs the ARE, round-off
    # of two 13-state solves (1e-9 relative)
    assert pt.E["wk"] + mu * pt.E["loss"] + lam * pt.E["uin"] == pytest.approx(pt.J, rel=1e-9)


def test_the_lqr_law_at_the_optimum_attains_the_bound(prm):
    """No duality gap: at the maximising multipliers the LQR controller meets both constraints with
    equality and its W_k RMS is the bound; the power identity and the direct power agree."""
    u5 = Lm.saturation_rms(48.0, 0.05)
    b = Lm.comfort_limit(prm, voltage_rms_max=u5, min_power_w=10.9)
    q = b["lqr"]
    assert b["multipliers"]["voltage"] > 0 and b["multipliers"]["power"] > 0
    # BOUND_REL: the root-finder's tolerance and round-off (top of the file)
    assert q["rms_body_acc_wk"] == pytest.approx(b["rms_body_acc_wk_bound"], rel=BOUND_REL)
    assert q["rms_voltage_v"] == pytest.approx(u5, rel=BOUND_REL)
    assert q["avg_power_regen_w"] == pytest.approx(10.9, rel=BOUND_REL)
    # -E[u v] - R E[I^2] against ku q / 2 - cs E[v^2] - R E[I^2]: the identity, round-off of the
    # Lyapunov solution times the 42 W power input (1e-9 W)
    assert q["avg_power_regen_direct_w"] == pytest.approx(q["avg_power_regen_w"], abs=1e-9 * b["power_input_w"])
    # the closed loop of the returned gain, recomputed here
    A, B, G, Cz, Ql, pin = _physics(prm)
    K = np.array([q["gain"]])
    S = sla.solve_continuous_lyapunov(A - B @ K, -G @ G.T)
    assert math.sqrt(float((Cz @ S @ Cz.T)[0, 0])) == pytest.approx(q["rms_body_acc_wk"], rel=BOUND_REL)
    assert math.sqrt(float((K @ S @ K.T)[0, 0])) == pytest.approx(u5, rel=BOUND_REL)


def test_nested_search_agrees_with_the_newton_solve(prm, monkeypatch):
    """The fallback (outer bracketing on mu, inner on lambda) finds the same optimum as the 2-D
    Newton solve of the stationarity conditions."""
    u5 = Lm.saturation_rms(48.0, 0.05)
    fast = Lm.comfort_limit(prm, voltage_rms_max=u5, min_power_w=5.0)
    monkeypatch.setattr(Lm, "_kkt_newton", lambda *a, **k: None)
    slow = Lm.comfort_limit(prm, voltage_rms_max=u5, min_power_w=5.0)
    # both stop at ROOT_XTOL / KKT_RESIDUAL ~1e-9 on the stationarity conditions: BOUND_REL
    assert slow["rms_body_acc_wk_bound"] == pytest.approx(fast["rms_body_acc_wk_bound"], rel=BOUND_REL)
    assert slow["multipliers"]["power"] == pytest.approx(fast["multipliers"]["power"], rel=1e-6)  # 1e-9 in
    # log-multiplier moves the multiplier 1e-9; the constraint curvature amplifies it < 1e3-fold


def _on_feasible_side(prm, wk: float, rms_voltage: float, power: float) -> float:
    """The bound at a design's own voltage and power; asserted not above its W_k RMS."""
    b = Lm.comfort_limit(prm, voltage_rms_max=rms_voltage, min_power_w=power)
    assert b["feasible"]
    # BOUND_REL: the bound's accuracy; a design can equal the bound only if it is the LQR law itself
    assert b["rms_body_acc_wk_bound"] <= wk * (1 + BOUND_REL), (b["rms_body_acc_wk_bound"], wk)
    return b["rms_body_acc_wk_bound"]


def test_passive_and_paper_designs_lie_above_the_bound(prm):
    """(c) Open circuit (U = phi v, a state feedback of this model) and S1-S3 paper mode with an ideal
    current loop (Lyapunov statistics of codegen.synthesis.comfort, independent of codegen.limits)."""
    from codegen.designs import design_for
    from codegen.synthesis.comfort import comfort_statistics
    st = comfort_statistics(prm, None)
    assert Lm.passive_rms_wk(prm) == pytest.approx(st.rms_body_acc_wk, rel=1e-9)  # two Lyapunov solves
    b = _on_feasible_side(prm, st.rms_body_acc_wk, st.rms_voltage, st.avg_power_regen_w)
    assert b < 0.97 * st.rms_body_acc_wk  # measured 0.618 vs 0.649: open circuit is far from optimal
    for s in ("S1", "S2", "S3"):
        st = comfort_statistics(prm, design_for(prm, s, "paper").controller)
        _on_feasible_side(prm, st.rms_body_acc_wk, st.rms_voltage, st.avg_power_regen_w)


def test_comfort_mode_design_lies_above_the_bound(prm):
    """(c) A comfort-mode design: its predicted W_k RMS, voltage and power (Lyapunov, ideal loop)
    on the feasible side; also against the bound at its design budget (22 V) and its own power."""
    from codegen.synthesis import synthesize_cached
    d = synthesize_cached(prm, "S1", "comfort")
    e = d.extra
    assert e["rms_voltage_predicted_v"] <= prm.design.comfort.voltage_rms_max * (1 + 1e-3)  # design check's 1e-3
    _on_feasible_side(prm, e["rms_body_acc_wk_predicted"], e["rms_voltage_predicted_v"],
                      e["avg_power_regen_w_predicted"])
    _on_feasible_side(prm, e["rms_body_acc_wk_predicted"], prm.design.comfort.voltage_rms_max,
                      e["avg_power_regen_w_predicted"])


def test_front_point_at_s1_power_lies_above_the_bound(prm):
    """(c) The front's point at S1's power (codegen.pareto: demand at S1's power, fill_voltage_budget)
    on the feasible side of the bound at its own voltage and power (exact PI loop, a causal voltage
    law of this model) and at the default 23 V budget and S1's power; measured 0.7116 against
    0.7012 m/s^2 (1.5 % above the bound: the room left, docs/design-notes.md#comfort-limit)."""
    from codegen.synthesis import synthesize_cached
    p = P.override(prm, "design.comfort", min_power_w=S1_POWER_W, fill_voltage_budget=True)
    e = synthesize_cached(p, "S1", "comfort").extra
    _on_feasible_side(prm, e["rms_body_acc_wk_predicted"], e["rms_voltage_predicted_v"],
                      e["avg_power_regen_w_predicted"])
    b = _on_feasible_side(prm, e["rms_body_acc_wk_predicted"], prm.design.comfort.voltage_rms_max, S1_POWER_W)
    # the 5 % below S1 (0.95 x 0.7474 = 0.710 simulated) is above what any controller reaches
    # at that power and budget: the acceptance point is not beyond the physics
    assert b < 0.95 * 0.7474


def test_bound_is_monotone_in_the_voltage_budget_and_the_power_demand(prm):
    """(d) More voltage cannot hurt, more power demanded cannot help (strictly, here: every
    constraint is active). The curve function agrees with single calls."""
    by_v = [Lm.comfort_limit(prm, voltage_rms_max=v)["rms_body_acc_wk_bound"] for v in (16.0, 22.0, 24.5, 30.0, 48.0)]
    assert all(a > b for a, b in zip(by_v, by_v[1:])), by_v
    powers = [None, 0.0, 5.0, 10.9, 15.0]
    curve = Lm.comfort_limit_curve(prm, powers, voltage_rms_max=24.5)
    by_p = [r["rms_body_acc_wk_bound"] for r in curve]
    assert all(a < b for a, b in zip(by_p, by_p[1:])), by_p
    one = Lm.comfort_limit(prm, voltage_rms_max=24.5, min_power_w=10.9)["rms_body_acc_wk_bound"]
    assert one == pytest.approx(by_p[3], rel=BOUND_REL)  # BOUND_REL: warm or cold start, same root
    # without a voltage budget the bound is lower still (the current is free)
    free = Lm.comfort_limit(prm, min_power_w=10.9)["rms_body_acc_wk_bound"]
    assert free < one


def test_most_power_and_infeasible_demands(prm):
    pm = Lm.max_power_limit(prm, voltage_rms_max=24.5)
    pin = road_intensity(prm) * prm.vehicle.ku / 2
    assert 0 < pm["max_power_w"] < pin
    # the LQR law of the least-loss problem attains it (BOUND_REL: root tolerance and round-off)
    assert pm["lqr"]["avg_power_regen_w"] == pytest.approx(pm["max_power_w"], rel=BOUND_REL)
    assert pm["lqr"]["rms_voltage_v"] == pytest.approx(24.5, rel=BOUND_REL)
    r = Lm.comfort_limit(prm, voltage_rms_max=24.5, min_power_w=pm["max_power_w"] + 0.5)
    assert not r["feasible"] and r["rms_body_acc_wk_bound"] == math.inf
    assert Lm.max_power_limit(prm)["max_power_w"] > pm["max_power_w"]  # no budget: more power
    # the least-loss law is a pure damping current needing ~58.8 V RMS: above that the budget is
    # inactive and the voltage-input model gives the current-input (no budget) figure; two models,
    # two ARE solutions, the slack multiplier's share SLACK_REL = 1e-10: 1e-9 relative
    slack = Lm.max_power_limit(prm, voltage_rms_max=100.0)
    assert slack["max_power_w"] == pytest.approx(Lm.max_power_limit(prm)["max_power_w"], rel=1e-9)
    assert slack["lqr"]["rms_voltage_v"] < 100.0
    nothing = Lm.comfort_limit(prm)
    assert nothing["rms_body_acc_wk_bound"] == 0.0 and nothing["lqr"] is None


def test_saturation_rms_is_the_gaussian_quantile():
    z = NormalDist().inv_cdf(1 - 0.05 / 2)  # 1.95996...
    # two implementations of the normal quantile (scipy, the standard library): 1e-12 relative
    assert Lm.saturation_rms(48.0, 0.05) == pytest.approx(48.0 / z, rel=1e-12)
    assert Lm.saturation_rms(48.0, 0.05) == pytest.approx(24.49, abs=0.005)  # the quoted 4 digits
    for f in (0.01, 0.05, 0.3):
        # the Gaussian exceedance of that RMS by the standard library's CDF: round-off of the
        # quantile and of the CDF (1e-12)
        assert 2 * (1 - NormalDist().cdf(48.0 / Lm.saturation_rms(48.0, f))) == pytest.approx(f, rel=1e-12)


@pytest.mark.parametrize("kw, field", [({"voltage_rms_max": 0.0}, "voltage_rms_max"),
                                       ({"voltage_rms_max": float("nan")}, "voltage_rms_max"),
                                       ({"voltage_rms_max": True}, "voltage_rms_max"),
                                       ({"min_power_w": 42.2}, "min_power_w"),
                                       ({"min_power_w": "10"}, "min_power_w")])
def test_bad_input_names_the_field(prm, kw, field):
    with pytest.raises(ConfigError, match=field):
        Lm.comfort_limit(prm, **kw)


@pytest.mark.parametrize("args", [(0.0, 0.05), (48.0, 0.0), (48.0, 1.0), (48.0, float("nan"))])
def test_saturation_rms_refuses_bad_input(args):
    with pytest.raises(ConfigError):
        Lm.saturation_rms(*args)


def test_an_are_failure_stops_the_search_at_a_valid_bound(prm, monkeypatch):
    """An ARE that fails beyond some multiplier (as at extreme budgets) ends the search at the last
    multiplier that worked: the dual value there is still a lower bound (below the optimum), and
    the result says it is not tight."""
    u5 = Lm.saturation_rms(48.0, 0.05)
    exact = Lm.comfort_limit(prm, voltage_rms_max=u5)
    assert exact["tight"] and exact["multipliers"]["voltage"] > 1.2e-4  # the search starts at 1e-4
    real = Lm.lqr_point

    def failing(model, lam, mu):
        if lam > 1.2e-4 and mu == 0.0:  # the comfort search only (the least-loss one has mu = 1)
            raise Lm.LimitError("performance limit: no stabilising ARE solution (test)")
        return real(model, lam, mu)

    monkeypatch.setattr(Lm, "lqr_point", failing)
    r = Lm.comfort_limit(prm, voltage_rms_max=u5)
    assert not r["tight"] and "ill-conditioned" in r["note"]
    assert r["multipliers"]["voltage"] <= 1.2e-4
    assert 0.9 * exact["rms_body_acc_wk_bound"] < r["rms_body_acc_wk_bound"] < exact["rms_body_acc_wk_bound"]
    # its LQR law violates the budget (the constraint was not reached): the slack shows
    assert r["lqr"]["rms_voltage_v"] > u5
