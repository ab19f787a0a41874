"""Saturation, anti-windup and fault paths of the generated C, each with a test that fails if the
behaviour is removed (checked against the physics/limits, not only against the reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from codegen import params as P
from codegen import sil
from codegen.discretize import STATUS_NONFINITE, STATUS_RANGE, STATUS_SATURATED
from silcommon import emission, library, run_reference_upper

BAD = (math.nan, math.inf, -math.inf)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_force_to_current_limit(precision):
    """A stroke step that demands more than umax: i_ref is exactly +/- i_max, flagged SATURATED."""
    em = emission("S1", precision)
    dd = em.discrete
    up = library("S1", precision, "gcc").upper()
    Y = np.tile([0.15, 0.0], (50, 1))
    out, st = up.run(Y)
    # the linear law asks for |u| / phi > i_max at the first sample (Dd[0] * 0.15 / phi)
    assert abs(dd.Dd[0, 0] * 0.15 / dd.phi) > 2 * dd.i_max
    imax_c = float(np.float32(dd.i_max)) if precision == "float" else dd.i_max
    assert abs(out[0]) == imax_c and st[0] == STATUS_SATURATED
    assert np.all(np.abs(out) <= imax_c)
    assert up.faults & STATUS_SATURATED
    ref, _, st_ref = run_reference_upper(dd, Y)
    assert np.array_equal(st, st_ref)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_supply_voltage_limit(precision):
    """A large current error: U is exactly +/- the supply voltage, flagged SATURATED."""
    dd = emission("S1", precision).discrete
    lo = library("S1", precision, "gcc").lower()
    out, st = lo.run(np.tile([10.0, -10.0], (20, 1)))  # demands > 48 V
    assert np.all(np.abs(out) <= dd.current_loop.u_max)
    assert out[0] == dd.current_loop.u_max and st[0] == STATUS_SATURATED


def _windup_run(lo, ts, n_sat, n_after):
    """Stalled motor (i_meas = 0) with an unreachable reference (11 A) for n_sat samples, then a
    reversed reference (-5 A): returns the time (s) until the voltage command reverses, the
    integral at the reversal of the reference and the voltages of the first phase."""
    lo.reset()
    U1, _ = lo.run(np.tile([11.0, 0.0], (n_sat, 1)))
    sigma_at_drop = lo.sigma
    U2, _ = lo.run(np.tile([-5.0, 0.0], (n_after, 1)))
    rev = np.flatnonzero(U2 < 0)
    return (rev[0] if rev.size else n_after) * ts, sigma_at_drop, U1


def test_anti_windup_back_calculation():
    """Back-calculation holds the integral at its equilibrium sigma' = e + KAW (U_unsat - U) = 0,
    i.e. |U_unsat| = U_max + |e| / KAW, so after the reference reverses the command reverses within
    a few ms. Without it (the same C generated with anti_windup = "none") the integral grows
    linearly (0.5 s x 11 A) and the reversal takes ~1 s: the test distinguishes the two."""
    prm = P.load(None)
    dd = emission("S1", "double").discrete
    cl = dd.current_loop
    lo = library("S1", "double", "gcc").lower()
    k2, umax = cl.Kd[1], cl.u_max
    # the back-calculation gain derived here, not read from the design: kaw = 1 / (k2 Tt) with the
    # tracking time Tt = 1 / (tracking_gain wn), wn = 2 pi bandwidth_hz (Astrom & Hagglund,
    # "Advanced PID control", 2006, sect. 3.5)
    tt = 1.0 / (prm.current_loop.tracking_gain * 2 * math.pi * prm.current_loop.bandwidth_hz)
    kaw = 1.0 / (k2 * tt)
    t_rev, sigma, U1 = _windup_run(lo, dd.ts_lower, 5000, 20000)
    assert np.all(np.abs(U1[10:]) == umax)  # saturated throughout
    # equilibrium of sigma+ = sigma + ts (e + kaw (U_unsat - U)) with i_meas = 0, e = -11 A:
    # U_unsat = U_max + 11 / kaw, U_unsat = -k2 sigma. 1e-6: sigma's error contracts by 1 - ts/Tt
    # (~0.91) per sample, so 5000 samples leave rounding only; the C's constants have 10 digits
    u_eq = umax + 11.0 / kaw
    assert -k2 * sigma == pytest.approx(u_eq, rel=1e-6), "integral not at the back-calculation equilibrium"
    assert t_rev < 0.01
    from codegen.emit import build
    L_none = sil.load(build(P.override(prm, "current_loop", anti_windup="none"), "S1", precision="double"), "gcc")
    t_none, sigma_none, _ = _windup_run(L_none.lower(), dd.ts_lower, 5000, 20000)
    assert abs(k2 * sigma_none) > 100 * u_eq
    assert t_none > 0.5


@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("which", [0, 1])
def test_upper_fault_nonfinite_and_range(precision, which):
    """NaN/Inf or an implausible sensor value: output 0 A, status bit, latched fault, state kept;
    the following samples continue as if the bad one had been skipped."""
    dd = emission("S2", precision).discrete
    up = library("S2", precision, "gcc").upper()
    rng = np.random.default_rng(7)
    good = np.column_stack([rng.uniform(-0.02, 0.02, 40), rng.uniform(-0.2, 0.2, 40)])
    ranges = (dd.ranges.stroke, dd.ranges.body_velocity)
    for bad_value, bit in [(v, STATUS_NONFINITE) for v in BAD] + [(1.5 * ranges[which], STATUS_RANGE),
                                                                  (-1.5 * ranges[which], STATUS_RANGE)]:
        up.reset()
        up.run(good[:20])
        xi_before = up.xi.copy()
        y_bad = good[20].copy()
        y_bad[which] = bad_value
        assert up.step(y_bad) == 0.0
        assert up.status == bit and up.faults & bit
        assert np.array_equal(up.xi, xi_before), "state corrupted by a bad input"
        out_after, _ = up.run(good[21:])
        # reference: the same sequence without the bad sample
        up.reset()
        up.run(good[:20])
        expect, _ = up.run(good[21:])
        assert np.array_equal(out_after, expect)
        assert np.all(np.isfinite(out_after))
    # reset clears the latched faults
    up.reset()
    assert up.faults == 0


@pytest.mark.parametrize("precision", ["double", "float"])
def test_current_loop_fault_nonfinite_and_range(precision):
    dd = emission("S1", precision).discrete
    lo = library("S1", precision, "gcc").lower()
    for args in ([(v, 0.0) for v in BAD] + [(0.0, v) for v in BAD]
                 + [(0.0, 1.5 * dd.ranges.current), (0.0, -1.5 * dd.ranges.current)]):
        bit = STATUS_RANGE if all(math.isfinite(a) for a in args) else STATUS_NONFINITE
        lo.reset()
        lo.run(np.tile([2.0, 1.5], (30, 1)))
        s_before = lo.sigma
        assert lo.step(*args) == 0.0
        assert lo.status == bit and lo.faults & bit
        assert lo.sigma == s_before
        assert math.isfinite(lo.step(2.0, 1.5))


def test_two_layer_fault_gives_zero_current_command():
    """A NaN stroke at an upper sample: the held i_ref is 0 A until the next upper sample, and the
    current loop keeps regulating (finite voltage)."""
    dd = emission("S1", "double").discrete
    tl = library("S1", "double", "gcc").two_layer()
    N = dd.ratio
    V = np.tile([0.01, 0.1, 0.0], (3 * N, 1))
    V[N, 0] = math.nan
    out, st = tl.run(V)
    assert np.all(np.isfinite(out))
    assert st[N] & STATUS_NONFINITE  # upper status bits in the low byte
    # during the faulty upper period, the current loop tracks i_ref = 0 from i_meas = 0: U = -K2 sigma
    ref = dd.two_layer_reference()
    exp = np.array([ref.step(v[:2], v[2]) for v in V])
    assert np.max(np.abs(out - exp)) <= 1e-12 * np.max(np.abs(exp))
