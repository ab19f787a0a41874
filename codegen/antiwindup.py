"""Anti-windup conditioning of the upper (H-infinity) controller: the observer-form law, its gain
and the state bound it guarantees (docs/design-notes.md#upper-anti-windup).

The emitted controller, xi[k+1] = Ad xi + Bd y, u = Cd xi + Dd y (y = [stroke m, body velocity
m/s], u force N), is run in observer form

    xi[k+1] = Ad xi[k] + Bd y[k] + L (u_applied[k] - u[k])

with u_applied the force actually applied: phi * clamp(u / phi, +/- I_MAX) (the step's own current
limit) or, when the current loop reported supply (voltage) saturation during the last upper period,
phi * i_meas (the measured current at the end of that period). Rearranged,

    xi[k+1] = F xi[k] + (Bd - L Dd) y[k] + L u_applied[k],   F = Ad - L Cd,

holds in every regime (unsaturated, u_applied = u, the L terms cancel). :func:`observer_gain` picks
L so that F is Schur with every eigenvalue inside ``radius`` < 1, so

* unsaturated behaviour is unchanged bit for bit: the generated step adds L du only when
  du = u_applied - u is non-zero (du is an exact difference: zero exactly when nothing is limited);
* the state is bounded for every input sequence within the plausibility ranges, whatever the
  saturation pattern and whether or not Ad is Schur (open-loop-unstable controllers included):
  |xi_i[k]| <= sum_j r_j sum_k |(F^k M)_ij|, M = [Bd - L Dd, L], r = [stroke range, body velocity
  range, u_applied_max] (:func:`state_bound`, the l1 / peak-to-peak gain from the reset state 0);
* NOT guaranteed: stability of the closed loop (plant + controller) while saturated -- only
  tested (tests/test_antiwindup.py, the class-E road); no sector-condition argument is made.

The gain: the steady-state Kalman predictor gain of the controller seen as a model whose output u
is "measured" by u_applied, on the radius-scaled pair (Ad / radius, Cd):
L = radius * A_s P Cd' (R + Cd P Cd')^-1 with P the stabilizing solution of the filter Riccati
equation of A_s = Ad / radius, process noise Q = Bd diag(r_y^2) Bd' (the inputs at their ranges,
plus a 1e-9 relative regularization) and measurement noise R = (weight * u_max)^2. It exists when
(Ad, Cd) has no unobservable mode outside the radius (the modal/minimal controllers always
qualify) and is invariant under a change of the state coordinates (L transforms like Bd).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .errors import ConfigError, VerificationError

LAWS = ("observer", "none")
L1_TOL = 1e-9          # relative size of the l1 tail at which the bound's sum stops
L1_MAX_SAMPLES = 2_000_000


@dataclass(frozen=True)
class UpperAntiWindup:
    """The conditioning of one emitted upper controller.

    Attributes
    ----------
    law : "observer" or "none".
    L : (nk,) gain (state units per N); zeros for "none".
    F : (nk, nk) Ad - L Cd, the dynamics while the output is limited.
    radius : configured pole radius (-); max_abs_pole_saturated: max |eig(F)| reached.
    u_applied_max : N, largest |u_applied| the bound assumes (max(umax, phi * current range)).
    state_bound : (nk,) guaranteed |xi_i| bound (emitted state units) from the reset state, or
        None when F is not Schur (law "none" with an open-loop-unstable controller).
    """

    law: str
    L: np.ndarray
    F: np.ndarray
    radius: float
    weight: float
    max_abs_pole_saturated: float
    u_applied_max: float
    state_bound: np.ndarray | None

    @property
    def active(self) -> bool:
        return self.law != "none"

    def as_dict(self) -> dict:
        f = lambda x: float(f"{x:.5e}")  # noqa: E731
        return {"law": self.law, "L": [float(v) for v in self.L], "radius": self.radius,
                "weight": self.weight, "max_abs_pole_saturated": f(self.max_abs_pole_saturated),
                "u_applied_max_N": f(self.u_applied_max),
                "state_bound": None if self.state_bound is None else [f(v) for v in self.state_bound],
                "guarantee": ("unsaturated steps unchanged bit for bit; state bounded for inputs "
                              "within the plausibility ranges under any saturation "
                              "(F = Ad - L Cd Schur)" if self.state_bound is not None else
                              "none: the state is not bounded under saturation"),
                "not_guaranteed": "closed-loop stability while saturated (tested only)"}


def _gain_at(Ad, Bd, Cd, radius: float, weight: float, y_ranges, u_max: float) -> np.ndarray | None:
    """The radius-scaled Riccati gain (module docstring), or None if there is no stabilizing
    solution at this radius (a mode beyond it unobservable from u)."""
    nk = Ad.shape[0]
    As = Ad / radius
    Q = Bd @ np.diag(np.asarray(y_ranges, float) ** 2) @ Bd.T
    Q = 0.5 * (Q + Q.T) + 1e-9 * max(np.trace(Q), 1e-300) / nk * np.eye(nk)
    R = np.array([[(weight * u_max) ** 2]])
    try:
        P = sla.solve_discrete_are(As.T, Cd.T, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        return None
    L = radius * (As @ P @ Cd.T @ np.linalg.inv(R + Cd @ P @ Cd.T))[:, 0]
    if not np.all(np.isfinite(L)):
        return None
    r = float(np.max(np.abs(np.linalg.eigvals(Ad - np.outer(L, Cd[0])))))
    return L if r < radius * (1 + 1e-9) else None


def observer_gain(Ad, Bd, Cd, Dd, *, radius: float, weight: float, y_ranges, u_max: float) -> np.ndarray:
    """Observer-form anti-windup gain L (nk,) with max |eig(Ad - L Cd)| < ``radius``.

    Parameters
    ----------
    Ad, Bd, Cd, Dd : emitted controller, shapes (nk, nk), (nk, 2), (1, nk), (1, 2); u in N.
    radius : pole radius in (0, 1) for the saturated dynamics (-).
    weight : measurement-noise weight (-): R = (weight u_max)^2; larger -> smaller L (the
        conditioning moves the poles less), smaller -> faster saturated dynamics.
    y_ranges : (2,) plausibility ranges of y (m, m/s): process noise Q = Bd diag(r^2) Bd'.
    u_max : force limit (N).

    A mode beyond ``radius`` that u does not see cannot be moved (nor does it wind up: the limit
    of u does not act on it); the radius is then raised towards 1 in steps
    (radius + (1 - radius)(1 - 2^-k), k = 1..20) to the first one with a solution.

    Raises
    ------
    VerificationError : no Schur F at any radius below 1 (a mode with |z| >= 1 unobservable from u).
    """
    Ad, Bd, Cd = (np.atleast_2d(np.asarray(m, float)) for m in (Ad, Bd, Cd))
    for k in range(21):
        r = radius + (1.0 - radius) * (1.0 - 2.0 ** -k)
        L = _gain_at(Ad, Bd, Cd, r, weight, y_ranges, u_max)
        if L is not None:
            return L
    raise VerificationError("anti-windup: a controller mode with |z| >= 1 is unobservable from the "
                            "force: no observer gain makes Ad - L Cd Schur")


def l1_peak_gain(F, M, *, tol: float = L1_TOL, max_samples: int = L1_MAX_SAMPLES) -> np.ndarray:
    """(n, m) element-wise l1 gains G_ij = sum_k |(F^k M)_ij| of x[k+1] = F x + M v from x = 0.

    A rigorous upper bound: the sum is taken to a K with c = ||F^K||_inf < 1 and the tail
    sum_{m>=1} c^m max_i G_K (per input column) is added. Raises ValueError if F is not Schur.
    """
    F, M = np.atleast_2d(np.asarray(F, float)), np.atleast_2d(np.asarray(M, float))
    n = F.shape[0]
    if n == 0:
        return np.zeros((0, M.shape[1]))
    if np.max(np.abs(np.linalg.eigvals(F))) >= 1.0:
        raise ValueError("l1_peak_gain: F is not Schur stable")
    G = np.zeros_like(M)
    T = M.copy()
    Fk = np.eye(n)
    k = 0
    while True:
        for _ in range(256):
            G += np.abs(T)
            T = F @ T
            Fk = F @ Fk
            k += 1
        c = float(np.max(np.sum(np.abs(Fk), axis=1)))
        if c < 1.0 and c / (1.0 - c) < tol:
            break
        if k >= max_samples:
            raise ValueError(f"l1_peak_gain: no convergence within {max_samples} samples")
    tail = c / (1.0 - c) * np.max(G, axis=0)
    return G + tail[None, :]


def state_bound(F, Bd, Dd, L, r_y, u_applied_max: float) -> np.ndarray:
    """Guaranteed |xi_i| bound (nk,) of the conditioned controller from the reset state 0:
    sum_j r_j sum_k |(F^k M)_ij| with M = [Bd - L Dd, L], r = [r_y (m, m/s), u_applied_max (N)]."""
    Bd, Dd = np.atleast_2d(np.asarray(Bd, float)), np.atleast_2d(np.asarray(Dd, float))
    L = np.asarray(L, float).reshape(-1, 1)
    M = np.hstack([Bd - L @ Dd, L])
    r = np.concatenate([np.asarray(r_y, float), [float(u_applied_max)]])
    return l1_peak_gain(F, M) @ r


def round_sig(x: float, digits: int = 10) -> float:
    """x rounded to ``digits`` significant digits (like the emitted coefficients)."""
    return float(f"{float(x):.{digits - 1}e}") + 0.0


def condition(Ad, Bd, Cd, Dd, settings, *, y_ranges, u_max: float, u_applied_max: float) -> UpperAntiWindup:
    """The :class:`UpperAntiWindup` of an emitted controller for ``settings`` (``params.anti_windup``).

    Parameters
    ----------
    Ad, Bd, Cd, Dd : emitted controller (u in N).
    settings : :class:`codegen.params.AntiWindup` (law ``upper``, ``pole_radius``, ``weight``).
    y_ranges : (2,) plausibility ranges of stroke (m) and body velocity (m/s).
    u_max : force limit (N); u_applied_max : N, largest |u_applied| (max(u_max, phi * current range)).

    L is rounded to 10 significant digits (the emitted literals); F and the bound use the rounded L.
    """
    Ad, Bd, Cd, Dd = (np.atleast_2d(np.asarray(m, float)) for m in (Ad, Bd, Cd, Dd))
    nk = Ad.shape[0]
    law = settings.upper
    if law not in LAWS:
        raise ConfigError("anti_windup.upper", law, "allowed one of " + ", ".join(LAWS))
    L = np.zeros(nk)
    if law == "observer" and nk:
        try:
            L = observer_gain(Ad, Bd, Cd, Dd, radius=settings.pole_radius, weight=settings.weight,
                              y_ranges=y_ranges, u_max=u_max)
        except VerificationError:
            # cannot happen for a minimal controller; an unstable mode u does not see keeps L = 0,
            # and the manifest then warns that the state is not bounded under saturation
            L = np.zeros(nk)
        L = np.array([round_sig(v) for v in L])
    F = Ad - np.outer(L, Cd[0])
    rmax = float(np.max(np.abs(np.linalg.eigvals(F)))) if nk else 0.0
    bound = state_bound(F, Bd, Dd, L, y_ranges, u_applied_max) if rmax < 1.0 else None
    return UpperAntiWindup(law=law, L=L, F=F, radius=float(settings.pole_radius),
                           weight=float(settings.weight), max_abs_pole_saturated=rmax,
                           u_applied_max=float(u_applied_max), state_bound=bound)


def state_limit(bound: np.ndarray) -> np.ndarray:
    """The run-time plausibility limit of each state (the guard of the generated float step):
    twice the guaranteed bound (room for rounding), at least 1e-30 so that 0 stays valid."""
    return np.maximum(2.0 * np.asarray(bound, float), 1e-30)

