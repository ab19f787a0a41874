"""The shared RMS-output (H2) LMIs of codegen.synthesis.h2 (used by the comfort and the supply-aware
designs), the road intensity of codegen.road and the Gaussian exceedance, each against an
independent computation: a Lyapunov equation on the recovered closed loop written here, the ISO 8608
formula with the class's Gd(n0) typed in, and the normal distribution of scipy.stats."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg as sla
from scipy import stats

from codegen import params as P
from codegen import road as R
from codegen.plant import plant
from codegen.synthesis import h2
from codegen.synthesis.lmi import _OK, _Problem, scale_plant, scaling_for
from codegen.synthesis.recover import recover


def test_velocity_intensity_is_half_the_iso_8608_velocity_psd():
    # class C: Gd(n0) = 256e-6 m^3 at n0 = 0.1 cycles/m; 30 km/h
    q = 0.5 * (2 * math.pi * 0.1) ** 2 * 256e-6 * 30.0 / 3.6
    # the same products in another order: round-off only (1e-12)
    assert R.velocity_intensity("C", 30.0) == pytest.approx(q, rel=1e-12)
    assert R.velocity_intensity("c", 30.0) == R.velocity_intensity("C", 30.0)
    # one class up is 4 x Gd(n0); twice the speed twice the intensity (exact powers of two)
    assert R.velocity_intensity("D", 60.0) == 8 * R.velocity_intensity("C", 30.0)
    # the road the simulator drives reports the same PSD: class E, Gd(n0) = 4096e-6 m^3, 60 km/h
    # (typed-in formula; round-off only, 1e-12)
    road = R.iso8608("E", 60.0, duration=1.0)
    psd_e = (2 * math.pi * 0.1) ** 2 * 4096e-6 * 60.0 / 3.6
    assert road.info["velocity_psd_one_sided"] == pytest.approx(psd_e, rel=1e-12)


def test_gaussian_exceedance_against_scipy_normal():
    # P(|N(0, 1)| > 1) from the normal distribution; round-off of the special functions (1e-12)
    assert h2.gaussian_quantile(2 * stats.norm.sf(1.0)) == pytest.approx(1.0, rel=1e-12)
    assert h2.saturation_fraction(3.0, 1.5) == pytest.approx(2 * stats.norm.sf(2.0), rel=1e-12)
    assert h2.saturation_rms(48.0, 0.05) == pytest.approx(48.0 / stats.norm.ppf(0.975), rel=1e-12)
    assert h2.saturation_fraction(1.0, 0.0) == 0.0
    assert h2.saturation_fraction(1.0, math.inf) == 1.0


def _closed_loop_output_variance(sp_plant, k, c_x, e_u):
    """E[z^2] of z = c_x x + e_u u on unit-intensity white road velocity, SI, from the closed loop
    written here (u = Dk y + Ck xi, xi' = Ak xi + Bk y, y = Cy x; Dy = 0)."""
    p = sp_plant
    A = np.block([[p.A + p.B2 @ k.D @ p.Cy, p.B2 @ k.C], [k.B @ p.Cy, k.A]])
    B = np.vstack([p.B1, np.zeros((k.A.shape[0], 1))])
    c = np.hstack([c_x + e_u @ k.D @ p.Cy, e_u @ k.C])
    assert np.max(np.linalg.eigvals(A).real) < 0
    W = sla.solve_continuous_lyapunov(A, -B @ B.T)
    return float((c @ W @ c.T)[0, 0])


@pytest.mark.parametrize("tau", [1.0, 30.0])
def test_rms_output_bounds_hold_for_the_recovered_controller(tau):
    """Minimise the H2 bound T of the stroke (a variable bound) with the force RMS held below a
    fixed bound; the recovered controller's exact covariances (Lyapunov) meet both LMI bounds."""
    prm = P.load(None)
    p = plant(prm, "S1")
    s = scaling_for(prm)
    sp = scale_plant(p, s)
    pb = _Problem(sp, 1e-9)
    stroke = np.eye(1, 4, 0) @ s.Tx                       # stroke (m) of the scaled state
    force_rms_max = 0.5 * prm.limits.umax                 # N: a bound the design must press against
    T = h2.add_rms_outputs(pb, {"stroke": (stroke, np.zeros((1, 1)), 1.0, None),
                                "force": (np.zeros((1, 4)), np.eye(1), s.su / force_rms_max, 1.0)},
                           tau=tau, name="test")
    pb.region(prm.design.pole_region)
    status, _ = pb.solve(cp.trace(T["stroke"]) + 1e-6 * pb.regularizer(), "clarabel")
    assert status in _OK, status
    k, _ = recover(pb.solution(status, "clarabel", 0.0, None, None), sp)
    var_stroke = _closed_loop_output_variance(p, k, np.eye(1, 4, 0), np.zeros((1, 1)))
    var_force = _closed_loop_output_variance(p, k, np.zeros((1, 4)), np.eye(1))
    bound = float(T["stroke"].value[0, 0])
    # the LMIs promise strict bounds; slack for the solver's feasibility tolerance and the
    # recovery's round-off (1e-6 relative)
    assert var_stroke <= bound * (1 + 1e-6)
    assert var_force <= force_rms_max ** 2 * (1 + 1e-6)
    assert var_force > 0.01 * force_rms_max ** 2          # the force row is a real constraint here
