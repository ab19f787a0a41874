"""Anti-windup of the upper controller in the generated C (docs/design-notes.md#upper-anti-windup):
the acceptance run of issue 11 in SIL (float and fixed32 C), the OVERFLOW guard of a non-finite
or out-of-range state, and unsaturated runs unchanged bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

import fixedcommon as fc
from codegen import fixedpoint as fp
from codegen import params as P
from codegen import road as R
from codegen import sil
from codegen.cli.simulate import check_finite
from codegen.emit import build, discrete_design
from codegen.energy import metrics
from codegen.simulate import simulate
from codegen.targets import build as tbuild
from codegen.targets import pil

OVERFLOW = 8


def _class_e():
    return R.iso8608("E", 60.0, 20.0, seed=0)


def _finite_metrics(res):
    check_finite(res)      # the CLI's divergence check: raises on a NaN signal
    m = metrics(res)
    nums = [v for v in m.values() if isinstance(v, float)]
    assert nums and all(math.isfinite(v) for v in nums)
    return m


@pytest.mark.parametrize("precision", ["float", "double"])
def test_hinf_class_e_in_sil_is_finite_and_the_state_bounded(precision):
    prm = P.load(None)
    em = build(prm, "S2", mode="hinf", precision=precision)
    dd = em.discrete
    assert np.max(np.abs(np.linalg.eigvals(dd.Ad))) > 1.2      # open-loop-unstable controller
    L = sil.load(em)
    res = simulate(prm, _class_e(), L.upper(), L.lower(), label="S2")
    assert res.engine == "c"
    _finite_metrics(res)
    # the bound of the emitted coordinates, recomputed here from F = Ad - L Cd (brute-force l1 sum)
    Lg = np.asarray(dd.anti_windup.L, float)
    F = np.asarray(dd.Ad, float) - np.outer(Lg, np.asarray(dd.Cd, float)[0])
    M = np.hstack([np.asarray(dd.Bd, float) - np.outer(Lg, np.asarray(dd.Dd, float)[0]), Lg[:, None]])
    G, T = np.zeros_like(M), M.copy()
    for _ in range(20_000):
        G += np.abs(T)
        T = F @ T
    assert np.max(np.abs(T)) < 1e-12
    bound = G @ np.array([dd.ranges.stroke, dd.ranges.body_velocity, prm.limits.umax])
    # the code's l1 sum stops at a tail of L1_TOL = 1e-9 relative, this one after 20 000 terms
    # (tail < 1e-12) and the recorded bound is rounded to 10 digits; 1e-5 is slack over both
    assert 0 < res.max_abs_controller_state <= np.max(bound) * (1 + 1e-5)
    assert res.controller_state_bound == pytest.approx(float(np.max(bound)), rel=1e-5)


@pytest.mark.slow
def test_hinf_class_e_in_fixed32_sil_is_finite():
    """The fixed32 C of the same design (integers: its state cannot be non-finite; the formats
    hold the conditioned bound) on the same road, through ctypes in the simulator's loop."""
    prm = P.load(None)
    dd = discrete_design(prm, "S2", mode="hinf")
    plan = fp.plan_fixed(dd, "fixed32")
    files = dict(fp.render_fixed(dd, "fixed32", plan=plan, deviation=False))
    prefix = fp.prefix_for("fixed32", "S2")
    files["sil_batch.c"] = tbuild.data_text("sil_batch.c")
    files["pil_config.h"] = pil.pil_config_fixed(prefix, plan.word)
    fc.require_tools("gcc")
    so = tbuild.host_compile(files, [f"{prefix}.c", "sil_batch.c"], fc.workdir("aw-fx32-hinf"),
                             shared="libfx.so", cc="gcc", flags=())
    lib = fc.FixedLib(so, plan.word)
    up, lo = fc.CUpper(lib, plan), fc.CCurrent(lib, plan)
    res = simulate(prm, _class_e(), up, lo, label="S2 fixed32")
    m = _finite_metrics(res)
    # the integer C and its bit-true model agree on this whole run (same inputs, same schedule)
    res_model = simulate(prm, _class_e(), fp.FixedUpper(plan), fp.FixedCurrentLoop(plan), label="model")
    np.testing.assert_array_equal(res.lower_u, res_model.lower_u)
    assert m["peak_force_ratio"] > 1.0      # the limits were active (the run is a saturation test)


@pytest.mark.parametrize("precision", ["float", "double"])
def test_non_finite_or_out_of_range_state_sets_overflow_returns_0_and_resets(precision):
    """docs/design-notes.md#upper-anti-windup: a non-finite state is caught at the first step whose
    output uses it (that output is non-finite itself); a state that no output uses yet is caught
    when it reaches the output through the products the C computes (here, independently: the
    non-zero pattern of AD and CD); an out-of-range finite state at the first limited step. Every
    output before is finite and within +-I_MAX; the caught step gives 0 A, OVERFLOW, state zero."""
    prm = P.load(None)
    em = build(prm, "S1", precision=precision)
    L = sil.load(em)
    up = L.upper()
    dd = em.discrete
    nk = dd.nk
    limit = 2.0 * np.asarray(dd.anti_windup.state_bound)
    in_out = np.asarray(dd.Cd, float)[0] != 0.0
    reach = np.asarray(dd.Ad, float).T != 0.0          # reach[j, i]: x_j enters the update of x_i
    assert not in_out.all()                             # S1 has states the output does not use

    def delay(j):
        seen = np.zeros(nk, bool)
        seen[j] = True
        for k in range(nk):
            if np.any(seen & in_out):
                return k
            seen = seen | np.any(reach[seen], axis=0)
        raise AssertionError(f"state {j} never reaches the output")

    def caught_after(bad, y=(0.01, 0.1), n=20):
        up.reset()
        up.step(list(y))
        assert up.status == 0
        up.set_state(bad)
        for k in range(n):
            i = up.step(list(y))
            if up.status & OVERFLOW:
                assert i == 0.0 and up.faults & OVERFLOW
                assert np.array_equal(up.xi, np.zeros(nk))
                # the next step runs normally again from the reset state
                up.step(list(y))
                assert up.status == 0 and np.all(np.isfinite(up.xi))
                return k
            assert math.isfinite(i) and abs(i) <= dd.i_max
        raise AssertionError(f"state {bad} not caught in {n} steps")

    assert caught_after(np.full(nk, np.nan)) == 0
    for j in range(nk):
        for v in (np.nan, np.inf, -np.inf):
            bad = np.zeros(nk)
            bad[j] = v
            assert caught_after(bad) == delay(j), (j, v)
    assert max(delay(j) for j in range(nk)) == 1
    # an out-of-range finite state in a state the output does not use: its first limited step
    j = int(np.flatnonzero(~in_out)[-1])
    bad = np.zeros(nk)
    bad[j] = 3.0 * limit[j]
    k = caught_after(bad)
    assert 1 <= k <= 5
    # the Python reference does the same for a state every output uses
    ref = em.discrete.upper_reference()
    ref.xi = np.full(nk, np.nan)
    assert ref.step([0.01, 0.1]) == 0.0 and ref.status & OVERFLOW and not np.any(ref.xi)


def test_unsaturated_c_run_is_unchanged_by_the_conditioning():
    """Class A at 30 km/h reaches no limit: the C with and without anti-windup gives the same
    trajectory bit for bit."""
    prm = P.load(None)
    none = P.override(prm, "anti_windup", upper="none")
    road = R.iso8608("A", 30.0, 5.0, seed=2)
    runs = []
    for p in (prm, none):
        L = sil.load(build(p, "S2", precision="float"))
        runs.append(simulate(p, road, L.upper(), L.lower()))
    a, b = runs
    assert np.max(np.abs(a.lower_i_ref)) < 0.9 * P.load(None).i_max
    assert np.array_equal(a.lower_u, b.lower_u) and np.array_equal(a.states, b.states)


@pytest.mark.parametrize("precision", ["fixed16", "fixed32"])
def test_fixed_anti_windup_rows_and_applied_report_at_their_edges_match_the_bit_true_model(precision):
    """The anti-windup rows and ``<prefix>_upper_applied`` of the integer C (fixed32: 32-bit forms
    of the int64 expressions, docs/design-notes.md#upper-anti-windup) against the bit-true model
    (exact Python integers), step by step: inputs at and near their limits (held saturation),
    reports at +-(aw_i_max_meas_q - 1, aw_i_max_meas_q, + 1), the sensor limit and beyond."""
    import ctypes
    p = fc.plan(precision)
    assert p.aw_rows
    lib = fc.host_lib(precision)
    buf = ctypes.create_string_buffer(lib.lib.sil_upper_size())
    lib.lib.sil_upper_init(buf)
    st = ctypes.c_uint(0)
    model = fp.FixedUpper(p)
    model.reset()
    rng = np.random.default_rng(7)
    q = p.aw_i_max_meas_q
    edges = [q - 1, q, q + 1, p.i_meas_lim_q, p.i_meas_lim_q + 1, 0, 1, -1, q // 2]
    wmax = (1 << (p.word - 1)) - 1
    edges = [e for e in edges if -wmax <= e <= wmax]
    reports = edges + [-e for e in edges]
    n_sat = 0
    for k in range(3000):
        a = int(rng.integers(-p.stroke_lim_q, p.stroke_lim_q + 1))
        b = int(rng.integers(-p.body_velocity_lim_q, p.body_velocity_lim_q + 1))
        if k % 3 == 0:          # inputs at the limits: the output limited for several steps
            a = p.stroke_lim_q if (k // 60) % 2 else -p.stroke_lim_q
        i_c = lib.lib.sil_upper_step(buf, a, b, ctypes.byref(st))
        i_m = model.step_int(a, b)
        assert i_c == i_m and st.value == model.status, k
        n_sat += bool(model.status & 4)
        if k % 2 == 0:
            r = reports[(k // 2) % len(reports)] if k % 4 == 0 else int(rng.integers(-q, q + 1))
            lib.lib.sil_upper_applied(buf, r)
            model.applied_int(r)
    assert n_sat > 300          # the rows ran often
