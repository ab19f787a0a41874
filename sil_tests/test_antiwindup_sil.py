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
    prm = P.load(None)
    em = build(prm, "S1", precision=precision)
    L = sil.load(em)
    up = L.upper()
    nk = em.discrete.nk
    limit = 2.0 * np.asarray(em.discrete.anti_windup.state_bound)
    for bad in (np.full(nk, np.nan), np.r_[np.inf, np.zeros(nk - 1)], np.r_[np.zeros(nk - 1), 3.0 * limit[-1]]):
        up.reset()
        up.step([0.01, 0.1])
        assert up.status == 0
        up.set_state(bad)
        i = up.step([0.01, 0.1])
        assert i == 0.0
        assert up.status & OVERFLOW and up.faults & OVERFLOW
        assert np.array_equal(up.xi, np.zeros(nk))
        # the next step runs normally again from the reset state
        up.step([0.01, 0.1])
        assert up.status == 0 and np.all(np.isfinite(up.xi))
    # the Python reference does the same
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
