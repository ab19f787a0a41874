"""SIL of the fixed-point C: bit-identical to the bit-true Python model over >= 100 000 samples
(road-driven, random within range, random anywhere in the word), UBSan-clean under extreme inputs,
and closed-loop metrics of the C (not the model) against the float reference."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

import fixedcommon as fc
from codegen import fixedpoint as fp
from codegen import params as P
from codegen import road as R
from codegen.energy import metrics
from codegen.simulate import simulate

N_MIN = 100_000


def _reference_runs():
    prm = P.load(None)
    runs = []
    for rd in (R.bump(prm), R.iso8608("C", 30.0, 60.0, seed=3)):
        up, lo = fp._float_controllers(fc.dd())
        runs.append(simulate(prm, rd, up, lo))
    return runs


_RUNS = None


def reference_runs():
    global _RUNS
    if _RUNS is None:
        _RUNS = _reference_runs()
    return _RUNS


def upper_inputs(p: fp.FixedPlan) -> tuple[np.ndarray, np.ndarray]:
    """Integer (stroke, body velocity): bump + class-C closed loop, then random within the
    plausibility limits, then random anywhere in the word (mostly beyond range)."""
    ys = []
    for r in reference_runs():
        step = int(round(p.ts_upper / p.ts_lower)) * r.substeps
        ys.append(r.states[:-1:step, :2])
    y = np.vstack(ys)
    fs, fv = p.signals["stroke"].frac, p.signals["body_velocity"].frac
    s = [fp.quantize(float(v), fs, p.word) for v in y[:, 0]]
    v = [fp.quantize(float(x), fv, p.word) for x in y[:, 1]]
    rng = np.random.default_rng(11)
    n_in, n_out = 20_000, N_MIN - len(s) - 20_000 + 1000
    lim = np.array([p.stroke_lim_q, p.body_velocity_lim_q])
    inr = np.round(rng.uniform(-1, 1, (n_in, 2)) * lim).astype(np.int64)
    inr[::50] = np.sign(inr[::50]) * lim            # exactly at the limits
    out = rng.integers(p.wmin, p.wmax + 1, (n_out, 2))
    out[::3] = inr[: len(out[::3])]                 # interleave in-range samples: recover, re-saturate
    S = np.concatenate([s, inr[:, 0], out[:, 0]])
    V = np.concatenate([v, inr[:, 1], out[:, 1]])
    return S, V


def current_inputs(p: fp.FixedPlan) -> tuple[np.ndarray, np.ndarray]:
    fr, fm = p.signals["i_ref"].frac, p.signals["i_meas"].frac
    a, b = [], []
    for r, n in zip(reference_runs(), (30_000, 40_000)):
        a += [fp.quantize(float(x), fr, p.word) for x in r.lower_i_ref[:n]]
        b += [fp.quantize(float(x), fm, p.word) for x in r.lower_i_meas[:n]]
    rng = np.random.default_rng(12)
    n = 15_000
    ra = np.round(rng.uniform(-1.2, 1.2, n) * p.i_max_q).astype(np.int64)   # beyond i_max too
    rb = np.round(rng.uniform(-1, 1, n) * p.i_meas_lim_q).astype(np.int64)
    wa = rng.integers(p.wmin, p.wmax + 1, n)
    wb = rng.integers(p.wmin, p.wmax + 1, n)
    wb[::4] = rb[::4]
    return np.concatenate([a, ra, wa]), np.concatenate([b, rb, wb])


def model_upper(p, S, V):
    m = fp.FixedUpper(p)
    out = np.empty(len(S), np.int64)
    st = np.empty(len(S), np.int64)
    for k, (s, v) in enumerate(zip(S.tolist(), V.tolist())):
        out[k] = m.step_int(s, v)
        st[k] = m.status
    return out, st


def model_current(p, A, B):
    m = fp.FixedCurrentLoop(p)
    out = np.empty(len(A), np.int64)
    st = np.empty(len(A), np.int64)
    for k, (a, b) in enumerate(zip(A.tolist(), B.tolist())):
        out[k] = m.step_int(a, b)
        st[k] = m.status
    return out, st


CASES = [("fixed16", "none", "gcc", ()), ("fixed32", "none", "gcc", ()),
         ("fixed32", "none", "gcc", ("-DREGEN_FX_SPLIT_MUL",)),
         ("fixed16", "simulated", "clang", ()), ("fixed32", "simulated", "clang", ("-DREGEN_FX_SPLIT_MUL",))]


@pytest.mark.parametrize("precision,tighten,cc,flags", CASES)
def test_c_bit_identical_to_model(precision, tighten, cc, flags):
    p = fc.plan(precision, tighten)
    lib = fc.host_lib(precision, tighten, cc, flags)
    S, V = upper_inputs(p)
    A, B = current_inputs(p)
    assert len(S) >= N_MIN and len(A) >= N_MIN
    c_out, c_st = lib.batch_upper(S, V)
    m_out, m_st = model_upper(p, S, V)
    bad = np.flatnonzero((c_out != m_out) | (c_st != m_st))
    assert bad.size == 0, f"upper: first mismatch at {bad[:5]}: C {c_out[bad[:5]]} model {m_out[bad[:5]]}"
    c_u, c_us = lib.batch_current(A, B)
    m_u, m_us = model_current(p, A, B)
    bad = np.flatnonzero((c_u != m_u) | (c_us != m_us))
    assert bad.size == 0, f"current: first mismatch at {bad[:5]}: C {c_u[bad[:5]]} model {m_u[bad[:5]]}"
    # the sequences really drive every path (a test that cannot fail proves nothing)
    assert np.any(m_st & fp.STATUS_RANGE) and np.any(m_st & fp.STATUS_SATURATED)
    assert np.any(m_us & fp.STATUS_RANGE) and np.any(m_us & fp.STATUS_SATURATED)
    assert np.any(np.abs(m_u) == p.u_max_q) and np.any(m_out == 0)
    if tighten == "simulated":
        assert np.any(m_st & fp.STATUS_OVERFLOW), "tightened ranges should saturate a state"
    else:
        assert not np.any(m_st & fp.STATUS_OVERFLOW), "l1 ranges are a guarantee: no state may saturate"


def _extreme_inputs(p: fp.FixedPlan) -> dict:
    """Every combination of the word limits, the plausibility limits +/- 1 and 0, plus the PIL
    sequence with its random full-word section."""
    ins = fc.pil.fixed_inputs(p, fc.sequence(), n_extreme=400)
    vals = lambda lim: sorted({min(max(v, p.wmin), p.wmax) for v in  # noqa: E731
                               (p.wmin, p.wmin + 1, -lim - 1, -lim, -1, 0, 1, lim, lim + 1, p.wmax)})
    combos = [(a, b, c) for a in vals(p.stroke_lim_q) for b in vals(p.body_velocity_lim_q)
              for c in vals(p.i_meas_lim_q)]
    r = ins["ratio"]
    for a, b, c in combos:
        ins["stroke"].append(a)
        ins["body_velocity"].append(b)
        ins["i_meas"] += [c] * r
    return ins


@pytest.mark.parametrize("precision,tighten", [("fixed16", "none"), ("fixed32", "simulated")])
@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_ubsan_clean_extreme_inputs(precision, tighten, cc):
    p = fc.plan(precision, tighten)
    ins = _extreme_inputs(p)
    exe = fc.ubsan_exe(precision, tighten, cc, ins)
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "runtime error" not in r.stderr, r.stderr[:2000]
    assert r.stdout == fc.pil.model_output(p, ins)   # the model also checks every C type range


def test_split_multiply_matches_long_multiply():
    """fx_mul (the Cortex-M0 form of the 32x32->64 product) gives the same outputs as the long
    multiply on the host."""
    lib32 = fc.host_lib("fixed32", "none", "gcc", ("-DREGEN_FX_SPLIT_MUL",))
    plain = fc.host_lib("fixed32", "none", "gcc", ())
    p = fc.plan("fixed32")
    S, V = upper_inputs(p)
    a, _ = lib32.batch_upper(S[:5000], V[:5000])
    b, _ = plain.batch_upper(S[:5000], V[:5000])
    assert np.array_equal(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("precision", fc.PRECISIONS)
def test_closed_loop_metrics_of_the_c(precision):
    """The C (through ctypes) in the closed loop: fixed32 within 1 % of float, fixed16 within the
    bound the tool reports, on the bump and the configured class-C road (60 s at 30 km/h, another
    seed and a longer stretch than the 5 s the tool measured its bound on)."""
    prm = P.load(None)
    dd = fc.dd()
    p = fc.plan(precision)
    reported = fp.closed_loop_deviation(dd, p)
    bound = 0.01 if precision == "fixed32" else reported["bound_rel"]
    lib = fc.host_lib(precision)
    worst = 0.0
    for rd in (R.bump(prm), R.iso8608(prm.road.iso_class, prm.road.speed_kmh, prm.road.duration, seed=7)):
        up, lo = fp._float_controllers(dd)
        mf = metrics(simulate(prm, rd, up, lo), prm)
        mc = metrics(simulate(prm, rd, fc.CUpper(lib, p), fc.CCurrent(lib, p)), prm)
        for k in fp.METRIC_KEYS:
            rel = abs(mc[k] - mf[k]) / abs(mf[k])
            worst = max(worst, rel)
            assert rel <= bound, f"{precision} {rd.name} {k}: C {mc[k]:.6g} float {mf[k]:.6g} ({rel:.2%} > {bound:.2%})"
    assert worst > 0  # quantization is visible: the comparison is not vacuous


@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
@pytest.mark.parametrize("precision", fc.PRECISIONS)
def test_all_schemes_and_the_two_layer_block(scheme, precision):
    """Every scheme's emission (upper, current and the scheduled two-layer ctrl block) equals the
    model over the PIL sequence of that scheme (bump, class-C road, extreme section)."""
    p = fc.plan(precision, "none", scheme)
    lib = fc.host_lib(precision, "none", "gcc", (), scheme)
    ins = fc.pil.fixed_inputs(p, fc.sequence(scheme))
    r = ins["ratio"]
    S = np.repeat(np.asarray(ins["stroke"]), r)      # the ctrl block samples them every r-th step
    V = np.repeat(np.asarray(ins["body_velocity"]), r)
    I = np.asarray(ins["i_meas"])
    c = lib.batch_ctrl(S, V, I)
    m = fp.FixedTwoLayer(p)
    want = np.array([m.step_int(int(a), int(b), int(i)) for a, b, i in zip(S, V, I)])
    assert np.array_equal(c, want)
    # the ctrl block is exactly upper + current on the same schedule, with the anti-windup report
    # of a supply-limited period (<prefix>_upper_applied) before the next upper step
    import ctypes
    L = lib.lib
    ub, cb = ctypes.create_string_buffer(L.sil_upper_size()), ctypes.create_string_buffer(L.sil_current_size())
    L.sil_upper_init(ub)
    L.sil_current_init(cb)
    st = ctypes.c_uint(0)
    u2, limited, reports, i_ref = [], False, 0, 0
    for k in range(len(I)):
        if k % r == 0:
            if limited:
                L.sil_upper_applied(ub, lib.ct(int(I[k - 1])))  # the period's last sample
                reports += 1
            limited = False
            i_ref = L.sil_upper_step(ub, int(S[k]), int(V[k]), ctypes.byref(st))
        u2.append(L.sil_current_step(cb, i_ref, int(I[k]), ctypes.byref(st)))
        limited = limited or bool(st.value & 4)
    assert np.array_equal(c, np.array(u2))
    assert reports > 0  # the sequence's extreme section limits the supply: the report is exercised
