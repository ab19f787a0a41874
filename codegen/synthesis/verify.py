"""A-posteriori verification of a controller, independent of the LMI variables.

Everything here takes the plant and the recovered controller (SI units) and nothing else:
closed-loop H-infinity norm by Hamiltonian bisection (Bruinsma-Steinbuch), generalized-H2
(energy-to-peak) norm per constraint channel from the controllability Gramian, and poles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..plant import Plant
from .recover import StateSpace


@dataclass(frozen=True)
class ClosedLoop:
    """x_cl = [x; xi]. Shapes: A (n+nk, n+nk), B (n+nk, 1), Cz (nz, .), Dz (nz, 1), C4 (3, .), D4 (3, 1)."""

    A: np.ndarray
    B: np.ndarray
    Cz: np.ndarray
    Dz: np.ndarray
    C4: np.ndarray
    D4: np.ndarray


def closed_loop(p: Plant, k: StateSpace) -> ClosedLoop:
    """Closed loop of the generalized plant with output feedback u = K y (Dy = 0)."""
    A = np.block([[p.A + p.B2 @ k.D @ p.Cy, p.B2 @ k.C], [k.B @ p.Cy, k.A]])
    B = np.vstack([p.B1 + p.B2 @ k.D @ p.Dy, k.B @ p.Dy])
    Cz = np.hstack([p.C1 + p.D12 @ k.D @ p.Cy, p.D12 @ k.C])
    Dz = p.D11 + p.D12 @ k.D @ p.Dy
    C4 = np.hstack([p.C2 + p.D22 @ k.D @ p.Cy, p.D22 @ k.C])
    D4 = p.D21 + p.D22 @ k.D @ p.Dy
    return ClosedLoop(A=A, B=B, Cz=Cz, Dz=Dz, C4=C4, D4=D4)


def _sigma_max(A, B, C, D, w: float) -> float:
    n = A.shape[0]
    G = C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D
    return float(np.linalg.svd(G, compute_uv=False)[0])


def hinf_norm(A, B, C, D, rtol: float = 1e-9, max_iter: int = 100) -> tuple[float, float]:
    """H-infinity norm of a stable continuous system and the frequency (rad/s) where it peaks.

    Bruinsma-Steinbuch (1990): lower bound from test frequencies, then repeatedly find the
    imaginary-axis eigenvalues of the Hamiltonian at (1 + 2 rtol) * lower bound; when there are
    none, the bound is the norm to relative accuracy 2 rtol. Raises ``ValueError`` if A is not
    Hurwitz (the norm would be that of an unstable system).
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in (A, B, C, D))
    ev = np.linalg.eigvals(A)
    if np.max(ev.real) >= 0:
        raise ValueError("hinf_norm: A is not Hurwitz")
    cands = [0.0] + [abs(complex(p).imag) for p in ev] + [float(np.max(np.abs(ev)))]
    cands += [abs(p) for p in ev]
    lb, wpk = float(np.linalg.svd(D, compute_uv=False)[0]), np.inf
    for w in cands:
        s = _sigma_max(A, B, C, D, w)
        if s > lb:
            lb, wpk = s, w
    for _ in range(max_iter):
        g = (1 + 2 * rtol) * lb
        R = g * g * np.eye(D.shape[1]) - D.T @ D
        S = g * g * np.eye(D.shape[0]) - D @ D.T
        Ri = np.linalg.inv(R)
        H = np.block([
            [A + B @ Ri @ D.T @ C, B @ Ri @ B.T],
            [-C.T @ np.linalg.solve(S, C) * g * g, -(A + B @ Ri @ D.T @ C).T],
        ])
        eh = np.linalg.eigvals(H)
        scale = max(1.0, float(np.max(np.abs(eh))))
        imag = np.sort([e.imag for e in eh if abs(e.real) <= 1e-8 * scale and e.imag >= 0])
        if imag.size < 2:
            if imag.size == 1:  # tangency: the peak itself
                s = _sigma_max(A, B, C, D, float(imag[0]))
                if s > lb:
                    lb, wpk = s, float(imag[0])
                    continue
            return lb, wpk
        new = lb
        for a, b in zip(imag[:-1], imag[1:]):
            m = 0.5 * (a + b)
            s = _sigma_max(A, B, C, D, m)
            if s > new:
                new, wpk = s, m
        if new <= lb * (1 + 1e-15):
            return lb, wpk
        lb = new
    return lb, wpk


def gramian(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Controllability Gramian W: A W + W A' + B B' = 0 (A Hurwitz)."""
    W = sla.solve_continuous_lyapunov(A, -B @ B.T)
    return (W + W.T) / 2


def min_damping_ratio(poles: np.ndarray) -> float:
    """Smallest damping ratio -Re(s) / |s| (-) over continuous-time poles (shape (n,), rad/s): 1 for
    a real stable pole, 0 for a pole at the origin or on the imaginary axis, negative when a pole is
    unstable; 1 for no poles."""
    poles = np.asarray(poles, complex)
    mag = np.abs(poles)
    return float(np.min(-poles.real / np.where(mag > 0, mag, 1.0))) if poles.size else 1.0


def gh2_norms(cl: ClosedLoop) -> np.ndarray:
    """Energy-to-peak gain of each z4 channel: sqrt(c_i W c_i'); shape (3,).

    |z4_i(t)| <= sqrt(rho) * gain_i for every road input with int(w^2 dt) <= rho (D4 = 0).
    """
    if np.any(np.abs(cl.D4) > 0):
        raise ValueError("generalized H2 norm is infinite: D4 != 0")
    W = gramian(cl.A, cl.B)
    return np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", cl.C4, W, cl.C4), 0.0))


@dataclass(frozen=True)
class Verification:
    """What the closed loop does, computed from (plant, controller) only."""

    hinf_norm: float
    hinf_frequency: float          # rad/s
    gh2_norms: np.ndarray          # (3,), per z4 channel, per sqrt(m^2/s) of road energy
    peak_bounds: np.ndarray        # (3,), normalised worst-case peaks at the design rho
    closed_loop_poles: np.ndarray  # complex
    controller_poles: np.ndarray   # complex
    stable: bool


def verify(p: Plant, k: StateSpace, rho: float) -> Verification:
    cl = closed_loop(p, k)
    poles = np.linalg.eigvals(cl.A)
    kp = np.linalg.eigvals(k.A) if k.A.size else np.zeros(0, complex)
    stable = bool(np.max(poles.real) < 0)
    if not stable:
        nan3 = np.full(3, np.inf)
        return Verification(np.inf, np.nan, nan3, nan3, poles, kp, False)
    hn, wpk = hinf_norm(cl.A, cl.B, cl.Cz, cl.Dz)
    g = gh2_norms(cl)
    return Verification(hn, wpk, g, np.sqrt(rho) * g, poles, kp, True)
