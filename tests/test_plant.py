"""Plant matrices against the paper's equations, checked by physics rather than by re-typing them."""

from __future__ import annotations

import numpy as np
import pytest

from codegen.plant import motor_model, plant


def test_static_equilibrium_and_invariant_point(default_params):
    p = plant(default_params, "S1")
    v = default_params.vehicle
    # a constant force u is internal to the car: at equilibrium stroke = u / ks, no tyre deflection
    u = 500.0
    x = np.linalg.solve(p.A, -p.B2[:, 0] * u)
    # static deflection u/ks from a 4x4 solve with cond(A) ~1e4: ~1e-16 x 1e4 x |x| (~1e-2 m) << 1e-12 m
    assert np.allclose(x, [u / v.ks, 0.0, 0.0, 0.0], atol=1e-12)
    # frequency response: at the wheel-hop frequency sqrt(ku/mu) the body acceleration per road
    # velocity does not depend on the force (invariant point): |ddxs/w| = w0 mu / ms
    w0 = np.sqrt(v.ku / v.mu)
    G = lambda B, D: (p.C1 @ np.linalg.solve(1j * w0 * np.eye(4) - p.A, B) + D)[0, 0]
    # the invariant-point gain from the force is 0 exactly in theory; the 4x4 solve at w0 leaves ~cond x eps ~
    # 1e-12; 1e-9
    assert abs(G(p.B2, p.D12)) == pytest.approx(0.0, abs=1e-9)
    # the 4x4 solve at the wheel-hop frequency: cond ~1e4 x eps ~ 1e-12 relative; 1e-9 is slack
    assert abs(G(p.B1, p.D11)) == pytest.approx(w0 * v.mu / v.ms, rel=1e-9)


def test_newton_equations(default_params):
    v = default_params.vehicle
    p = plant(default_params, "S3")
    rng = np.random.default_rng(1)
    x, w, u = rng.normal(size=4), rng.normal(), rng.normal() * 100
    dx = p.A @ x + p.B1[:, 0] * w + p.B2[:, 0] * u
    stroke, dxs, tyre, dxu = x
    ddxs = (-v.ks * stroke - v.cs * (dxs - dxu) + u) / v.ms
    ddxu = (v.ks * stroke + v.cs * (dxs - dxu) - v.ku * tyre - u) / v.mu
    # numpy's default rtol 1e-5: the model is the same handful of products (a few ulps); the default is slack
    # only
    assert np.allclose(dx, [dxs - dxu, ddxs, dxu - w, ddxu])
    z = p.C1 @ x + p.D11[:, 0] * w + p.D12[:, 0] * u
    # numpy's default rtol 1e-5: the same handful of products (a few ulps); the default is slack only
    assert np.allclose(z, [ddxs, u / default_params.motor.phi, dxu - w])
    z4 = p.C2 @ x + p.D22[:, 0] * u
    # numpy's default rtol 1e-5: the same handful of products (a few ulps); the default is slack only
    assert np.allclose(z4, [stroke / 0.08, v.ku * tyre / (360 * 9.8), u / 1000])
    assert p.z_names == ("body_acc", "current", "tyre_velocity")
    assert plant(default_params, "S2").C1.shape == (2, 4)


def test_motor_model(default_params):
    a, b1, b2 = motor_model(default_params)
    # quotients of decimal parameters: 1 ulp; approx's default rel 1e-6 is slack only
    assert (a, b1, b2) == pytest.approx((-0.92 / 0.3, 1 / 0.3, -90 / 0.3))


def test_unknown_scheme(default_params):
    from codegen.errors import ConfigError
    with pytest.raises(ConfigError, match="--scheme"):
        plant(default_params, "S4")
