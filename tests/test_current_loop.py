"""Lower current loop: poles where requested, zero steady-state error, saturation."""

from __future__ import annotations

import math

import numpy as np

from codegen import params as P
from codegen.current_loop import CurrentLoopState, current_loop_step, design_current_loop


def test_continuous_and_discrete_poles_where_requested(default_params):
    d = design_current_loop(default_params)
    m = default_params.motor
    R, L = m.resistance, m.inductance
    k1, k2 = d.K
    # closed loop of eq. 18 formed here: [I, sigma]' = [[-R/L - k1/L, -k2/L], [1, 0]]
    poles = np.sort_complex(np.linalg.eigvals([[-R / L - k1 / L, -k2 / L], [1, 0]]))
    wn, z = 2 * math.pi * default_params.current_loop.bandwidth_hz, default_params.current_loop.damping
    want = np.sort_complex(np.roots([1, 2 * z * wn, wn * wn]))
    # roots of a 2x2 characteristic polynomial with cond ~ 1 (poles of distinct magnitude): ~1e-15 relative;
    # 1e-9 is slack
    assert np.allclose(poles, want, rtol=1e-9)
    ts = 1 / default_params.sampling.rate_lower
    ad = math.exp(-R / L * ts)
    bd = (1 - ad) / R
    k1d, k2d = d.Kd
    zd = np.sort_complex(np.linalg.eigvals([[ad - bd * k1d, -bd * k2d], [ts, 1]]))
    # eigenvalues of a 2x2 matrix vs exp(p ts): both to ~1e-15 relative; 1e-9 is slack
    assert np.allclose(zd, np.sort_complex(np.exp(want * ts)), rtol=1e-9)


def run_loop(prm, i_ref, v, n):
    """Discrete controller on the exactly discretized motor (discretized here)."""
    d = design_current_loop(prm)
    m = prm.motor
    ts = d.ts
    ad = math.exp(-m.resistance / m.inductance * ts)
    g = (1 - ad) / m.resistance
    st, i, out = CurrentLoopState(), 0.0, []
    for _ in range(n):
        u, sat = current_loop_step(d, st, i_ref, i)
        i = ad * i + g * (u - m.phi * v)
        out.append((i, u, sat))
    return np.array(out)


def test_zero_steady_state_error_with_constant_back_emf(default_params):
    res = run_loop(default_params, 5.0, 0.2, 4000)   # 0.4 s at 10 kHz, back-EMF 18 V
    assert abs(res[-1, 0] - 5.0) < 1e-9
    assert not res[-1, 2]


def test_saturation_limits_voltage_and_antiwindup_avoids_overshoot(default_params):
    # 11 A against 0.4 m/s of back-EMF (36 V) needs ~46 V in steady state but far more transiently
    prm = default_params
    res = run_loop(prm, 11.0, 0.4, 20000)  # 12 V of headroom on 0.3 H: ~0.5 s to rise
    assert np.max(np.abs(res[:, 1])) <= prm.motor.supply_voltage + 1e-12
    assert res[:, 2].any(), "the transient should saturate"
    over_aw = np.max(res[:, 0]) - 11.0
    # 1.5 s after the rise, with poles at -zeta wn ~ -850 rad/s (150 Hz, zeta 0.9), the error left is
    # e^-1000 of 11 A: round-off only; 1e-6 A
    assert abs(res[-1, 0] - 11.0) < 1e-6
    res_none = run_loop(P.override(prm, "current_loop", anti_windup="none"), 11.0, 0.4, 20000)
    over_none = np.max(res_none[:, 0]) - 11.0
    # the design's unsaturated overshoot for zeta = 0.9 is < 0.2 %; back-calculation stays near it
    assert over_aw < 0.02 * 11.0
    assert over_none > 2 * over_aw + 0.05, (over_none, over_aw)


def test_unreachable_reference_saturates_without_windup(default_params):
    """5 A against 0.6 m/s of back-EMF (54 V > 48 V supply) is unreachable for 0.5 s; when the
    back-EMF drops to 0.2 m/s the current must settle with the design's overshoot, not with the
    discharge of an integrator that wound up for half a second (shown by anti_windup = "none")."""
    def run(prm):
        d = design_current_loop(prm)
        m = prm.motor
        ad = math.exp(-m.resistance / m.inductance * d.ts)
        g = (1 - ad) / m.resistance
        st, i, out = CurrentLoopState(), 0.0, []
        for k in range(15000):
            v = 0.6 if k < 5000 else 0.2
            u, _ = current_loop_step(d, st, 5.0, i)
            i = ad * i + g * (u - m.phi * v)
            out.append((i, u))
        return np.array(out)

    aw = run(default_params)
    none = run(P.override(default_params, "current_loop", anti_windup="none"))
    # the clamp returns u_max itself; 1e-12 V only absorbs the representation of 48 V (exact)
    assert np.all(np.abs(aw[:, 1]) <= default_params.motor.supply_voltage + 1e-12)
    assert aw[4999, 0] < 5.0  # really unreachable while v = 0.6 m/s
    over_aw, over_none = aw[5000:, 0].max() - 5.0, none[5000:, 0].max() - 5.0
    assert over_aw < 0.05 * 5.0, over_aw
    assert over_none > 10 * max(over_aw, 0.01), (over_none, over_aw)
    # after the run the integrator has settled (poles at ~ -850 rad/s): round-off only; 1e-6 A
    assert abs(aw[-1, 0] - 5.0) < 1e-6
