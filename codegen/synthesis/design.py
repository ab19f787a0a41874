"""Upper-layer design: solve, recover, verify, and the guaranteed envelope.

:func:`synthesize` is the one entry point: Params + scheme (+ mode) -> :class:`Design`, which holds
the continuous controller, its independent verification and the current-loop design.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from ..current_loop import CurrentLoopDesign, design_current_loop
from ..errors import ConfigError, InfeasibleDesign, VerificationError
from ..params import Params
from ..plant import SCHEMES, Plant, plant
from .lmi import LmiSolution, ScaledPlant, scale_plant, scaling_for, solve_design, solve_envelope
from .recover import StateSpace, recover
from .verify import Verification, min_damping_ratio, verify

MODES = ("paper", "rigorous", "hinf", "printed", "comfort")

MODE_GUARANTEES = {
    "paper": ("heuristic (docs/design-notes.md#gamma-placement): gamma^2 on the w block of the bounded-real LMI and the lumped "
              "peak LMI with corner I bound only ||T_z4||_g < gamma; this reproduces the paper's "
              "behaviour but guarantees nothing about the constraints for the bump"),
    "rigorous": ("guarantee: |z4_i(t)| <= 1 for every road velocity input with int(w^2 dt) <= rho "
                 "(energy-to-peak bound sharing the Lyapunov matrix with the H-infinity bound)"),
    "hinf": "H-infinity performance only; no constraint is considered or guaranteed",
    "printed": "the LMIs exactly as printed (eq. 8, 11a): demands ||T_z4||_g < 1",
    "comfort": ("H2 design for ISO 2631-1 W_k comfort on the [road] ISO 8608 road (white road velocity), "
                "weighted stroke/force/unrecovered-power terms; RMS voltage and recovered power constraints "
                "hold for the design model's current loop on that road (docs/design-notes.md#comfort-energy-design); "
                "bump constraints are guaranteed only with design.comfort.peak_constraints at design.rho"),
}


@dataclass(frozen=True)
class Envelope:
    """Largest road energy with guaranteed constraints, for a given pole region.

    rho_max (m^2/s), bump_height_max_m (same length and speed as the configured bump),
    best_peak: best worst-case normalised peak achievable at the configured rho.
    """

    rho_max: float
    bump_height_max_m: float
    best_peak: float
    t_star: float

    def as_dict(self) -> dict:
        return {"rho_max": self.rho_max, "bump_height_max_m": self.bump_height_max_m,
                "best_peak": self.best_peak}


@dataclass(frozen=True)
class Design:
    """A verified two-layer design (SI units throughout)."""

    params: Params
    scheme: str
    mode: str
    rho: float
    gamma: float
    controller: StateSpace
    verification: Verification
    current_loop: CurrentLoopDesign
    solver: dict
    split_condition: float
    envelope: Envelope | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)
    extra: dict = field(default_factory=dict)  # mode-specific results (comfort: predictions, orders)
    supply: dict | None = None
    """Supply-aware designs: the verified voltage/force statistics on ``design.supply``'s road with
    that road (:func:`codegen.synthesis.supply.check_supply`; ``to_json``'s ``supply_road``); None otherwise."""

    @property
    def plant(self) -> Plant:
        return plant(self.params, self.scheme)

    @property
    def guarantee(self) -> str:
        return MODE_GUARANTEES[self.mode]

    def to_json(self) -> dict:
        v = self.verification
        cpl = lambda arr: [[float(z.real), float(z.imag)] for z in sorted(arr, key=lambda z: (z.real, z.imag))]
        d = {
            "scheme": self.scheme, "mode": self.mode, "feasible": True, "rho": self.rho,
            "gamma": self.gamma, "hinf_norm_verified": v.hinf_norm,
            "hinf_peak_frequency_rad_s": v.hinf_frequency,
            "peak_bounds_verified": v.peak_bounds.tolist(), "gh2_norms": v.gh2_norms.tolist(),
            "controller": self.controller.as_lists(),
            "controller_poles": cpl(v.controller_poles), "closed_loop_poles": cpl(v.closed_loop_poles),
            "solver": self.solver, "split_condition": self.split_condition,
            "current_loop": {"K": self.current_loop.K.tolist(),
                             "poles": cpl(self.current_loop.poles),
                             "Kd": self.current_loop.Kd.tolist(),
                             "poles_d": cpl(self.current_loop.poles_d)},
            "guarantee": self.guarantee, "notes": list(self.notes),
            "pole_region": {"disk_radius": self.params.design.pole_region.disk_radius,
                            "min_decay": self.params.design.pole_region.min_decay,
                            "max_angle_deg": self.params.design.pole_region.max_angle_deg,
                            "min_damping_ratio": self.params.design.pole_region.min_damping_ratio},
            "min_damping_ratio": min_damping_ratio(v.closed_loop_poles),
            "params_sha256": self.params.digest(),
        }
        if self.envelope is not None:
            d["envelope"] = self.envelope.as_dict()
        d.update(_supply_json(self))
        d.update(self.extra)  # mode-specific: comfort's controller_order is {"before", "after"} reduction
        if "supply_road" in d:
            d["supply_road"] = d.pop("supply_road")  # last: after the design road's own figures
        return d


def design_road(params: Params, mode: str) -> tuple[str, float]:
    """(ISO 8608 class, speed km/h) of the road a mode designs for and reports its top-level
    predictions on: comfort mode the configured ``[road]``, every other mode ``design.supply``'s
    road (where the supply-aware design constrains the voltage; docs/design-notes.md#json-roads)."""
    if mode == "comfort":
        return params.road.iso_class, params.road.speed_kmh
    return params.design.supply.iso_class, params.design.supply.speed_kmh


def _supply_json(d: "Design") -> dict:
    """controller_order, supply_aware, the supply voltage, ``supply_road`` (the road of
    ``design.supply`` with the predicted voltage on it: every design, closed-loop covariance, ideal
    current loop, Gaussian; docs/design-notes.md#supply-aware-design) and, beside ``design_road``,
    the top-level voltage predictions on the mode's design road (:func:`design_road`). Comfort
    mode's own ``extra`` supplies its design road and figures (of its design model's current loop);
    a comfort design without them (one loaded from a file) gets the ideal-loop figures here.
    Layout: docs/design-notes.md#json-roads."""
    from .supply import voltage_statistics

    out: dict = {"controller_order": int(d.controller.A.shape[0]), "supply_aware": d.supply is not None,
                 "supply_voltage_v": d.params.motor.supply_voltage}
    if d.supply is None and not d.verification.stable:
        return out
    supply = dict(d.supply) if d.supply is not None else \
        voltage_statistics(d.params, d.plant, d.controller).as_dict()
    if "design_road" not in d.extra:
        road = design_road(d.params, d.mode)
        top = supply if road == (supply["iso_class"], supply["speed_kmh"]) else \
            voltage_statistics(d.params, d.plant, d.controller, *road).as_dict()
        out.update({"design_road": {"iso_class": top["iso_class"], "speed_kmh": top["speed_kmh"]},
                    "design_model": top["prediction_model"],
                    "rms_voltage_predicted_v": top["rms_voltage_predicted_v"],
                    "voltage_saturation_fraction_predicted": top["voltage_saturation_fraction_predicted"]})
    out["supply_road"] = supply
    return out


def _solver_info(sol: LmiSolution) -> dict:
    return {"name": sol.solver, "status": sol.status, "solve_time_s": sol.solve_time_s,
            "max_lmi_residual": sol.max_residual}


def envelope(params: Params, scheme: str) -> tuple[Envelope, LmiSolution]:
    """Guaranteed envelope (docs/design-notes.md#energy-to-peak-guarantee) for the configured peak form and pole region."""
    ds = params.design
    sp = scale_plant(plant(params, scheme), scaling_for(params))
    sol, status = solve_envelope(sp, peak_form=ds.peak_form, region=ds.pole_region, solver=ds.solver,
                                 margin=ds.lmi_margin, tie_break=ds.tie_break)
    if sol is None:
        raise InfeasibleDesign(f"envelope of {scheme}: the stability and pole-region LMIs are "
                               f"infeasible (solver status {status}); relax design.pole_region")
    t = sol.t
    rho_max = 1.0 / t
    env = Envelope(rho_max=rho_max,
                   bump_height_max_m=params.bump.height * math.sqrt(rho_max / params.rho_bump),
                   best_peak=math.sqrt(params.rho * t), t_star=t)
    return env, sol


def synthesize(params: Params, scheme: str, mode: str | None = None, *,
               design_envelope: bool = False) -> Design:
    """Design, recover and verify the upper controller; design the current loop.

    Parameters
    ----------
    params : validated parameters (``params.design`` holds solver and region settings).
    scheme : "S1", "S2" or "S3".
    mode : "paper", "rigorous", "hinf" or "printed" (default ``params.design.mode``).
    design_envelope : in rigorous mode, design for ``envelope_margin * rho_max`` instead of rho.

    Raises
    ------
    InfeasibleDesign : no controller satisfies the LMIs; ``err.result`` holds a dict for JSON
        output (``feasible: false`` and, in rigorous mode, ``envelope``).
    VerificationError : the recovered controller does not meet what the LMIs promised.
    """
    if scheme not in SCHEMES:
        raise ConfigError("--scheme", scheme, "allowed one of " + ", ".join(SCHEMES))
    mode = mode or params.design.mode
    if mode not in MODES:
        raise ConfigError("--mode", mode, "allowed one of " + ", ".join(MODES))
    if mode == "comfort":
        if design_envelope:
            raise ConfigError("--design-envelope", True, "allowed only with --mode rigorous")
        from .comfort import synthesize_comfort
        f = synthesize_comfort(params, scheme)
        return Design(params=params, scheme=scheme, mode=mode, current_loop=design_current_loop(params),
                      envelope=None, **{**f, "notes": (MODE_GUARANTEES[mode], *f["notes"])})
    ds = params.design
    p = plant(params, scheme)
    sp: ScaledPlant = scale_plant(p, scaling_for(params))
    rho = params.rho
    env = None
    notes = [MODE_GUARANTEES[mode]]
    pr = ds.pole_region
    if pr.disk_radius > 0 or pr.min_decay > 0 or pr.sector_angle_deg > 0:
        notes.append("closed-loop pole region imposed (design.pole_region): disk r = "
                     f"{pr.disk_radius:.1f} rad/s, decay {pr.min_decay:g} 1/s, "
                     f"sector {pr.sector_angle_deg:.4g} deg (damping ratio >= "
                     f"{math.cos(math.radians(pr.sector_angle_deg)) if pr.sector_angle_deg > 0 else 0.0:.3g}, "
                     "docs/design-notes.md#min-damping); it makes the design unique "
                     "where the unconstrained optimum is degenerate (docs/design-notes.md#invariant-point) and keeps it samplable")
    if design_envelope:
        if mode != "rigorous":
            raise ConfigError("--design-envelope", True, "allowed only with --mode rigorous")
        env, _ = envelope(params, scheme)
        rho = ds.envelope_margin * env.rho_max
        notes.append(f"designed at the guaranteed envelope: rho = {ds.envelope_margin:g} x rho_max "
                     f"= {rho:.6g} m^2/s (bump height {params.bump.height * math.sqrt(rho / params.rho_bump):.4f} m)")
    if ds.supply.enabled:
        if design_envelope:  # the envelope of the supply-aware problem, not the plain plant's
            from .supply import supply_envelope
            t_star, _ = supply_envelope(params, p)
            if t_star is None:
                raise InfeasibleDesign(f"{scheme} rigorous supply-aware: no envelope (solver status {_}): "
                                       "the energy, region and supply LMIs are infeasible together; relax "
                                       "design.supply", {"scheme": scheme, "mode": mode, "feasible": False,
                                                         "supply_aware": True})
            rho_max = 1.0 / t_star
            env = Envelope(rho_max=rho_max, bump_height_max_m=params.bump.height * math.sqrt(rho_max / params.rho_bump),
                           best_peak=math.sqrt(params.rho * t_star), t_star=t_star)
            rho = ds.envelope_margin * rho_max
            notes[-1] = (f"designed at the guaranteed envelope of the supply-aware problem: rho = "
                         f"{ds.envelope_margin:g} x rho_max = {rho:.6g} m^2/s (bump height "
                         f"{params.bump.height * math.sqrt(rho / params.rho_bump):.4f} m)")
        return _synthesize_supply(params, scheme, mode, p, rho, env, notes)
    sol, status = solve_design(sp, mode=mode, rho=rho, peak_form=ds.peak_form, region=ds.pole_region,
                               solver=ds.solver, margin=ds.lmi_margin, tie_break=ds.tie_break)
    if sol is None:
        result: dict = {"scheme": scheme, "mode": mode, "feasible": False, "rho": rho,
                        "solver": {"name": ds.solver, "status": status}}
        if mode == "rigorous":
            env, _ = envelope(params, scheme)
            result["envelope"] = env.as_dict()
            raise InfeasibleDesign(
                f"{scheme} rigorous: infeasible at rho = {rho:.4g} m^2/s (no controller guarantees "
                f"the constraints); guaranteed envelope: rho_max = {env.rho_max:.4g} m^2/s, i.e. a "
                f"bump of at most {env.bump_height_max_m * 100:.2f} cm at {params.bump.length:g} m, "
                f"{params.bump.speed_kmh:g} km/h; best worst-case normalised peak at rho: "
                f"{env.best_peak:.3f} (use --design-envelope to design for the envelope)", result)
        if mode == "printed":
            raise InfeasibleDesign(
                f"{scheme} printed: the LMIs as printed (eq. 8 with gamma^2 on the z block, eq. 11a "
                f"with corner I) are infeasible (solver status {status}): they demand ||T_z4||_g < 1, "
                "which no controller achieves for these parameters; use --mode paper (heuristic) or "
                "--mode rigorous", result)
        raise InfeasibleDesign(f"{scheme} {mode}: LMIs infeasible (solver status {status}); relax "
                               "design.pole_region or the limits", result)
    ctrl, cond = recover(sol, sp)
    ver = _verified(params, scheme, mode, p, ctrl, rho, float(sol.gamma), cond)
    return Design(params=params, scheme=scheme, mode=mode, rho=rho, gamma=float(sol.gamma), controller=ctrl,
                  verification=ver, current_loop=design_current_loop(params),
                  solver=_solver_info(sol), split_condition=cond, envelope=env, notes=tuple(notes))


def _synthesize_supply(params: Params, scheme: str, mode: str, p: Plant, rho: float,
                       env: Envelope | None, notes: list) -> Design:
    """The supply-aware design (docs/design-notes.md#supply-aware-design): the mode's LMIs on the
    integrator-augmented plant plus the RMS voltage and force LMIs, verified from the final
    controller's closed loop (the mode's checks and the covariance of U)."""
    from .supply import check_supply, solve_supply_design, target

    tg = target(params)
    sup, status = solve_supply_design(params, p, mode=mode, rho=rho)
    if sup is None:
        s = params.design.supply
        result = {"scheme": scheme, "mode": mode, "feasible": False, "rho": rho, "supply_aware": True,
                  "supply_road": {"iso_class": tg.iso_class, "speed_kmh": tg.speed_kmh,
                                  "rms_voltage_bound_v": tg.sigma_max, "rms_force_bound_n": tg.force_sigma_max},
                  "solver": {"name": params.design.solver, "status": status}}
        raise InfeasibleDesign(
            f"{scheme} {mode} supply-aware: LMIs infeasible (solver status {status}) for "
            f"design.supply.target_saturation = {s.target_saturation:g} (RMS voltage <= {tg.sigma_max:.3g} V) "
            f"and force_saturation = {s.force_saturation:g} on class {s.iso_class} at {s.speed_kmh:g} km/h; "
            "relax design.supply", result)
    sol = sup.lmi
    label = f"{scheme} {mode} supply-aware"
    ver = _verified(params, label.split()[0], mode, p, sup.controller, rho, float(sol.gamma), sup.split_condition)
    supply = check_supply(params, p, sup.controller, label)  # tau: in solver
    notes.append(f"supply-aware (design.supply): RMS voltage <= {tg.sigma_max:.3g} V and RMS force <= "
                 f"{tg.force_sigma_max:.4g} N on class {tg.iso_class} at {tg.speed_kmh:g} km/h (ideal current "
                 f"loop), controller order {sup.controller.A.shape[0]} (integrator at the plant input)")
    solver = {**_solver_info(sol), "tau": sup.tau,
              "tau_tried": [[t, st, g] for t, st, g in sup.tried]}
    return Design(params=params, scheme=scheme, mode=mode, rho=rho, gamma=float(sol.gamma),
                  controller=sup.controller, verification=ver, current_loop=design_current_loop(params),
                  solver=solver, split_condition=sup.split_condition, envelope=env, notes=tuple(notes),
                  supply=supply)


def _verified(params: Params, scheme: str, mode: str, p: Plant, ctrl: StateSpace, rho: float,
              gamma: float, cond: float) -> Verification:
    """Verification of a controller from its closed loop; VerificationError if it falls short."""
    ds = params.design
    ver = verify(p, ctrl, rho)
    if not ver.stable:
        raise VerificationError(f"{scheme} {mode}: recovered closed loop is unstable "
                                f"(max Re = {np.max(ver.closed_loop_poles.real):.3g}); cond(I-XY) = {cond:.3g}")
    if ver.hinf_norm > gamma * (1 + ds.hinf_tolerance):
        raise VerificationError(f"{scheme} {mode}: verified H-infinity norm {ver.hinf_norm:.6g} exceeds "
                                f"gamma = {gamma:.6g} by more than {ds.hinf_tolerance:.1%}")
    zeta_req = math.cos(math.radians(ds.pole_region.sector_angle_deg)) if ds.pole_region.sector_angle_deg > 0 else 0.0
    zeta = min_damping_ratio(ver.closed_loop_poles)
    # the sector LMI holds with margin design.lmi_margin; 1e-3 relative covers the solver's 1e-9
    # feasibility tolerance mapped through the pole sensitivity of a near-defective closed loop
    if zeta_req > 0 and zeta < zeta_req * (1 - 1e-3):
        raise VerificationError(f"{scheme} {mode}: verified closed-loop damping ratio {zeta:.4g} is below "
                                f"design.pole_region.min_damping_ratio = {zeta_req:.4g}")
    if mode == "rigorous" and np.max(ver.peak_bounds) > 1 + 1e-6:
        raise VerificationError(f"{scheme} rigorous: verified peak bound {np.max(ver.peak_bounds):.6g} "
                                f"exceeds 1 at rho = {rho:.4g}")
    return ver


def from_controller(params: Params, scheme: str, mode: str, controller: StateSpace, gamma: float,
                    source: str, solver: dict | None = None, *, rho: float | None = None,
                    envelope: Envelope | None = None) -> Design:
    """A Design from a given controller (e.g. the ``controller`` of a design file).

    The controller is verified exactly like a fresh one (closed-loop stability, H-infinity norm
    <= gamma within ``design.hinf_tolerance``, rigorous peaks at ``rho``), from its own closed loop;
    ``gamma`` is the LMI bound recorded with it. Why: the LMI optimum is unique in gamma but not in
    the controller (another BLAS kernel or solver release moves it, S3's by 20-40 %), so a
    recorded design is what makes generated code byte-reproducible across machines.

    Parameters
    ----------
    rho : road energy (m^2/s) of the peak bounds; default ``params.rho`` (an envelope design has
        its own, smaller rho).
    envelope : the guaranteed envelope recorded with a ``--design-envelope`` design.

    Raises
    ------
    VerificationError : the controller does not verify (message names scheme and mode, not a file:
        :func:`codegen.designs.load_design` adds the file).
    """
    if scheme not in SCHEMES:
        raise ConfigError("--scheme", scheme, "allowed one of " + ", ".join(SCHEMES))
    if mode not in MODES:
        raise ConfigError("--mode", mode, "allowed one of " + ", ".join(MODES))
    p = plant(params, scheme)
    rho = params.rho if rho is None else float(rho)
    ver = _verified(params, scheme, mode, p, controller, rho, float(gamma), float("nan"))
    supply = None
    if params.design.supply.enabled:  # the voltage bound is verified again like the others
        from .supply import check_supply
        supply = check_supply(params, p, controller, f"{scheme} {mode} supply-aware")
    return Design(params=params, scheme=scheme, mode=mode, rho=rho, gamma=float(gamma), controller=controller,
                  verification=ver, current_loop=design_current_loop(params),
                  solver=solver or {"name": "recorded", "source": source}, split_condition=float("nan"),
                  envelope=envelope,
                  notes=(MODE_GUARANTEES[mode], f"controller from {source}, verified again"), supply=supply)


@functools.lru_cache(maxsize=64)
def synthesize_cached(params: Params, scheme: str, mode: str | None = None,
                      design_envelope: bool = False) -> Design:
    """:func:`synthesize`, memoised on the (hashable, frozen) params: for tests, reports and benches.

    The returned Design shares its arrays with the cache: treat them as read-only.
    """
    return synthesize(params, scheme, mode, design_envelope=design_envelope)
