"""Realization of the discrete controller (codegen.realize)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from codegen import params as P
from codegen.discretize import discretize_controller
from codegen.realize import SIGNIFICANT_DIGITS, noise_gain, realize, round_sig
from codegen.synthesis import synthesize_cached

SCALE = (0.16, 5.0)


def _sampled(scheme):
    d = synthesize_cached(P.load(None), scheme, "paper")
    return discretize_controller(d.controller, 1e-3, "tustin")


def _freq(A, B, C, D, thetas):
    I = np.eye(A.shape[0])
    return np.array([C @ np.linalg.solve(np.exp(1j * t) * I - A, B) + D for t in thetas])


@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
@pytest.mark.parametrize("form", ["modal", "schur", "direct"])
def test_same_transfer_function(scheme, form):
    k = _sampled(scheme)
    r = realize(k.Ad, k.Bd, k.Cd, k.Dd, form=form, input_scale=SCALE)
    th = np.linspace(1e-3, math.pi, 400)
    G0 = _freq(k.Ad, k.Bd, k.Cd, k.Dd, th)
    G1 = _freq(r.A, r.B, r.C, r.D, th)
    # only the 10-digit rounding separates them (amplified by the lightly damped poles)
    assert np.max(np.abs(G1 - G0)) <= 1e-6 * np.max(np.abs(G0))
    # eigenvalues of similar matrices: the transform's cond (<= 1e3) x eps x the pole's cond (~1e3) ~ 1e-10;
    # rtol 1e-8
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(r.A)),
                               np.sort_complex(np.linalg.eigvals(k.Ad)), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_modal_structure_is_canonical(scheme):
    k = _sampled(scheme)
    r = realize(k.Ad, k.Bd, k.Cd, k.Dd, input_scale=SCALE)
    assert r.form == "modal" and sum(r.blocks) == 4
    mask = np.zeros((4, 4), bool)
    i = 0
    for nb in r.blocks:
        mask[i:i + nb, i:i + nb] = True
        if nb == 2:
            blk = r.A[i:i + 2, i:i + 2]
            assert blk[0, 0] == blk[1, 1] and blk[0, 1] == -blk[1, 0]  # [[s, w], [-w, s]]
            assert r.C[0, i + 1] == 0.0 and r.C[0, i] > 0  # rotated to [c, 0]
        # each mode balanced: |C_b| == |B_b diag(scale)|
        bn = np.linalg.norm(r.B[i:i + nb] * np.array(SCALE))
        # column norms of an orthogonally balanced block: the QR's round-off, ~1e-15; 1e-6 is slack
        assert np.linalg.norm(r.C[0, i:i + nb]) == pytest.approx(bn, rel=1e-6)
        i += nb
    assert np.all(r.A[~mask] == 0.0)
    # |z| ascending
    mags = [abs(np.linalg.eigvals(r.A[j:j + nb, j:j + nb])[0]) for j, nb in
            zip(np.cumsum((0,) + r.blocks[:-1]), r.blocks)]
    assert mags == sorted(mags)


def test_canonical_form_is_independent_of_input_coordinates():
    """Any similarity transform of the input gives the same emitted realization (determinism)."""
    k = _sampled("S2")
    rng = np.random.default_rng(3)
    T = np.eye(4) + 0.3 * rng.normal(size=(4, 4))
    Ti = np.linalg.inv(T)
    r0 = realize(k.Ad, k.Bd, k.Cd, k.Dd, input_scale=SCALE)
    r1 = realize(Ti @ k.Ad @ T, Ti @ k.Bd, k.Cd @ T, k.Dd, input_scale=SCALE)
    for a, b in ((r0.A, r1.A), (r0.B, r1.B), (r0.C, r1.C), (r0.D, r1.D)):
        # the canonical form from a transformed input (cond(T) ~10): eigen/balancing round-off x cond(T) x the
        # eigenvector cond (~1e3) ~1e-11; rtol 1e-7
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9 * np.max(np.abs(a)))


def test_modal_noise_gain_beats_direct_and_respects_the_minimum():
    for scheme in ("S1", "S2"):
        k = _sampled(scheme)
        r = realize(k.Ad, k.Bd, k.Cd, k.Dd, input_scale=SCALE)
        assert r.noise_gain_min <= r.noise_gain < r.noise_gain_direct
        assert r.noise_gain < 3 * r.noise_gain_min
    # noise gain by an independent route: simulate unit white noise into one state
    k = _sampled("S1")
    r = realize(k.Ad, k.Bd, k.Cd, k.Dd, input_scale=SCALE)
    rng = np.random.default_rng(0)
    n = 200000
    x = np.zeros(4)
    outs = np.empty(n)
    W = rng.normal(size=(n, 2)) * np.array(SCALE)
    for t in range(n):
        outs[t] = x[0]
        x = r.A @ x + r.B @ W[t]
    var0 = np.var(outs[1000:])
    from scipy.linalg import solve_discrete_lyapunov
    Bs = r.B * np.array(SCALE)
    K = solve_discrete_lyapunov(r.A, Bs @ Bs.T)
    # sample variance of 199 000 steps: relative std sqrt(2 tau / N), tau the output's correlation time in
    # samples; 5 %
    assert var0 == pytest.approx(K[0, 0], rel=0.05)
    # the same Gramian formula evaluated twice: a few ulps; approx's default rel 1e-6 is slack only
    assert noise_gain(r.A, r.B, r.C, SCALE) == pytest.approx(r.noise_gain)


def test_repeated_poles_fall_back_to_schur():
    A = np.array([[0.9, 1.0, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 0.5]])  # Jordan block
    B = np.array([[1.0, 0.0], [0.5, 1.0], [1.0, 1.0]])
    C = np.array([[1.0, 1.0, 1.0]])
    D = np.zeros((1, 2))
    r = realize(A, B, C, D)
    # cond of an orthogonal (Schur) transform is 1 to ~1e-15; approx's default rel 1e-6 is slack only
    assert r.form == "schur" and r.notes and r.cond_T == pytest.approx(1.0)
    th = np.linspace(0.01, 3, 50)
    # the same transfer function from a similar realization: cond(T) <= 1e3 x eps x cond of the resolvent ~1e4
    # -> ~1e-9; 1e-8
    np.testing.assert_allclose(_freq(r.A, r.B, r.C, r.D, th), _freq(A, B, C, D, th), rtol=1e-8)


def test_rounding_and_bad_form():
    assert round_sig(np.array([1.23456789012345, -0.0, 0.0]))[0] == float(f"{1.23456789012345:.{SIGNIFICANT_DIGITS - 1}e}")
    assert str(round_sig(np.array([-0.0]))[0]) == "0.0"
    from codegen.errors import ConfigError
    with pytest.raises(ConfigError, match="realization"):
        realize(np.eye(1) * 0.5, np.ones((1, 2)), np.ones((1, 1)), np.zeros((1, 2)), form="balanced")
