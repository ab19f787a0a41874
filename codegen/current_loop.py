"""Lower layer: integral state feedback of the motor current (paper eq. 13-18).

Plant: dI/dt = a I + b1 U + b2 v (a = -R/L, b1 = 1/L, b2 = -phi/L), integral state
sigma' = I - I_ref, control U = -K [I, sigma] = -k1 I - k2 sigma, limited to |U| <= U_supply.

Gains: the closed-loop characteristic polynomial is s^2 + (b1 k1 - a) s + b1 k2, so the poles of a
requested natural frequency wn = 2 pi f_bw and damping zeta are placed exactly by
k1 = (2 zeta wn + a) / b1 and k2 = wn^2 / b1. The discrete loop (run at ``sampling.rate_lower``)
is designed on the exact (ZOH) discretization of the motor with a forward-Euler integrator, with its
poles at exp(s_i Ts) of the continuous ones.

Anti-windup: back-calculation. When U is saturated, the integral state is driven by
(U_unsat - U_sat) / (k2 Tt) in addition to the error, with Tt = 1 / (tracking_gain wn). Why: with a
48 V supply, L = 0.3 H and a back-EMF of up to phi v (docs/design-notes.md#supply-saturation), saturation is routine, not an
exception; back-calculation keeps the integrator at the value that makes the unsaturated command
equal the limit, so the loop leaves saturation without the overshoot of a wound-up integrator and,
unlike conditional clamping, it also unwinds when the back-EMF (not the integrator) caused the
saturation. ``clamping`` (freeze sigma while saturated and the error pushes further) and ``none``
are selectable for comparison.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import Params
from .plant import motor_model


@dataclass(frozen=True)
class CurrentLoopDesign:
    """Gains and facts of the current loop.

    K: continuous gains [k1 (V/A), k2 (V/(A s))]; poles: requested/obtained continuous poles (rad/s);
    Kd: discrete gains at ``ts``; ad, bd, bvd: exact discretization of the motor at ``ts``
    (I[k+1] = ad I[k] + bd U[k] + bvd v[k]); kaw: back-calculation gain 1/(k2 Tt) (A/(V s)).
    """

    K: np.ndarray
    poles: np.ndarray
    Kd: np.ndarray
    poles_d: np.ndarray
    ts: float
    ad: float
    bd: float
    bvd: float
    u_max: float
    i_max: float
    kaw: float
    kaw_d: float
    anti_windup: str
    wn: float
    zeta: float

    def as_dict(self) -> dict:
        return {
            "K": self.K.tolist(), "poles": [[p.real, p.imag] for p in self.poles],
            "Kd": self.Kd.tolist(), "poles_d": [[p.real, p.imag] for p in self.poles_d],
            "ts": self.ts, "u_max": self.u_max, "i_max": self.i_max, "kaw": self.kaw,
            "kaw_d": self.kaw_d, "anti_windup": self.anti_windup, "wn": self.wn, "zeta": self.zeta,
        }


def requested_poles(wn: float, zeta: float) -> np.ndarray:
    if zeta < 1:
        wd = wn * math.sqrt(1 - zeta * zeta)
        return np.array([-zeta * wn + 1j * wd, -zeta * wn - 1j * wd])
    r = wn * math.sqrt(zeta * zeta - 1)
    return np.array([-zeta * wn + r, -zeta * wn - r], dtype=complex)


def design_current_loop(params: Params) -> CurrentLoopDesign:
    """Pole placement for the requested bandwidth and damping, continuous and discrete."""
    cl = params.current_loop
    a, b1, b2 = motor_model(params)
    wn = 2 * math.pi * cl.bandwidth_hz
    zeta = cl.damping
    k1 = (2 * zeta * wn + a) / b1
    k2 = wn * wn / b1
    K = np.array([k1, k2])
    Acl = np.array([[a - b1 * k1, -b1 * k2], [1.0, 0.0]])
    poles = np.linalg.eigvals(Acl)

    ts = 1.0 / params.sampling.rate_lower
    ad = math.exp(a * ts)
    gain = (ad - 1.0) / a  # int_0^ts e^{a t} dt
    bd, bvd = b1 * gain, b2 * gain
    # discrete augmented plant [I; sigma]+ = [[ad, 0], [ts, 1]] [I; sigma] + [bd; 0] U
    zd = np.exp(requested_poles(wn, zeta) * ts)
    c1 = -float(np.real(zd[0] + zd[1]))   # z^2 + c1 z + c0
    c0 = float(np.real(zd[0] * zd[1]))
    # det(zI - (Ad - Bd Kd)) = z^2 - (ad - bd k1 + 1) z + (ad - bd k1 + ts bd k2)
    k1d = (ad + 1.0 + c1) / bd
    k2d = (c0 - ad + bd * k1d) / (ts * bd)
    Kd = np.array([k1d, k2d])
    Ad = np.array([[ad - bd * k1d, -bd * k2d], [ts, 1.0]])
    poles_d = np.linalg.eigvals(Ad)
    tt = 1.0 / (cl.tracking_gain * wn) if cl.tracking_gain > 0 else math.inf
    kaw = 0.0 if cl.anti_windup != "back-calculation" or not math.isfinite(tt) else 1.0 / (k2 * tt)
    kaw_d = 0.0 if kaw == 0.0 else 1.0 / (k2d * tt)
    return CurrentLoopDesign(K=K, poles=poles, Kd=Kd, poles_d=poles_d, ts=ts, ad=ad, bd=bd, bvd=bvd,
                             u_max=params.motor.supply_voltage, i_max=params.i_max, kaw=kaw,
                             kaw_d=kaw_d, anti_windup=cl.anti_windup, wn=wn, zeta=zeta)


@dataclass
class CurrentLoopState:
    """State of the discrete current controller: integral of the error (A s)."""

    sigma: float = 0.0


def current_loop_step(d: CurrentLoopDesign, state: CurrentLoopState, i_ref: float,
                      i_meas: float) -> tuple[float, bool]:
    """One sample of the discrete current controller (the reference the generated C matches).

    Parameters
    ----------
    i_ref : current reference (A), already limited to +/- ``d.i_max`` by the caller.
    i_meas : measured armature current (A).

    Returns
    -------
    (U, saturated) : terminal voltage command (V), within +/- ``d.u_max``; whether it was limited.
    """
    k1, k2 = d.Kd
    u_unsat = -k1 * i_meas - k2 * state.sigma
    u = min(max(u_unsat, -d.u_max), d.u_max)
    sat = u != u_unsat
    e = i_meas - i_ref
    if d.anti_windup == "back-calculation":
        state.sigma += d.ts * (e + d.kaw_d * (u_unsat - u))
    elif d.anti_windup == "clamping":
        # freeze when saturated and the error would push further into saturation
        pushing = sat and ((u_unsat > d.u_max and e < 0) or (u_unsat < -d.u_max and e > 0))
        if not pushing:
            state.sigma += d.ts * e
    else:
        state.sigma += d.ts * e
    return u, sat
