"""Recover the controller (Ak, Bk, Ck, Dk) from the LMI variables (Scherer et al. 1997).

M N' = I - X Y is split by an SVD, I - XY = U S V', M = U S^1/2, N = V S^1/2, which balances the
two factors (cond(M) = cond(N) = sqrt(cond(I - XY))) and is the best-conditioned split available.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lmi import LmiSolution, ScaledPlant


@dataclass(frozen=True)
class StateSpace:
    """Continuous LTI controller xi' = A xi + B y, u = C xi + D y (SI: y [m, m/s] in, u [N] out).

    Shapes: A (nk, nk), B (nk, 2), C (1, nk), D (1, 2).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray

    def as_lists(self) -> dict:
        return {k: np.asarray(getattr(self, k)).tolist() for k in "ABCD"}


def recover(sol: LmiSolution, sp: ScaledPlant) -> tuple[StateSpace, float]:
    """Controller in SI units from an LMI solution in scaled units, and cond(I - XY)."""
    X, Y = sol.X, sol.Y
    n = X.shape[0]
    IXY = np.eye(n) - X @ Y
    U, S, Vt = np.linalg.svd(IXY)
    cond = float(S[0] / S[-1])
    rs = np.sqrt(S)
    M = U * rs            # U diag(sqrt S)
    N = Vt.T * rs         # V diag(sqrt S)
    Mti = np.linalg.inv(M.T)
    Ni = np.linalg.inv(N)
    A, B2, Cy = sp.A, sp.B2, sp.Cy
    Dk = sol.Dh
    Ck = (sol.Ch - Dk @ Cy @ X) @ Mti
    Bk = Ni @ (sol.Bh - Y @ B2 @ Dk)
    Ak = Ni @ (sol.Ah - Y @ (A + B2 @ Dk @ Cy) @ X) @ Mti - Bk @ Cy @ X @ Mti - Ni @ Y @ B2 @ Ck
    # back to SI units: us = Cks xi + Dks ys, ys = Ty^-1 y, u = su us
    s = sp.scaling
    Tyi = np.linalg.inv(s.Ty)
    ctrl = StateSpace(A=Ak, B=Bk @ Tyi, C=s.su * Ck, D=s.su * Dk @ Tyi)
    return ctrl, cond
