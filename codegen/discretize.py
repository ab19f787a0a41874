"""Discretization of the upper controller: Tustin (optionally prewarped), ZOH, computation delay.

Plain functions over arrays, scipy.signal style. The discrete controller keeps the SI interface of
the continuous one: y = [stroke m, body velocity m/s] in, force N out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import cont2discrete

from .errors import ConfigError
from .synthesis.recover import StateSpace

METHODS = ("tustin", "zoh")


@dataclass(frozen=True)
class DiscreteStateSpace:
    """xi[k+1] = Ad xi[k] + Bd y[k], u[k] = Cd xi[k] + Dd y[k], sample time ``ts`` (s).

    Shapes: Ad (nk, nk), Bd (nk, 2), Cd (1, nk), Dd (1, 2).
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Cd: np.ndarray
    Dd: np.ndarray
    ts: float

    def as_lists(self) -> dict:
        return {k: np.asarray(getattr(self, k)).tolist() for k in ("Ad", "Bd", "Cd", "Dd")}


def discretize_controller(ctrl: StateSpace, ts: float, method: str = "tustin",
                          prewarp_hz: float | None = None, delay: bool = False) -> DiscreteStateSpace:
    """Sample a continuous controller.

    Parameters
    ----------
    ctrl : continuous controller (SI).
    ts : sample time (s), > 0.
    method : "tustin" (bilinear) or "zoh" (exact for a piecewise-constant y).
    prewarp_hz : Tustin only: frequency (Hz) at which the discrete response matches the continuous one
        exactly; uses the bilinear map with T' = 2 tan(w ts / 2) / w.
    delay : append one sample of computation delay: the output computed from y[k] is applied at k+1.
    """
    if not (ts > 0 and math.isfinite(ts)):
        raise ConfigError("ts", ts, "allowed a positive, finite sample time in s")
    if method not in METHODS:
        raise ConfigError("--method", method, "allowed one of " + ", ".join(METHODS))
    sys = (ctrl.A, ctrl.B, ctrl.C, ctrl.D)
    if method == "tustin":
        t_eff = ts
        if prewarp_hz is not None:
            w = 2 * math.pi * prewarp_hz
            if not 0 < w * ts < math.pi:
                raise ConfigError("prewarp_hz", prewarp_hz, f"allowed in (0, {0.5 / ts:g}) Hz")
            t_eff = 2 * math.tan(w * ts / 2) / w
        Ad, Bd, Cd, Dd, _ = cont2discrete(sys, t_eff, method="bilinear")
    else:
        if prewarp_hz is not None:
            raise ConfigError("prewarp_hz", prewarp_hz, "allowed only with method tustin")
        Ad, Bd, Cd, Dd, _ = cont2discrete(sys, ts, method="zoh")
    if delay:
        nk, ny = Ad.shape[0], Bd.shape[1]
        Ad = np.block([[Ad, np.zeros((nk, 1))], [Cd, np.zeros((1, 1))]])
        Bd = np.vstack([Bd, Dd])
        Cd = np.hstack([np.zeros((1, nk)), np.ones((1, 1))])
        Dd = np.zeros((1, ny))
    return DiscreteStateSpace(Ad=np.asarray(Ad), Bd=np.asarray(Bd), Cd=np.asarray(Cd),
                              Dd=np.asarray(Dd), ts=float(ts))
