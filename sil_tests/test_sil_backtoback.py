"""Open-loop back-to-back: generated C (gcc and clang, strict flags) against the Python reference
of the discrete design, on sensor sequences of the bump and class-C closed loops and on random
bounded inputs.

double: equal to 1e-12 relative (to the peak of the signal). float: within the bound derived from
the realization (:func:`codegen.realize.float_error_bound`; derivation in its docstring), which is
checked to be meaningful (well below the signal) as well as not exceeded.
"""

from __future__ import annotations

import numpy as np
import pytest

from codegen.realize import float_error_bound
from silcommon import (COMPILERS, SCHEMES, ctrl_inputs, emission, library, lower_inputs,
                       run_reference_ctrl, run_reference_lower, run_reference_upper, upper_inputs)

KINDS = ("bump", "road", "random")


@pytest.mark.parametrize("compiler", COMPILERS)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_double_upper_equals_reference(scheme, compiler):
    dd = emission(scheme, "double").discrete
    for kind in KINDS:
        Y = upper_inputs(scheme, kind)
        ref, _, st_ref = run_reference_upper(dd, Y)
        up = library(scheme, "double", compiler).upper()
        out, st = up.run(Y)
        scale = np.max(np.abs(ref))
        # 5 % of i_max: the scenario must drive the controller, or the 1e-12 comparison is vacuous; 1e-12 ~
        # 4500 eps (summation order only)
        assert scale > 0.05, "the scenario must drive the controller"
        assert np.max(np.abs(out - ref)) <= 1e-12 * scale, (scheme, kind)
        assert np.array_equal(st, st_ref), (scheme, kind)


@pytest.mark.parametrize("compiler", COMPILERS)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_double_current_loop_and_two_layer_equal_reference(scheme, compiler):
    dd = emission(scheme, "double").discrete
    L = library(scheme, "double", compiler)
    for kind in KINDS:
        U = lower_inputs(scheme, kind)
        ref, st_ref = run_reference_lower(dd, U)
        out, st = L.lower().run(U)
        # double C vs the Python reference: only the summation order differs (~n eps per step through the
        # stable controller, n <= 6); 1e-12 ~ 4500 eps of the peak
        assert np.max(np.abs(out - ref)) <= 1e-12 * np.max(np.abs(ref)), (scheme, kind)
        assert np.array_equal(st, st_ref)
    # Two-layer composition: the Python schedule (TwoLayerReference) with the C upper block inside
    # must reproduce the C two-layer step. (With the numpy upper inside, 1-ulp differences of i_ref
    # are integrated open-loop by the current loop's integrator over 30 000 samples: ~1e-12
    # relative drift, which is arithmetic, not a defect; the closed-loop tests cover that case.)
    V = ctrl_inputs(scheme, "bump")
    tl = dd.two_layer_reference()
    tl.upper = L.upper()
    tl.reset()
    ref = np.array([tl.step(v[:2], v[2]) for v in V])
    out, _ = L.two_layer().run(V)
    # double C vs the Python reference: only the summation order differs (~n eps per step through the stable
    # controller, n <= 6); 1e-12 ~ 4500 eps of the peak
    assert np.max(np.abs(out - ref)) <= 1e-12 * np.max(np.abs(ref))
    # and against the all-Python reference while the open-loop integrator has not yet amplified
    # the 1-ulp differences of i_ref (the first upper periods, before the current loop saturates)
    ref_py = run_reference_ctrl(dd, V[:200])
    assert np.max(np.abs(out[:200] - ref_py)) <= 1e-12 * np.max(np.abs(ref_py))


@pytest.mark.parametrize("compiler", COMPILERS)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_float_upper_within_derived_bound(scheme, compiler):
    dd = emission(scheme, "float").discrete
    for kind in KINDS:
        Y = upper_inputs(scheme, kind)
        ref, X, st_ref = run_reference_upper(dd, Y)
        assert not np.any(st_ref & 3), "valid inputs only"
        out, _ = library(scheme, "float", compiler).upper().run(Y)
        bound = float_error_bound(dd.Ad, dd.Bd, dd.Cd, dd.Dd, dd.realization.blocks, delay=dd.delay,
                                  form=dd.realization.form, phi=dd.phi, y=Y, xi=X, i_ref=ref)
        err = np.abs(out - ref)
        assert np.all(err <= bound), (scheme, kind, float(np.max(err / np.maximum(bound, 1e-300))))
        # the bound is informative: below 1e-3 of the signal's peak ...
        assert np.max(bound) < 1e-3 * np.max(np.abs(ref)), (scheme, kind)
        # ... and float arithmetic is really in use (double C would be ~1e-16)
        assert np.max(err) > 1e-9 * np.max(np.abs(ref))


def test_float_bound_holds_with_delay():
    em = emission("S2", "float", delay=True)
    dd = em.discrete
    assert dd.delay and dd.nk == 5
    from codegen import sil
    up = sil.load(em, "gcc").upper()
    Y = upper_inputs("S2", "random")
    ref, X, _ = run_reference_upper(dd, Y)
    out, _ = up.run(Y)
    assert out[0] == 0.0 and ref[0] == 0.0  # the delay: the first output is the initial state
    bound = float_error_bound(dd.Ad, dd.Bd, dd.Cd, dd.Dd, dd.realization.blocks, delay=True,
                              form=dd.realization.form, phi=dd.phi, y=Y, xi=X, i_ref=ref)
    assert np.all(np.abs(out - ref) <= bound)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_float_current_loop_within_derived_bound_and_composition_exact(scheme):
    from codegen.sil import current_loop_float_bound

    dd = emission(scheme, "float").discrete
    L = library(scheme, "float", "gcc")
    U = lower_inputs(scheme, "bump")
    ref = dd.lower_reference()
    out_ref, sig = np.empty(len(U)), np.empty(len(U))
    for k, (a, b) in enumerate(U):
        sig[k] = ref.state.sigma
        out_ref[k] = ref.step(a, b)
    out, _ = L.lower().run(U)
    i_ref = np.clip(U[:, 0], -dd.i_max, dd.i_max)
    bound = current_loop_float_bound(dd.current_loop, i_ref, U[:, 1], sig)
    err = np.abs(out - out_ref)
    assert np.all(err <= bound), float(np.max(err / bound))
    assert np.max(err) > 0  # float arithmetic really in use
    # the two-layer step in float is exactly the composition of the two float blocks
    V = ctrl_inputs(scheme, "bump")
    tl = dd.two_layer_reference()
    tl.upper, tl.lower = L.upper(), L.lower()
    tl.reset()
    comp = np.array([tl.step(v[:2], v[2]) for v in V])
    out2, _ = L.two_layer().run(V)
    assert np.array_equal(out2, comp)


@pytest.mark.parametrize("opts", [dict(realization="schur"), dict(realization="direct"),
                                  dict(method="zoh"), dict(method="tustin", prewarp_hz=11.0, delay=True)])
def test_double_variants_equal_reference(opts):
    """Other realizations and discretizations render to C that equals their Python reference."""
    from codegen import sil

    em = emission("S2", "double", **opts)
    dd = em.discrete
    up = sil.load(em, "clang").upper()
    Y = upper_inputs("S2", "bump")
    ref, _, _ = run_reference_upper(dd, Y)
    out, _ = up.run(Y)
    # double C vs the Python reference: only the summation order differs (~n eps per step through the stable
    # controller, n <= 6); 1e-12 ~ 4500 eps of the peak
    assert np.max(np.abs(out - ref)) <= 1e-12 * np.max(np.abs(ref)), opts
