"""Discretization and the verification of the sampled design (codegen.discretize)."""

from __future__ import annotations

import dataclasses
import functools
import math

import control
import numpy as np
import pytest
from scipy.signal import cont2discrete

from codegen import params as P
from codegen.current_loop import design_current_loop
from codegen.discretize import (STATUS_NONFINITE, STATUS_RANGE, STATUS_SATURATED, check_rates,
                                dhinf_norm, discrete_closed_loop, discretize, discretize_controller,
                                sample_plant)
from codegen.errors import ConfigError, VerificationError
from codegen.realize import add_delay
from codegen.synthesis import StateSpace, synthesize_cached
from codegen.synthesis.verify import verify


@functools.lru_cache(maxsize=None)
def _dd(scheme="S1", **sampling):
    prm = P.load(None)
    if sampling:
        prm = P.override(prm, "sampling", **sampling)
    return discretize(synthesize_cached(prm, scheme, "paper"))


def _grid_norm(A, B, C, D, n=20000):
    """max sigma(G(e^{j theta})) on a dense grid (lower bound of the H-inf norm)."""
    best = 0.0
    I = np.eye(A.shape[0])
    for th in np.concatenate([np.linspace(0, math.pi, n), np.geomspace(1e-5, 0.3, n)]):
        G = C @ np.linalg.solve(np.exp(1j * th) * I - A, B) + D
        best = max(best, float(np.linalg.svd(G, compute_uv=False)[0]))
    return best


def test_sample_plant_matches_scipy_zoh():
    prm = P.load(None)
    from codegen.plant import plant
    p = plant(prm, "S2")
    B = np.hstack([p.B1, p.B2])
    Phi, Gam = sample_plant(p.A, B, 1e-3)
    Ad, Bd, *_ = cont2discrete((p.A, B, np.eye(4), np.zeros((4, 2))), 1e-3, method="zoh")
    # scipy's expm (Pade 13) vs the package's block exponential: both ~1e-15 relative on |Phi| ~ 1; atol for
    # entries that are ~0
    np.testing.assert_allclose(Phi, Ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Gam, Bd, rtol=1e-12, atol=1e-14)


def _independent_discrete_loop(dd):
    """Held road velocity -> z of the sampled loop, built with python-control only: the generalized
    plant ZOH-sampled by ``control.c2d`` and closed with the discrete controller by ``lft`` (not
    :func:`codegen.discretize.discrete_closed_loop`)."""
    p = dd.design.plant
    C = np.vstack([p.C1, p.Cy])
    D = np.block([[p.D11, p.D12], [np.zeros((2, 2))]])
    Gd = control.c2d(control.ss(p.A, np.hstack([p.B1, p.B2]), C, D), dd.ts_upper, method="zoh")
    K = control.ss(dd.Ad, dd.Bd, dd.Cd, dd.Dd, dd.ts_upper)
    cl = Gd.lft(K, nu=1, ny=2)
    return tuple(np.asarray(m) for m in (cl.A, cl.B, cl.C, cl.D))


@pytest.mark.parametrize("scheme", ["S1", "S2"])
def test_dhinf_norm_against_frequency_grid(scheme):
    """The package's discrete norm (bilinear map + Hamiltonian bisection on its own closed loop)
    against a dense frequency grid of the loop python-control builds: the grid is a lower bound
    (<= the norm up to rounding, 1e-9), and 2 x 20000 points put it within 2e-3 of the peak (the
    peak's curvature at the ~11 Hz wheel-hop resonance over a grid step of pi/20000 rad/sample)."""
    dd = _dd(scheme)
    cl = discrete_closed_loop(dd.design.plant, dd.Ad, dd.Bd, dd.Cd, dd.Dd, dd.ts_upper)
    hn, theta = dhinf_norm(cl.A, cl.Bw, cl.Cz, cl.Dz)
    Ai, Bi, Ci, Di = _independent_discrete_loop(dd)
    # same poles: the two loops are the same system
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(cl.A)), np.sort_complex(np.linalg.eigvals(Ai)),
                               rtol=1e-8, atol=1e-10)
    grid = _grid_norm(Ai, Bi, Ci, Di)
    assert grid <= hn * (1 + 1e-9)
    assert grid >= hn * (1 - 2e-3)
    if scheme != "S1":
        return
    # the peak is at the wheel-hop frequency sqrt(ku/mu) (docs/design-notes.md#invariant-point), ~11 Hz
    assert dd.verification.hinf_frequency_hz == pytest.approx(math.sqrt(200000 / 40) / (2 * math.pi), rel=0.05)


@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_default_sampling_verified(scheme):
    dd = _dd(scheme)
    v = dd.verification
    assert v.stable and v.max_abs_pole < 1
    # the closed-loop poles recomputed independently (eigenvalues of the sampled loop built by hand)
    p = dd.design.plant
    Phi, Gam = sample_plant(p.A, p.B2, dd.ts_upper)
    A = np.block([[Phi + Gam @ dd.Dd @ p.Cy, Gam @ dd.Cd], [dd.Bd @ p.Cy, dd.Ad]])
    # eigenvalues of the same closed loop formed twice: ~1e-13 relative (cond of the slowest pole ~1e3); 1e-9
    # is slack
    assert np.max(np.abs(np.linalg.eigvals(A))) == pytest.approx(v.max_abs_pole, rel=1e-9)
    assert abs(v.norm_degradation) < 0.01  # Tustin at 1 kHz: well within 10 %
    assert v.hinf_norm_continuous == dd.design.verification.hinf_norm
    b = v.bump
    for k in ("stroke_ratio", "tyre_load_ratio", "force_ratio"):
        # sampled vs continuous controller: the 1 kHz map moves the loop by <= (w ts)^2 ~ 0.5 % at the 11 Hz
        # wheel-hop mode; 2 % = 4 x
        assert b[f"peak_{k}_sampled"] == pytest.approx(b[f"peak_{k}_continuous"], rel=0.02)
    assert v.current_loop_max_abs_pole < 1


def test_bump_deviation_shrinks_with_rate():
    lo, hi = _dd("S1"), _dd("S1", rate_upper=4000.0, rate_lower=12000.0)
    for k in ("stroke_ratio", "force_ratio"):
        assert hi.verification.bump[f"max_deviation_{k}"] < 0.5 * lo.verification.bump[f"max_deviation_{k}"]
    assert abs(hi.verification.norm_degradation) < abs(lo.verification.norm_degradation)


def test_refuses_a_sampled_loop_that_is_unstable():
    """Skyhook damping c = 7e5 N s/m: continuous closed loop stable (body pole ~ -c/ms), but with the
    force held over 1 ms the body-velocity loop has the pole 1 - c ts / ms ~ -1.2: refused."""
    prm = P.load(None)
    d = synthesize_cached(prm, "S1", "paper")
    sky = StateSpace(A=-np.eye(1), B=np.zeros((1, 2)), C=np.zeros((1, 1)), D=np.array([[0.0, -7e5]]))
    ver = verify(d.plant, sky, d.rho)
    assert ver.stable
    fake = dataclasses.replace(d, controller=sky, verification=ver)
    check_rates(fake)  # the rate rule alone does not catch it
    with pytest.raises(VerificationError, match="unstable"):
        discretize(fake)
    # the same controller sampled fast enough is accepted
    prm_fast = P.override(prm, "sampling", rate_upper=5000.0, rate_lower=10000.0)
    fast = dataclasses.replace(fake, params=prm_fast, current_loop=design_current_loop(prm_fast))
    assert discretize(fast).verification.stable


def test_refuses_norm_degradation_beyond_limit():
    dd = _dd("S2", method="zoh", delay=True, rate_upper=500.0)
    deg = dd.verification.norm_degradation
    # recomputed here: norm of python-control's sampled loop (grid, within 2e-3: see the grid test)
    # over the continuous norm minus 1
    grid = _grid_norm(*_independent_discrete_loop(dd))
    assert deg == pytest.approx(grid / dd.design.verification.hinf_norm - 1, abs=2e-3 * (1 + deg))
    # accepted at the default limit (params: sampling.max_norm_degradation = 0.10), and > 0 so that
    # half of it is a limit the design violates
    assert 0 < deg < P.load(None).sampling.max_norm_degradation
    with pytest.raises(VerificationError, match="max_norm_degradation"):
        _dd("S2", method="zoh", delay=True, rate_upper=500.0, max_norm_degradation=deg / 2)


def test_rate_below_twice_fastest_pole_is_a_config_error():
    d = synthesize_cached(P.override(P.load(None), "sampling", rate_upper=250.0), "S1", "paper")
    fastest = np.max(np.abs(d.verification.closed_loop_poles)) / (2 * math.pi)
    assert 250.0 < 2 * fastest
    with pytest.raises(ConfigError, match="sampling.rate_upper") as e:
        discretize(d)
    assert "\n" not in str(e.value)


def test_delay_shifts_the_output_by_one_sample():
    d = synthesize_cached(P.load(None), "S1", "paper")
    k = discretize_controller(d.controller, 1e-3)
    kd = discretize_controller(d.controller, 1e-3, delay=True)
    rng = np.random.default_rng(0)
    Y = rng.normal(size=(200, 2)) * [0.01, 0.1]

    def run(s):
        x = np.zeros(s.Ad.shape[0])
        out = []
        for y in Y:
            out.append(float(s.Cd[0] @ x + s.Dd[0] @ y))
            x = s.Ad @ x + s.Bd @ y
        return np.array(out)
    a, b = run(k), run(kd)
    assert b[0] == 0.0
    # the same recursion one sample later: equal but for the order of the two updates (~1e-15); atol 1e-9 A on
    # |i_ref| up to 11 A
    np.testing.assert_allclose(b[1:], a[:-1], rtol=1e-12, atol=1e-9)
    A2, B2, C2, D2 = add_delay(k.Ad, k.Bd, k.Cd, k.Dd)
    np.testing.assert_array_equal(A2, kd.Ad)


def test_prewarped_tustin_exact_at_the_prewarp_frequency():
    d = synthesize_cached(P.load(None), "S1", "paper")
    f = 11.0
    k = discretize_controller(d.controller, 1e-3, "tustin", prewarp_hz=f)
    w = 2 * math.pi * f
    c = d.controller
    Gc = c.C @ np.linalg.solve(1j * w * np.eye(4) - c.A, c.B) + c.D
    Gd = k.Cd @ np.linalg.solve(np.exp(1j * w * 1e-3) * np.eye(4) - k.Ad, k.Bd) + k.Dd
    # prewarped Tustin is exact at f: what is left is the 4x4 solves' round-off (cond ~1e4 x 1e-16 ~ 1e-12);
    # 1e-9 leaves 1000 x
    np.testing.assert_allclose(Gd, Gc, rtol=1e-9)
    k0 = discretize_controller(d.controller, 1e-3, "tustin")
    G0 = k0.Cd @ np.linalg.solve(np.exp(1j * w * 1e-3) * np.eye(4) - k0.Ad, k0.Bd) + k0.Dd
    assert np.max(np.abs(G0 - Gc)) > 1e3 * np.max(np.abs(Gd - Gc))


def test_bad_method_and_prewarp():
    d = synthesize_cached(P.load(None), "S1", "paper")
    with pytest.raises(ConfigError, match="--method"):
        discretize_controller(d.controller, 1e-3, "euler")
    with pytest.raises(ConfigError, match="prewarp"):
        discretize_controller(d.controller, 1e-3, "zoh", prewarp_hz=10.0)


def test_upper_reference_fault_and_saturation_logic():
    dd = _dd("S1")
    ref = dd.upper_reference()
    ref.step([0.01, 0.1])
    xi = ref.xi.copy()
    assert ref.step([math.nan, 0.0]) == 0.0 and ref.status == STATUS_NONFINITE
    assert ref.step([0.0, 2 * dd.ranges.body_velocity]) == 0.0 and ref.status == STATUS_RANGE
    np.testing.assert_array_equal(ref.xi, xi)
    out = ref.step([0.15, 0.0])
    assert abs(out) == dd.i_max and ref.status == STATUS_SATURATED
    assert ref.faults == STATUS_NONFINITE | STATUS_RANGE | STATUS_SATURATED
