"""LMI problems of the upper layer in the Scherer-Gahinet-Chilali change of variables.

With the closed-loop Lyapunov matrix P = [[Y, N], [N', *]], P^-1 = [[X, M], [M', *]] and the
linearising variables (Ah, Bh, Ch, Dh), every closed-loop condition becomes an LMI in
(X, Y, Ah, Bh, Ch, Dh). The problem is solved in scaled coordinates (stroke by hmax, tyre
deflection by the static deflection, force by umax, y accordingly; docs/design-notes.md#lmi-scaling), which leaves every
norm unchanged because only states, u and y are scaled, never w or z.

Forms (see docs/design-notes.md#energy-to-peak-guarantee and docs/design-notes.md#gamma-placement):

- ``bounded-real``: [[He(AX + B2 Ch), *, *, *], [Ah + (A + B2 Dh Cy)', He(YA + Bh Cy), *, *],
  [B1', (Y B1)', -w I, *], [C1 X + D12 Ch, C1 + D12 Dh Cy, D11, -z I]] < 0 with
  (w, z) = (1, gamma^2) ("z-block", as printed in eq. 8) or (gamma^2, 1) ("w-block").
- ``energy`` (covariance): [[He(M_A), b / sqrt(tau)], [b' / sqrt(tau), -I]] < 0, b = [B1; Y B1]:
  the closed-loop Gramian W <= tau P^-1 (eq. 9a for tau = 1).
- output (``peak``, RMS/H2): [[X, I, R'], [I, Y, S'], [R, S, T]] > 0 with R = C X + E Ch,
  S = C + E Dh Cy for an output z = C x + E u: c_cl P^-1 c_cl' < T (:meth:`_Problem.output_bound`).
  Peak: (C, E) = (C2, D22), per channel (T = t_i scalar) or lumped (T = t I); RMS outputs on the
  white road: :mod:`codegen.synthesis.h2`.
- ``D-region``: disk, decay and sector LMIs on (M_P, M_A) = ([[X, I], [I, Y]],
  [[AX + B2 Ch, A + B2 Dh Cy], [Ah, YA + Bh Cy]]).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from ..errors import ConfigError
from ..params import Params, PoleRegion
from ..plant import Plant


@dataclass(frozen=True)
class Scaling:
    """x = Tx xs, u = su us, y = Ty ys (diagonal scalings, SI per scaled unit).

    Time is not scaled: with the disk LMI normalised by its radius, scaling time by 10-70 rad/s made
    clarabel return inaccurate points (S3 paper mode) for the paper's data.
    """

    Tx: np.ndarray
    su: float
    Ty: np.ndarray


@dataclass(frozen=True)
class ScaledPlant:
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    C2: np.ndarray
    D22: np.ndarray
    Cy: np.ndarray
    scaling: Scaling


def scaling_for(params: Params) -> Scaling:
    """Scales that make the LMI data O(1): stroke/hmax, tyre deflection/static deflection, u/umax."""
    static_deflection = params.tyre_static_load / params.vehicle.ku
    Tx = np.diag([params.limits.hmax, 1.0, static_deflection, 1.0])
    Ty = np.diag([params.limits.hmax, 1.0])
    return Scaling(Tx=Tx, su=params.limits.umax, Ty=Ty)


def scale_plant(p: Plant, s: Scaling) -> ScaledPlant:
    """``p`` in the scaled coordinates of ``s`` (xs = Tx^-1 x, us = u / su, ys = Ty^-1 y; w and z
    unscaled). ``p``: a :class:`~codegen.plant.Plant` or any plant with its fields A, B1, B2, C1,
    D11, D12, C2, D22, Cy (e.g. :class:`codegen.synthesis.supply.AugmentedPlant`)."""
    Ti = np.linalg.inv(s.Tx)
    return ScaledPlant(
        A=Ti @ p.A @ s.Tx, B1=Ti @ p.B1, B2=Ti @ p.B2 * s.su, C1=p.C1 @ s.Tx, D11=p.D11,
        D12=p.D12 * s.su, C2=p.C2 @ s.Tx, D22=p.D22 * s.su, Cy=np.linalg.inv(s.Ty) @ p.Cy @ s.Tx,
        scaling=s)


@dataclass
class LmiSolution:
    """Values of the LMI variables (scaled coordinates) and solver facts."""

    X: np.ndarray
    Y: np.ndarray
    Ah: np.ndarray
    Bh: np.ndarray
    Ch: np.ndarray
    Dh: np.ndarray
    gamma: float | None
    t: float | None
    status: str
    solver: str
    solve_time_s: float
    max_residual: float


_OK = ("optimal", "optimal_inaccurate")


def _sym(M: cp.Expression) -> cp.Expression:
    return (M + M.T) / 2


class _Problem:
    """Builder for one synthesis problem; constraints collected as (name, expression >= 0)."""

    def __init__(self, sp: ScaledPlant, margin: float):
        n, ny = sp.A.shape[0], sp.Cy.shape[0]
        self.sp, self.n, self.margin = sp, n, margin
        self.X = cp.Variable((n, n), symmetric=True, name="X")
        self.Y = cp.Variable((n, n), symmetric=True, name="Y")
        self.Ah = cp.Variable((n, n), name="Ah")
        self.Bh = cp.Variable((n, ny), name="Bh")
        self.Ch = cp.Variable((1, n), name="Ch")
        self.Dh = cp.Variable((1, ny), name="Dh")
        self.psd: list[tuple[str, cp.Expression]] = []  # expressions that must be >= margin I

    def add_psd(self, name: str, M: cp.Expression) -> None:
        self.psd.append((name, _sym(M)))

    def coupling(self) -> None:
        n = self.n
        self.add_psd("XY", cp.bmat([[self.X, np.eye(n)], [np.eye(n), self.Y]]))

    def _MA_MP(self) -> tuple[cp.Expression, cp.Expression]:
        sp, n = self.sp, self.n
        MP = cp.bmat([[self.X, np.eye(n)], [np.eye(n), self.Y]])
        MA = cp.bmat([[sp.A @ self.X + sp.B2 @ self.Ch, sp.A + sp.B2 @ self.Dh @ sp.Cy],
                      [self.Ah, self.Y @ sp.A + self.Bh @ sp.Cy]])
        return MA, MP

    def bounded_real(self, w_weight: cp.Expression | float, z_weight: cp.Expression | float) -> None:
        sp = self.sp
        X, Y, Ah, Bh, Ch, Dh = self.X, self.Y, self.Ah, self.Bh, self.Ch, self.Dh
        nw, nz = sp.B1.shape[1], sp.C1.shape[0]
        m11 = sp.A @ X + X @ sp.A.T + sp.B2 @ Ch + (sp.B2 @ Ch).T
        m21 = Ah + (sp.A + sp.B2 @ Dh @ sp.Cy).T
        m22 = sp.A.T @ Y + Y @ sp.A + Bh @ sp.Cy + (Bh @ sp.Cy).T
        m31 = sp.B1.T
        m32 = (Y @ sp.B1).T
        m41 = sp.C1 @ X + sp.D12 @ Ch
        m42 = sp.C1 + sp.D12 @ Dh @ sp.Cy
        m43 = sp.D11
        M = cp.bmat([
            [m11, m21.T, m31.T, m41.T],
            [m21, m22, m32.T, m42.T],
            [m31, m32, -w_weight * np.eye(nw), m43.T],
            [m41, m42, m43, -z_weight * np.eye(nz)],
        ])
        self.add_psd("bounded-real", -M)

    def stability(self, tau: float = 1.0, name: str = "energy") -> None:
        """Closed-loop covariance bound W <= tau P^-1 (eq. 9a for tau = 1).

        W is the controllability Gramian of the closed loop from the disturbance w (A_cl W + W A_cl'
        + B_cl B_cl' = 0): the energy-to-peak Gramian of a unit-energy input, or the stationary
        covariance of the state for unit-intensity white w. The LMI [[He(M_A), b / sqrt(tau)],
        [b' / sqrt(tau), -I]] < 0 with b = [B1; Y B1] is the congruence by diag(P^-1, sqrt(tau))
        of A_cl P^-1 + P^-1 A_cl' + B_cl B_cl' / tau < 0, written with unit corner (better
        conditioned than a corner -tau); it implies stability. ``tau`` (> 0, -) is fixed: the product
        with P^-1 is not jointly convex.
        """
        sp = self.sp
        MA, _ = self._MA_MP()
        b = cp.vstack([sp.B1, self.Y @ sp.B1]) / math.sqrt(tau)
        M = cp.bmat([[MA + MA.T, b], [b.T, -np.eye(sp.B1.shape[1])]])
        self.add_psd(name, -M)

    def output_bound(self, name: str, C: np.ndarray, E: np.ndarray, corner, gain: float | None = None) -> None:
        """Generalized-H2 output LMI [[X, I, R'], [I, Y, S'], [R, S, T]] > 0 for the closed-loop
        output z = C x + E u of the problem's plant, u the controller's output (Scherer-Gahinet-
        Chilali: R = g (C X + E Ch), S = g (C + E Dh Cy), g = ``gain`` or 1).

        It states g^2 c_cl P^-1 c_cl' < T (c_cl the closed-loop row of z); with :meth:`stability`
        (W <= P^-1) it bounds g^2 c_cl W c_cl' < T: the squared energy-to-peak gain of z (the peak
        LMIs) or its stationary covariance on unit-intensity white w (the RMS/H2 outputs of
        :mod:`codegen.synthesis.h2`). z must not depend on w directly (no D term from w).

        Parameters
        ----------
        name : label of the LMI (residual reports).
        C : (nz, n) output map of the (scaled) plant state.
        E : (nz, nu) output map of the (scaled) plant input.
        corner : T, (nz, nz) constant or cvxpy expression (a variable for an H2 bound).
        gain : optional scalar g multiplying R and S (a normalisation kept out of C and E).
        """
        sp, n = self.sp, self.n
        R = C @ self.X + E @ self.Ch
        S = C + E @ self.Dh @ sp.Cy
        if gain is not None:
            R, S = gain * R, gain * S
        I = np.eye(n)
        self.add_psd(name, cp.bmat([[self.X, I, R.T], [I, self.Y, S.T], [R, S, corner]]))

    def peak(self, form: str, corner: cp.Expression | float, channels=None) -> None:
        """Peak LMIs of the constraint outputs z4 = C2 x + D22 u (:meth:`output_bound`): lumped
        (corner T = ``corner`` x I) or per channel (T = ``corner`` or ``corner[i]``)."""
        sp = self.sp
        if form == "lumped":
            nc = sp.C2.shape[0]
            self.output_bound("peak", sp.C2, sp.D22, corner * np.eye(nc))
            return
        for i in range(sp.C2.shape[0]) if channels is None else channels:
            c = corner[i] if isinstance(corner, (list, tuple)) else corner
            self.output_bound(f"peak[{i}]", sp.C2[i:i + 1, :], sp.D22[i:i + 1, :],
                              cp.reshape(c, (1, 1), order="F"))

    def performance(self, mode: str, g2: cp.Expression, *, rho: float, peak_form: str) -> None:
        """The bounded-real and peak LMIs of a gamma mode, gamma^2 = ``g2`` (docs/design-notes.md#gamma-placement).

        ``paper``: w-block gamma^2, lumped peak corner 1; ``printed``: z-block gamma^2, lumped corner 1
        (eq. 8, 11a as printed); ``rigorous``: z-block gamma^2, peak corners 1 / ``rho`` (m^2/s) in
        ``peak_form`` (docs/design-notes.md#energy-to-peak-guarantee); ``hinf``: bounded-real only.
        """
        if mode == "paper":
            self.bounded_real(g2, 1.0)
            self.peak("lumped", 1.0)
        elif mode == "printed":
            self.bounded_real(1.0, g2)
            self.peak("lumped", 1.0)
        elif mode == "rigorous":
            self.bounded_real(1.0, g2)
            self.peak(peak_form, 1.0 / rho)
        elif mode == "hinf":
            self.bounded_real(1.0, g2)
        else:
            raise ConfigError("--mode", mode, "allowed one of paper, rigorous, hinf, printed")

    def region(self, reg: PoleRegion) -> None:
        """D-region LMIs (radius in rad/s, decay rate in 1/s, sector half-angle in degrees from
        max_angle_deg or min_damping_ratio)."""
        MA, MP = self._MA_MP()
        if reg.disk_radius > 0:
            r = reg.disk_radius  # divided out: entries O(1) instead of O(r)
            self.add_psd("disk", cp.bmat([[MP, MA / r], [MA.T / r, MP]]))
        if reg.min_decay > 0:
            self.add_psd("decay", -(MA + MA.T + 2 * reg.min_decay * MP))
        if reg.sector_angle_deg > 0:  # min damping ratio zeta = cos(theta) (Chilali-Gahinet sector)
            th = math.radians(reg.sector_angle_deg)
            s, c = math.sin(th), math.cos(th)
            self.add_psd("sector", -cp.bmat([[s * (MA + MA.T), c * (MA - MA.T)],
                                              [c * (MA.T - MA), s * (MA + MA.T)]]))

    def regularizer(self) -> cp.Expression:
        """Tie-breaking term: keeps the optimum unique and the controller variables small."""
        return (cp.norm(cp.hstack([cp.vec(self.Ah, order="F"), cp.vec(self.Bh, order="F"), cp.vec(self.Ch, order="F"),
                                   cp.vec(self.Dh, order="F")]), 2)
                + cp.trace(self.X) + cp.trace(self.Y))

    def problem(self, objective: cp.Expression) -> cp.Problem:
        """min ``objective`` subject to every collected LMI >= margin I, in the order added."""
        cons = [M >> self.margin * np.eye(M.shape[0]) for _, M in self.psd]
        return cp.Problem(cp.Minimize(objective), cons)

    def solve(self, objective: cp.Expression, solver: str) -> tuple[str, float]:
        prob = self.problem(objective)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # an inaccurate status is reported, not warned
                if solver == "clarabel":
                    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-9, tol_gap_rel=1e-9,
                               tol_feas=1e-9, max_iter=300)
                elif solver == "scs":
                    prob.solve(solver=cp.SCS, eps_abs=1e-6, eps_rel=1e-6, max_iters=50_000,
                               acceleration_lookback=0)
                else:
                    raise ConfigError("design.solver", solver, "allowed clarabel or scs")
        except cp.error.SolverError as exc:
            return f"solver_error: {exc}".splitlines()[0], time.perf_counter() - t0
        return str(prob.status), time.perf_counter() - t0

    def residual(self) -> float:
        """Largest violation of any LMI at the returned point (>= 0; 0 means all hold)."""
        worst = 0.0
        for _, M in self.psd:
            V = np.asarray(M.value)
            worst = max(worst, -float(np.linalg.eigvalsh((V + V.T) / 2).min()))
        return max(worst, 0.0)

    def solution(self, status: str, solver: str, dt: float, gamma: float | None,
                 t: float | None) -> LmiSolution:
        return LmiSolution(
            X=np.array(self.X.value), Y=np.array(self.Y.value), Ah=np.array(self.Ah.value),
            Bh=np.array(self.Bh.value), Ch=np.array(self.Ch.value), Dh=np.array(self.Dh.value),
            gamma=gamma, t=t, status=status, solver=solver, solve_time_s=dt,
            max_residual=self.residual())


def solve_design(sp: ScaledPlant, *, mode: str, rho: float, peak_form: str, region: PoleRegion,
                 solver: str, margin: float, tie_break: float,
                 extra=None) -> tuple[LmiSolution | None, str]:
    """Minimise gamma for one mode. Returns (solution or None when infeasible, status).

    Modes: ``hinf`` (bounded-real only), ``rigorous`` (z-block gamma^2, peak corners 1/rho),
    ``paper`` (w-block gamma^2, lumped corner 1), ``printed`` (z-block gamma^2, lumped corner 1).
    ``extra``: a callable ``extra(pb)`` adding further LMIs to the :class:`_Problem` (e.g. the
    supply voltage, :func:`codegen.synthesis.supply.add_voltage_rms`).
    """
    pb = _Problem(sp, margin)
    g2 = cp.Variable(name="gamma2", nonneg=True)
    pb.coupling()
    pb.performance(mode, g2, rho=rho, peak_form=peak_form)
    pb.region(region)
    if extra is not None:
        extra(pb)
    status, dt = pb.solve(g2 + tie_break * pb.regularizer(), solver)
    if status not in _OK:
        return None, status
    return pb.solution(status, solver, dt, gamma=math.sqrt(float(g2.value)), t=None), status


def solve_envelope(sp: ScaledPlant, *, peak_form: str, region: PoleRegion, solver: str,
                   margin: float, tie_break: float, extra=None) -> tuple[LmiSolution | None, str]:
    """Minimise the common corner t of the peak LMIs with P^-1 >= Gramian (eq. 9a).

    At the optimum t*, c_i P^-1 c_i' <= t* for every channel, so rho_max = 1 / t* is the largest
    road energy for which every normalised peak is guaranteed <= 1 (docs/design-notes.md#energy-to-peak-guarantee).
    """
    pb = _Problem(sp, margin)
    t = cp.Variable(name="t", nonneg=True)
    pb.coupling()
    pb.stability()
    pb.peak(peak_form, t)
    pb.region(region)
    if extra is not None:  # further LMIs, as in solve_design
        extra(pb)
    status, dt = pb.solve(t + tie_break * 1e-3 * pb.regularizer(), solver)
    if status not in _OK:
        return None, status
    return pb.solution(status, solver, dt, gamma=None, t=float(t.value)), status
