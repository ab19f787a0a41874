"""Supply-aware design: the winding voltage as a constraint output of the upper LMI design.

The lower loop needs the winding voltage (docs/design-notes.md#supply-aware-design)

    U = R I + L dI/dt + phi v = Cv x + Dv u + Ev du/dt,   I = u / phi, v = dxs - dxu,

(:func:`codegen.plant.voltage_output`, ideal current loop). ``du/dt`` is not affine in the
change of variables of the plain plant, so the design is made for the plant *augmented with an
integrator at its input*: the augmented plant has the states xa = [x; u], the input du/dt and the
measurements ya = [y; u] (u is the controller's own output, known exactly). On it U is an output
with a feedthrough from the input, Ua = [Cv, Dv] xa + Ev (du/dt), exactly the structure of the
peak outputs of :mod:`codegen.synthesis.lmi`. The full-order controller of the augmented plant
(n + 1 = 5 states) and the integrator together are the final controller from y to u
(:func:`realize_with_integrator`, order 6, strictly proper). The closed loop from the road to
z, z4 and U is the same system whichever way it is written, so the H-infinity, peak and region
LMIs keep their meaning, and U has no feedthrough from the road: its variance on white road
velocity is finite.

Form: RMS (H2) on the design road, the primary form because the acceptance is about the fraction
of time in saturation on random roads. The road velocity of an ISO 8608 class at speed V is white
with the one-sided PSD S1 = (2 pi n0)^2 Gd(n0) V (docs/design-notes.md#road-roughness), i.e. the
intensity q = S1 / 2 (m^2/s, :func:`codegen.road.velocity_intensity`): E[w(t) w(s)] = q delta(t - s).
Then var(U) = q c W c' with W the closed-loop controllability Gramian. The LMIs
(:func:`codegen.synthesis.h2.add_rms_outputs`: common Lyapunov matrix with the other objectives,
tau > 0 a fixed scaling searched over :data:`TAU_GRID`)

    [[He(MA), b], [b', -tau]] < 0  (W <= tau P^-1),    [[X, I, R'], [I, Y, S'], [R, S, 1 / tau]] > 0

with R, S the voltage row scaled by sqrt(q) / sigma_max, give var(U) < sigma_max^2: a bound,
conservative because P is shared. A second row bounds the RMS force by umax / k_u
(``force_saturation``): without it the voltage-optimal controller needs currents far beyond the
i_ref clamp, which then breaks the linear loop. sigma_max = (1 - voltage_margin) U_supply / k with k the
two-sided Gaussian quantile of the target saturation fraction f, P(|N(0, 1)| > k) = f
(:func:`codegen.synthesis.h2.gaussian_quantile`). What is
exact: the closed-loop covariance (Lyapunov equation, recomputed from the recovered controller by
:func:`voltage_statistics`); what is assumed: an ideal current loop (U as above) and a Gaussian U
(the loop is linear and the road Gaussian, so U *is* Gaussian while nothing saturates; saturation
itself makes the measured fraction differ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..params import Params
from ..plant import Plant, voltage_output
from ..road import velocity_intensity as road_intensity
from .h2 import add_rms_outputs, gaussian_quantile, saturation_fraction
from .lmi import ScaledPlant, Scaling, _Problem, scale_plant
from .recover import StateSpace

INTEGRATOR_RATE = 10.0
"""rad/s: the scale of du/dt in the LMI (du/dt in units of umax x 10 1/s) that keeps the
augmented input column O(1); it changes no norm (only an input scaling)."""


@dataclass(frozen=True)
class SupplyTarget:
    """What the voltage constraint demands on the design road.

    q : road-velocity intensity (m^2/s); sigma_max : largest RMS voltage allowed (V);
    limit : the usable voltage (1 - margin) x supply (V); supply : the supply voltage (V).
    """

    iso_class: str
    speed_kmh: float
    q: float
    sigma_max: float
    limit: float
    supply: float
    target_fraction: float
    force_sigma_max: float
    force_fraction: float


def target(params: Params) -> SupplyTarget:
    """The RMS bounds of ``design.supply`` (voltage in V, force in N) on its design road."""
    s = params.design.supply
    supply = params.motor.supply_voltage
    limit = (1.0 - s.voltage_margin) * supply
    return SupplyTarget(iso_class=s.iso_class, speed_kmh=s.speed_kmh,
                        q=road_intensity(s.iso_class, s.speed_kmh),
                        sigma_max=limit / gaussian_quantile(s.target_saturation),
                        limit=limit, supply=supply, target_fraction=s.target_saturation,
                        force_sigma_max=params.limits.umax / gaussian_quantile(s.force_saturation),
                        force_fraction=s.force_saturation)


# ---- the augmented plant ------------------------------------------------------------------------

@dataclass(frozen=True)
class AugmentedPlant:
    """Plant with an integrator at its input, SI: states [x; u], input du/dt (N/s),
    measurements [y; u]; ``plant`` keeps the original data for the z, z4 outputs.
    ``Cv`` (1, n+1) and ``Ev`` (1, 1): the voltage U = Cv xa + Ev du/dt (V)."""

    plant: Plant
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    C2: np.ndarray
    D22: np.ndarray
    Cy: np.ndarray
    Cv: np.ndarray
    Ev: np.ndarray


def augment(p: Plant, params: Params) -> AugmentedPlant:
    n = p.n
    Cv, Dv, Ev = voltage_output(params)
    A = np.block([[p.A, p.B2], [np.zeros((1, n)), np.zeros((1, 1))]])
    B1 = np.vstack([p.B1, np.zeros((1, 1))])
    B2 = np.vstack([np.zeros((n, 1)), np.ones((1, 1))])
    Cy = np.block([[p.Cy, p.Dy], [np.zeros((1, n)), np.ones((1, 1))]])
    return AugmentedPlant(plant=p, A=A, B1=B1, B2=B2, C1=np.hstack([p.C1, p.D12]), D11=p.D11,
                          D12=np.zeros((p.C1.shape[0], 1)), C2=np.hstack([p.C2, p.D22]),
                          D22=np.zeros((p.C2.shape[0], 1)), Cy=Cy, Cv=np.hstack([Cv, Dv]), Ev=Ev)


def scaled_augmented(ap: AugmentedPlant, base: Scaling) -> tuple[ScaledPlant, np.ndarray, np.ndarray]:
    """(ScaledPlant, Cv scaled, Ev scaled): states by (Tx, umax), du/dt by umax x INTEGRATOR_RATE,
    measurements by (Ty, umax). The voltage row stays in volts."""
    su_v = base.su * INTEGRATOR_RATE
    Tx = sla.block_diag(base.Tx, [[base.su]])
    Ty = sla.block_diag(base.Ty, [[base.su]])
    sp = scale_plant(ap, Scaling(Tx=Tx, su=su_v, Ty=Ty))
    return sp, ap.Cv @ Tx, ap.Ev * su_v


def add_voltage_rms(pb: _Problem, Cv: np.ndarray, Ev: np.ndarray, gain: float, tau: float = 1.0,
                    force_gain: float | None = None) -> None:
    """RMS voltage < sigma_max (and RMS force < force_sigma_max) on the design road:
    :func:`codegen.synthesis.h2.add_rms_outputs` with unit bounds.

    Parameters
    ----------
    pb : a problem on the scaled augmented plant (:func:`scaled_augmented`).
    Cv : (1, n + 1) voltage row of the scaled augmented state (V per scaled unit).
    Ev : (1, 1) voltage per scaled du/dt (V).
    gain : sqrt(q) / sigma_max ((m^2/s)^(1/2) / V, q the road intensity, sigma_max in V): the
        voltage row normalised to the bound 1.
    tau : the fixed Gramian scaling (:data:`TAU_GRID`).
    force_gain : sqrt(q) Tx_u / force_sigma_max for the force u (the last augmented state, scaled
        by Tx_u = umax), or None for no force row.
    """
    rows = {0: (Cv, Ev, gain, 1.0)}
    if force_gain is not None:
        cu = np.zeros((1, pb.n))
        cu[0, -1] = 1.0
        rows[1] = (cu, np.zeros((1, 1)), force_gain, 1.0)
    add_rms_outputs(pb, rows, tau=tau, name="voltage")


def realize_with_integrator(ka: StateSpace) -> StateSpace:
    """The final controller y -> u of an augmented-plant controller ya = [y; u] -> du/dt.

    States [xi; u]: xi' = Ak xi + Bk_y y + Bk_u u, u' = Ck xi + Dk_y y + Dk_u u, output u.
    Order nk + 1, strictly proper (D = 0).
    """
    nk = ka.A.shape[0]
    By, Bu = ka.B[:, :-1], ka.B[:, -1:]
    Dy, Du = ka.D[:, :-1], ka.D[:, -1:]
    A = np.block([[ka.A, Bu], [ka.C, Du]])
    B = np.vstack([By, Dy])
    C = np.hstack([np.zeros((1, nk)), np.ones((1, 1))])
    return StateSpace(A=A, B=B, C=C, D=np.zeros((1, By.shape[1])))


# ---- verification (independent of the LMI variables) --------------------------------------------

@dataclass(frozen=True)
class VoltageStatistics:
    """Closed-loop voltage on the design road (ideal current loop, Gaussian).

    rms_V : RMS of U (V); saturation_fraction : P(|U| > supply); limit_fraction : P(|U| > the
    usable voltage (1 - margin) supply); iso_class, speed_kmh : the design road.
    """

    rms_V: float
    saturation_fraction: float
    limit_fraction: float
    iso_class: str
    speed_kmh: float
    supply_V: float

    def as_dict(self) -> dict:
        """The road and the figures on it in one dict (``synth --json``'s ``supply_road``): every
        number sits beside the road it belongs to (docs/design-notes.md#json-roads)."""
        return {"iso_class": self.iso_class, "speed_kmh": self.speed_kmh,
                "prediction_model": "ideal_loop",
                "rms_voltage_predicted_v": self.rms_V,
                "voltage_saturation_fraction_predicted": self.saturation_fraction,
                "supply_voltage_v": self.supply_V}


def voltage_row(params: Params, p: Plant, k: StateSpace) -> np.ndarray:
    """c (1, n + nk) with U = c x_cl in the closed loop of ``p`` and ``k`` (x_cl = [x; xi]).

    U = Cv x + Dv u + Ev du/dt with u = Cu x_cl and du/dt = Cu A_cl x_cl + Cu B_cl w; Cu B_cl = 0
    for this plant (the measurements y = [stroke, body velocity] do not see the road velocity
    directly and Dy = 0), checked here: U then has no feedthrough and a finite variance.
    """
    from .verify import closed_loop

    cl = closed_loop(p, k)
    Cv, Dv, Ev = voltage_output(params)
    Cu = np.hstack([k.D @ p.Cy, k.C])
    feed = float(np.abs(Cu @ cl.B).max())
    if feed > 1e-12 * max(1.0, float(np.abs(Cu).max())):
        raise ValueError("voltage_row: du/dt has a feedthrough from the road velocity")
    return np.hstack([Cv, np.zeros((1, k.A.shape[0]))]) + Dv @ Cu + Ev @ Cu @ cl.A


def voltage_statistics(params: Params, p: Plant, k: StateSpace, iso_class: str | None = None,
                       speed_kmh: float | None = None) -> VoltageStatistics:
    """RMS voltage and predicted saturation fraction from the closed-loop Lyapunov equation.

    Road: ``iso_class``/``speed_kmh`` (default the design road ``design.supply``). The closed loop
    must be stable (raises ValueError otherwise).
    """
    from .verify import closed_loop, gramian

    s = params.design.supply
    iso_class = iso_class or s.iso_class
    speed_kmh = speed_kmh if speed_kmh is not None else s.speed_kmh
    cl = closed_loop(p, k)
    if np.max(np.linalg.eigvals(cl.A).real) >= 0:
        raise ValueError("voltage_statistics: the closed loop is unstable")
    c = voltage_row(params, p, k)
    W = gramian(cl.A, cl.B)
    q = road_intensity(iso_class, speed_kmh)
    sigma = math.sqrt(max(float(q * (c @ W @ c.T)[0, 0]), 0.0))
    supply = params.motor.supply_voltage
    limit = (1.0 - s.voltage_margin) * supply
    return VoltageStatistics(rms_V=sigma, saturation_fraction=saturation_fraction(supply, sigma),
                             limit_fraction=saturation_fraction(limit, sigma), iso_class=iso_class,
                             speed_kmh=speed_kmh, supply_V=supply)


# ---- the design ---------------------------------------------------------------------------------

TAU_GRID = (1.0, 10.0, 100.0, 300.0, 1000.0, 1500.0, 2000.0, 3000.0, 5000.0)
"""Values of the Gramian scaling tau tried (:func:`codegen.synthesis.h2.add_rms_outputs`): the design keeps the one of
least gamma among the feasible ones (9 LMI solves). tau = 1 is the natural value in rigorous mode
(its bounded-real LMI implies P^-1 >= W); paper mode needs tau ~ gamma^2 (its w-block LMI gives only
P^-1 >= W / gamma^2). Clarabel fails on some points; the grid is what worked for S1-S3."""


@dataclass(frozen=True)
class SupplySolution:
    """A supply-aware LMI solution: the final controller y -> u (SI, order n + 2), the LMI data,
    the tau used and the split condition of the augmented recovery."""

    controller: StateSpace
    lmi: object
    tau: float
    split_condition: float
    tried: tuple


def _supply_problem(params: Params, p: Plant):
    """(scaled augmented plant, ``lmis``): ``lmis(tau)`` is the ``extra`` callable of
    :func:`codegen.synthesis.lmi.solve_design` / ``solve_envelope`` adding the RMS voltage and force
    LMIs of ``design.supply`` (:func:`add_voltage_rms`) at the Gramian scaling tau."""
    from .lmi import scaling_for

    tg = target(params)
    sp, Cv, Ev = scaled_augmented(augment(p, params), scaling_for(params))
    gain = math.sqrt(tg.q) / tg.sigma_max
    force_gain = math.sqrt(tg.q) * sp.scaling.Tx[-1, -1] / tg.force_sigma_max

    def lmis(tau: float):
        return lambda pb: add_voltage_rms(pb, Cv, Ev, gain, tau, force_gain)
    return sp, lmis


def solve_supply_design(params: Params, p: Plant, *, mode: str, rho: float):
    """Solve the mode's LMIs on the integrator-augmented plant with the RMS voltage and force
    constraints of ``design.supply``; search tau over :data:`TAU_GRID`.

    Returns (SupplySolution or None, last status). The LMIs of the mode are the same functions as
    the plain design's (:func:`codegen.synthesis.lmi.solve_design`) on the augmented data.
    """
    from .lmi import solve_design
    from .recover import recover

    ds = params.design
    sp, supply_lmis = _supply_problem(params, p)
    best, status, tried = None, "not solved", []
    for tau in TAU_GRID:
        sol, st = solve_design(sp, mode=mode, rho=rho, peak_form=ds.peak_form, region=ds.pole_region,
                               solver=ds.solver, margin=ds.lmi_margin, tie_break=ds.tie_break,
                               extra=supply_lmis(tau))
        tried.append((tau, st, None if sol is None else float(sol.gamma)))
        status = st
        if sol is not None and (best is None or sol.gamma < best[0].gamma):
            best = (sol, tau)
    if best is None:
        return None, status
    sol, tau = best
    ka, cond = recover(sol, sp)
    return SupplySolution(controller=realize_with_integrator(ka), lmi=sol, tau=tau,
                          split_condition=cond, tried=tuple(tried)), sol.status


def supply_envelope(params: Params, p: Plant):
    """Guaranteed envelope with the supply rows: the least common peak corner t* of the energy
    LMIs (P^-1 >= Gramian, peaks <= t) on the augmented plant together with the RMS voltage and
    force LMIs, over :data:`TAU_GRID`; rho_max = 1 / t* (docs/design-notes.md#energy-to-peak-guarantee).

    Returns (t*, tau) or (None, last status).
    """
    from .lmi import solve_envelope

    ds = params.design
    sp, supply_lmis = _supply_problem(params, p)
    best, status = None, "not solved"
    for tau in TAU_GRID:
        sol, status = solve_envelope(sp, peak_form=ds.peak_form, region=ds.pole_region, solver=ds.solver,
                                     margin=ds.lmi_margin, tie_break=ds.tie_break, extra=supply_lmis(tau))
        if sol is not None and (best is None or sol.t < best[0]):
            best = (float(sol.t), tau)
    return best if best is not None else (None, status)


def check_supply(params: Params, p: Plant, k: StateSpace, label: str, rtol: float = 1e-3) -> dict:
    """Verify a supply-aware controller from its own closed loop (Lyapunov covariance, independent
    of the LMI variables) against what the LMIs promised: RMS voltage <= sigma_max and RMS force
    <= force_sigma_max on the design road. Returns the ``supply_road`` entry of ``synth --json``
    (the road, its predictions and the bounds; units in lower-case key suffixes: _v volts, _n newtons);
    raises VerificationError.
    """
    from ..errors import VerificationError
    from .verify import closed_loop, gramian

    tg = target(params)
    st = voltage_statistics(params, p, k)
    cl = closed_loop(p, k)
    cu = np.hstack([k.D @ p.Cy, k.C])
    force_rms = math.sqrt(max(float(tg.q * (cu @ gramian(cl.A, cl.B) @ cu.T)[0, 0]), 0.0))
    if st.rms_V > tg.sigma_max * (1 + rtol):
        raise VerificationError(
            f"{label}: verified RMS voltage {st.rms_V:.4g} V on class {tg.iso_class} at "
            f"{tg.speed_kmh:g} km/h exceeds the LMI bound {tg.sigma_max:.4g} V (design.supply)")
    if force_rms > tg.force_sigma_max * (1 + rtol):
        raise VerificationError(
            f"{label}: verified RMS force {force_rms:.4g} N on class {tg.iso_class} at "
            f"{tg.speed_kmh:g} km/h exceeds the LMI bound {tg.force_sigma_max:.4g} N (design.supply)")
    return {**st.as_dict(), "rms_voltage_bound_v": tg.sigma_max,
            "voltage_limit_v": tg.limit, "voltage_limit_fraction_predicted": st.limit_fraction,
            "rms_force_predicted_n": force_rms, "rms_force_bound_n": tg.force_sigma_max,
            "force_saturation_fraction_predicted": saturation_fraction(params.limits.umax, force_rms),
            "target_saturation": tg.target_fraction, "target_force_saturation": tg.force_fraction}
