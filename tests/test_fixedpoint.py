"""Unit tests of the fixed-point plan: range analysis, Q formats, overflow proof, rounding, the
bit-true model against the float controller, the quantized-design checks (against an independent
frequency sweep) and the refusal of an unstable word length."""

from __future__ import annotations

import functools
import math
import re
from fractions import Fraction
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import expm

from codegen import fixedpoint as fp
from codegen import params as P
from codegen.errors import ConfigError, UserError, VerificationError


@functools.lru_cache(maxsize=None)
def dd():
    from codegen.emit import discrete_design
    return discrete_design(P.load(None), "S1")


@functools.lru_cache(maxsize=None)
def plan(precision: str, tighten: str = "none"):
    return fp.plan_fixed(dd(), precision, tighten=tighten)


# ---- range analysis -----------------------------------------------------------------------------

def test_l1_gain_is_attained_by_the_worst_case_input():
    """The l1 bound is the peak reached by the sign-matched input sequence (computed by direct
    simulation here), and never exceeded by other bounded inputs."""
    A, B, C, D = fp._upper_matrices(dd())
    Gx, _ = fp.l1_gains(A, B, C, D)
    n = 6000
    h = np.zeros((n, A.shape[0], 2))
    M = B.copy()
    for k in range(n):
        h[k] = M
        M = A @ M
    rng = np.random.default_rng(0)
    for i in range(A.shape[0]):
        for j in range(2):
            y = np.zeros((n, 2))
            y[:, j] = np.sign(h[::-1, i, j])          # y[k] = sign(h[n-1-k])
            x = np.zeros(A.shape[0])
            for k in range(n):
                x = A @ x + B @ y[k]
            # the worst-case input reaches the l1 gain up to the truncated tail of h beyond n samples (< 1e-9
            # of it) and round-off; 1e-6
            assert abs(x[i]) == pytest.approx(Gx[i, j], rel=1e-6)
        # random bounded inputs stay below the bound
        y = rng.uniform(-1, 1, (n, 2))
        x = np.zeros(A.shape[0])
        peak = 0.0
        for k in range(n):
            x = A @ x + B @ y[k]
            peak = max(peak, abs(x[i]))
        # the l1 gain bounds |x| exactly; 1e-9 absorbs the recursion's round-off over n steps
        assert peak <= Gx[i].sum() + 1e-9


def test_l1_gain_refuses_an_unstable_realization():
    with pytest.raises(VerificationError):
        fp.l1_gains(np.array([[1.001]]), np.ones((1, 2)), np.ones((1, 1)), np.zeros((1, 2)))


@pytest.mark.parametrize("precision", fp.PRECISIONS)
def test_q_formats_hold_their_ranges_with_least_headroom(precision):
    p = plan(precision)
    A, B, C, D = fp._upper_matrices(dd())
    Gx, _ = fp.l1_gains(A, B, C, D)
    R = np.array([p.ranges.stroke, p.ranges.body_velocity])
    for i in range(p.nk):
        # the bound is the same l1 sums times the ranges: a few ulps; approx's default rel 1e-6 is slack only
        assert p.signals[f"x{i}"].bound == pytest.approx(float(Gx[i] @ R))
    for s in p.signals.values():
        assert s.full_scale > s.bound, s.name                       # holds its range
        assert s.resolution == 2.0 ** -s.frac
        if s.name not in ("sigma_n", "i_ref") and "coarsened" not in s.source and s.name != "du":
            assert s.full_scale <= 2 * s.bound, s.name              # no wasted bit
    assert p.signals["i_ref"].full_scale > p.i_max_q * 2.0 ** -p.signals["i_ref"].frac


@pytest.mark.parametrize("precision", fp.PRECISIONS)
def test_no_accumulator_can_overflow_for_any_integer_inputs(precision):
    p = plan(precision)
    limit = (1 << (p.acc - 1)) - 1
    for r in (p.upper_output_row, *p.upper_state_rows, p.cl_u_row, p.cl_sigma_row):
        assert all(abs(c) <= (1 << (p.word - 1)) - 1 for c, _, _ in r.terms)
        worst = sum(abs(c) for c, _, _ in r.terms) * (1 << (p.word - 1)) + ((1 << (r.shift - 1)) if r.shift else 0)
        assert worst <= limit, r.dst
        # the coefficient is the nearest integer of the real one at the row's scaling
        for c, s, a in r.terms:
            lsb = 2.0 ** (p.signals[s].frac - r.acc_frac)
            assert abs(c * lsb - a) <= lsb / 2 * (1 + 1e-12)


# ---- rounding primitives ------------------------------------------------------------------------

def test_round_shift_is_round_half_up():
    rng = np.random.default_rng(1)
    for v in [int(x) for x in rng.integers(-2**62, 2**62, 2000)] + [-3, -2, -1, 0, 1, 2, 3]:
        for s in (1, 2, 7, 16, 31):
            exact = Fraction(v, 2 ** s)
            assert fp._rsr(v, s) == math.floor(exact + Fraction(1, 2))


def test_quantize_rounds_half_away_and_saturates():
    assert fp.quantize(0.5, 0, 16) == 1 and fp.quantize(-0.5, 0, 16) == -1
    assert fp.quantize(2.49, 1, 16) == 5 and fp.quantize(-2.49, 1, 16) == -5
    assert fp.quantize(1e9, 0, 16) == 32767 and fp.quantize(-1e9, 0, 16) == -32768
    assert fp.quantize(float("nan"), 3, 32) == 0


# ---- the bit-true model implements the controller ------------------------------------------------

def test_fixed32_model_tracks_the_float_controller():
    """Independent of the C: the integer model's i_ref follows the float upper controller to within
    a few i_ref LSBs over a bump-like input, and its current loop follows current_loop_step."""
    from codegen.current_loop import CurrentLoopState, current_loop_step
    p = plan("fixed32")
    A, B, C, D = fp._upper_matrices(dd())
    m = fp.FixedUpper(p)
    t = np.arange(2000) * p.ts_upper
    ys = np.column_stack([0.05 * np.sin(2 * np.pi * 1.3 * t), 0.4 * np.cos(2 * np.pi * 2.1 * t)])
    x = np.zeros(p.nk)
    worst = 0.0
    for y in ys:
        i_f = float(np.clip(C[0] @ x + D[0] @ y, -p.ranges.current, p.ranges.current))
        i_f = min(max(i_f, -dd().current_loop.i_max), dd().current_loop.i_max)
        x = A @ x + B @ y
        worst = max(worst, abs(m.step(y) - i_f))
    # the fixed32 guaranteed i_ref error bound is ~6.5e-6 A (plan checks, the l1 gain of the quantization-
    # error system); 1e-5 A
    assert worst < 1e-5
    cm = fp.FixedCurrentLoop(p)
    st = CurrentLoopState()
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(5000):
        i_ref, i_meas = rng.uniform(-5, 5), rng.uniform(-8, 8)
        u_f, _ = current_loop_step(dd().current_loop, st, i_ref, i_meas)
        worst = max(worst, abs(cm.step(i_ref, i_meas) - u_f))
    # fixed32 current loop: e and U quantized at 2^-22 A and 2^-24 V, times k1 ~ 5e2 V/A, and the
    # integrator's rounding: ~1e-4 V; 1e-3 V
    assert worst < 1e-3


def test_model_status_and_range_rejection():
    p = plan("fixed16")
    m = fp.FixedUpper(p)
    m.step_int(0, 0)
    before = list(m.x)
    assert m.step_int(p.stroke_lim_q + 1, 0) == 0 and m.status == fp.STATUS_RANGE and m.x == before
    assert m.step(np.array([np.nan, 0.0])) == 0.0 and m.status == fp.STATUS_NONFINITE
    assert m.faults == fp.STATUS_RANGE | fp.STATUS_NONFINITE
    out = m.step_int(p.stroke_lim_q, p.body_velocity_lim_q)
    assert abs(out) <= p.i_max_q
    c = fp.FixedCurrentLoop(p)
    assert c.step_int(0, p.i_meas_lim_q + 1) == 0 and c.status == fp.STATUS_RANGE and c.sigma == 0
    assert abs(c.step_int(p.i_max_q, -p.i_meas_lim_q)) == p.u_max_q and c.status == fp.STATUS_SATURATED


# ---- quantized-design checks -------------------------------------------------------------------

def _independent_loop(Ak, Bk, Ck, Dk):
    """Closed loop of the ZOH-sampled S1 plant (expm of the augmented matrix) with force = phi *
    (Ck x + Dk y): built here without codegen.discretize."""
    from codegen.plant import plant
    params = dd().design.params
    pl = plant(params, "S1")
    ts = dd().ts_upper
    n = pl.n
    Bw = np.hstack([pl.B1, pl.B2])
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n:] = pl.A, Bw
    E = expm(M * ts)
    Phi, G1, G2 = E[:n, :n], E[:n, n:n + 1], E[:n, n + 1:]
    phi = params.motor.phi
    Ac = np.block([[Phi + G2 @ (phi * Dk) @ pl.Cy, G2 @ (phi * Ck)], [Bk @ pl.Cy, Ak]])
    Bc = np.vstack([G1, np.zeros((Ak.shape[0], 1))])
    Cc = np.hstack([pl.C1 + pl.D12 @ (phi * Dk) @ pl.Cy, pl.D12 @ (phi * Ck)])
    return Ac, Bc, Cc, pl.D11


@pytest.mark.parametrize("precision", fp.PRECISIONS)
def test_quantized_poles_and_norm_match_an_independent_sweep(precision):
    p = plan(precision)
    Ac, Bc, Cc, Dc = _independent_loop(*fp.quantized_upper(p))
    # eigenvalues of the same quantized loop, built twice: cond of the largest pole ~1e3 -> ~1e-13; 1e-9 is
    # slack
    assert np.max(np.abs(np.linalg.eigvals(Ac))) == pytest.approx(p.checks["closed_loop_max_abs_pole_quantized"], rel=1e-9)
    th = np.concatenate([np.linspace(0, np.pi, 20001), np.geomspace(1e-4, np.pi, 4000)])
    g = max(abs((Cc @ np.linalg.solve(np.exp(1j * t) * np.eye(Ac.shape[0]) - Ac, Bc) + Dc)[0, 0]) for t in th)
    # a grid is a lower bound of the norm (up to rounding, 1e-6 of the 4x4 solves) and 24 000 points reach
    # within 1e-3 of the peak
    assert g <= p.checks["hinf_norm_quantized"] * (1 + 1e-6)
    assert g >= p.checks["hinf_norm_quantized"] * (1 - 1e-3)
    assert p.checks["stable"] and p.checks["closed_loop_stability_margin_quantized"] > 0
    # the quantized coefficients move the norm by their relative LSB times the loop's sensitivity:
    # of the order of 2^-15 (fixed16) and 2^-31 (fixed32); measured 5.7e-7 and 3.5e-11 (S1, damped
    # design, 2026-12-15); 1e-3 and 1e-7 hold for the other designs' larger sensitivities
    tol = 1e-3 if precision == "fixed16" else 1e-7
    assert abs(p.checks["hinf_norm_ratio"] - 1) < tol


def _scaled_design(g: float, s: float = 1.0):
    """The emitted design with its output gain scaled by g (Cd, Dd x g) and Ad by s."""
    base = dd()
    return SimpleNamespace(design=base.design, ts_upper=base.ts_upper, ts_lower=base.ts_lower,
                           Ad=base.Ad * s, Bd=base.Bd, Cd=base.Cd * g, Dd=base.Dd * g,
                           current_loop=base.current_loop, ranges=base.ranges)


def test_refuses_a_word_length_that_destabilizes_the_loop():
    """Designs pushed to the edge of stability (output gain scaled to just inside the float
    stability boundary, found by bisection on an independently built closed loop, for a few
    scalings of Ad): where fixed16 rounding tips the loop over (checked independently), plan_fixed
    must refuse with a one-line error; fixed32 moves the poles a thousand times less. Plain word
    arithmetic throughout (the finer per-block arithmetic would move the poles less)."""
    A, B, C, D = fp._upper_matrices(dd())

    def rho(g, s):
        return float(np.max(np.abs(np.linalg.eigvals(_independent_loop(A * s, B, g * C, g * D)[0]))))
    found = None
    for s in np.linspace(1.0, 0.995, 11):
        lo, hi = 1.0, 1.0
        while rho(hi, s) < 1:
            hi *= 1.5
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if rho(mid, s) < 1 else (lo, mid)
        g = lo * (1 - 1e-9)
        assert rho(g, s) < 1
        q = fp.plan_fixed(_scaled_design(g, s), "fixed16", check=False, arithmetic="plain")
        if np.max(np.abs(np.linalg.eigvals(_independent_loop(*fp.quantized_upper(q))[0]))) >= 1:
            found = (g, s)
            break
    assert found is not None, "no edge design found where fixed16 quantization destabilizes the loop"
    with pytest.raises(VerificationError) as ei:
        fp.plan_fixed(_scaled_design(*found), "fixed16", arithmetic="plain")
    msg = str(ei.value)
    assert "\n" not in msg and "fixed16" in msg and "unstable" in msg and isinstance(ei.value, UserError)
    r_f = rho(*found)
    shift = {}
    for prec in fp.PRECISIONS:
        q = fp.plan_fixed(_scaled_design(*found), prec, check=False, arithmetic="plain")
        shift[prec] = abs(np.max(np.abs(np.linalg.eigvals(_independent_loop(*fp.quantized_upper(q))[0]))) - r_f)
    # fixed32 has 16 more fraction bits than fixed16: the quantization shifts the poles by 2^-16 ~ 1.5e-5 x;
    # 1e-3 leaves 65 x
    assert shift["fixed32"] < 1e-3 * shift["fixed16"]


# ---- options and rendering ---------------------------------------------------------------------

@pytest.mark.parametrize("kw,field", [({"precision": "fixed8"}, "--precision"),
                                      ({"tighten": "maybe"}, "tighten"), ({"margin": 0.5}, "margin")])
def test_bad_options_one_line(kw, field):
    args = {"precision": "fixed16"}
    args.update(kw)
    prec = args.pop("precision")
    with pytest.raises(ConfigError) as ei:
        fp.plan_fixed(dd(), prec, **args)
    assert ei.value.field == field and "\n" not in str(ei.value)
    with pytest.raises(ConfigError):
        fp.Ranges.for_design(dd(), stroke=-1.0)


def test_simulated_tightening_lowers_state_ranges():
    a, b = plan("fixed16"), plan("fixed16", "simulated")
    for i in range(a.nk):
        s = b.signals[f"x{i}"]
        assert s.simulated_peak is not None and s.bound <= a.signals[f"x{i}"].bound
        # the same min() of the same two doubles: exact; approx's default rel 1e-6 is slack only
        assert s.bound == pytest.approx(min(s.l1_bound, 2.0 * s.simulated_peak))


def _strip_comments(c: str) -> str:
    return re.sub(r"//.*", "", re.sub(r"/\*.*?\*/", "", c, flags=re.S))


@pytest.mark.parametrize("precision", fp.PRECISIONS)
def test_render_is_deterministic_integer_only_and_documented(precision):
    a = fp.render_fixed(dd(), precision, plan=plan(precision), deviation=False)
    b = fp.render_fixed(dd(), precision, plan=fp.plan_fixed(dd(), precision), deviation=False)
    assert a == b
    prefix = fp.prefix_for(precision, "S1")
    core = _strip_comments(a[f"{prefix}.c"].decode() + a[f"{prefix}.h"].decode())
    assert not re.search(r"\b(float|double)\b", core)
    assert not re.search(r"\d\.\d|\d[eE][+-]?\d|0x1p", core)          # no floating literal
    hdr = a[f"{prefix}.h"].decode()
    assert hdr.count("Scaling and overflow behaviour") == 3          # upper, current, ctrl
    for s in plan(precision).signals.values():
        assert re.search(rf"\*\s+{re.escape(s.name)}\s+.*{re.escape(s.qformat)}", hdr), s.name
    assert "double" in a[f"{prefix}_si.c"].decode()                     # conversions live apart


@pytest.mark.parametrize("precision", fp.PRECISIONS)
def test_i_ref_error_bound_holds(precision):
    """The reported guaranteed |i_ref(integer) - i_ref(float)| bound is respected by the bit-true
    model on random in-range inputs and on extreme alternating ones."""
    p = plan(precision)
    bound = p.checks["i_ref_error_bound_A"]
    A, B, C, D = fp._upper_matrices(dd())
    i_max = dd().current_loop.i_max
    rng = np.random.default_rng(5)
    R = np.array([p.ranges.stroke, p.ranges.body_velocity])
    seqs = [rng.uniform(-1, 1, (4000, 2)) * R,
            np.sign(rng.standard_normal((4000, 2))) * R * 0.999,
            np.column_stack([0.05 * np.sin(np.arange(4000) * 0.02), 0.5 * np.cos(np.arange(4000) * 0.031)])]
    worst = 0.0
    for ys in seqs:
        m = fp.FixedUpper(p)
        x = np.zeros(p.nk)
        for y in ys:
            i_f = min(max(float(C[0] @ x + D[0] @ y), -i_max), i_max)
            x = A @ x + B @ y
            worst = max(worst, abs(m.step(y) - i_f))
            assert m.status & fp.STATUS_OVERFLOW == 0
    assert worst <= bound
    assert worst > 0
