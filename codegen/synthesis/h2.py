"""RMS (H2) outputs on the white road velocity: the LMIs shared by the comfort and the supply-aware
designs, and the Gaussian exceedance of an RMS output (docs/design-notes.md#h2-outputs).

Road. At constant speed the road velocity of an ISO 8608 class is white with the intensity q
(m^2/s) of :func:`codegen.road.velocity_intensity`: E[w(t) w(s)] = q delta(t - s)
(docs/design-notes.md#road-roughness). A design model whose disturbance column carries sqrt(q) (or
whose output rows carry it, as the supply-aware rows do) is driven by unit-intensity white noise,
and an output z = c x_cl of its stable closed loop has the stationary variance E[z^2] = c W c',
W the closed-loop controllability Gramian (A_cl W + W A_cl' + B_cl B_cl' = 0).

LMIs (the output-feedback change of variables of :class:`codegen.synthesis.lmi._Problem`, one
Lyapunov matrix P shared with every other objective of the problem):

- covariance: W <= tau P^-1 (:meth:`~codegen.synthesis.lmi._Problem.stability`);
- per output z_k = C_k x + E_k u: g_k^2 c_k P^-1 c_k' < T_k / tau
  (:meth:`~codegen.synthesis.lmi._Problem.output_bound` with the gain g_k sqrt(tau) and corner T_k);

together g_k^2 E[z_k z_k'] < T_k. T_k is a constant (a fixed RMS bound: the supply-aware voltage and
force) or a new symmetric variable (an H2 term to minimise or to constrain through its trace: the
comfort channels). What is exact: at a fixed tau the LMIs are convex and their bound holds for the
recovered controller (checked afterwards from its own closed loop by a Lyapunov equation); what
costs: the bound is conservative because P is shared with the other LMIs, and tau > 0 is fixed (the
product tau P^-1 is not jointly convex; the supply-aware design searches it over a grid).

Gaussian exceedance. The loop is linear and the road Gaussian, so every output is Gaussian while
nothing saturates: P(|z| > limit) = erfc(limit / (sqrt(2) sigma)) for the RMS sigma
(:func:`saturation_fraction`), and a target fraction f maps to the RMS bound limit / k with
P(|N(0, 1)| > k) = f (:func:`gaussian_quantile`, :func:`saturation_rms`).
"""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
from scipy.special import erfcinv

from .lmi import _Problem


def add_rms_outputs(pb: _Problem, outputs: dict, *, tau: float = 1.0, name: str = "rms") -> dict:
    """Add the covariance LMI and one output LMI per entry of ``outputs`` to ``pb`` (module
    docstring): g^2 E[z z'] < T for the closed loop of ``pb`` on unit-intensity white road velocity.

    Parameters
    ----------
    pb : the problem (its scaled plant, shared X, Y, Ah, Bh, Ch, Dh).
    outputs : ``{key: (C, E, gain, bound)}`` in the order the LMIs are added. ``C`` (nz, n) and
        ``E`` (nz, nu) map the scaled plant state and input to z; ``gain`` g (scalar, 1 / the unit
        of the bound: e.g. sqrt(q) / sigma_max for a row in V on a road of intensity q); ``bound``
        None for a new symmetric (nz, nz) variable T, else a scalar b (T = b I).
    tau : the fixed Gramian scaling (> 0, -): W <= tau P^-1.
    name : label prefix of the LMIs (``name-gramian``, ``name[key]``).

    Returns
    -------
    dict : ``{key: T}``, the bound of each output (a cvxpy variable or a constant (nz, nz) array).
    """
    pb.stability(tau, f"{name}-gramian")
    r = math.sqrt(tau)  # both LMIs written with unit corners (congruence by sqrt(tau)): better conditioned
    corners = {}
    for key, (C, E, gain, bound) in outputs.items():
        nz = C.shape[0]
        T = cp.Variable((nz, nz), symmetric=True, name=f"W_{key}") if bound is None else bound * np.eye(nz)
        pb.output_bound(f"{name}[{key}]", C, E, T, gain=gain * r)
        corners[key] = T
    return corners


def gaussian_quantile(fraction: float) -> float:
    """k (-) with P(|N(0, 1)| > k) = ``fraction`` (two-sided), 0 < fraction < 1."""
    return float(math.sqrt(2.0) * erfcinv(fraction))


def saturation_fraction(limit: float, rms: float) -> float:
    """P(|z| > ``limit``) for a zero-mean Gaussian z of RMS ``rms`` (same unit as ``limit``, e.g. V):
    the fraction of time it exceeds +/- limit. 0 for rms <= 0; 1 for an infinite rms."""
    return math.erfc(limit / rms / math.sqrt(2)) if rms > 0 else 0.0


def saturation_rms(limit: float, fraction: float) -> float:
    """The RMS (unit of ``limit``) at which a zero-mean Gaussian exceeds +/- ``limit`` the
    ``fraction`` (0 < fraction < 1) of the time: limit / :func:`gaussian_quantile` (fraction)
    (48 V at 5 %: 24.49 V)."""
    return limit / gaussian_quantile(fraction)
