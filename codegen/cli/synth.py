"""`gen-controller synth`: design and verify the upper controller (and the current loop)."""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import (MODES, SCHEMES, SOLVER_HELP, SOLVERS, add_choice, add_json_argument, add_supply_argument,
                      with_supply)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="LMI synthesis of the upper controller, verified a posteriori")
    add_choice(p, "--scheme", SCHEMES, "one of %(choices)s (required)", required=True)
    add_choice(p, "--mode", MODES, "one of %(choices)s (default: design.mode, built in paper)")
    add_choice(p, "--solver", SOLVERS, SOLVER_HELP)
    p.add_argument("--design-envelope", action="store_true",
                   help="rigorous mode: design for envelope_margin x the largest guaranteed rho")
    p.add_argument("--robust", action="store_true",
                   help="design against the vertices of the [robust] parameter box (multi-model LMIs, "
                        "common-Lyapunov certificate over the box)")
    add_supply_argument(p)
    add_config_argument(p)
    add_json_argument(p)
    p.add_argument("--save", metavar="FILE", help="write the verified design as a design file (JSON, "
                   "codegen/data/design.schema.json) for --design FILE of emit, simulate, report, can-demo")
    p.set_defaults(func=run)


def _summary(d) -> str:
    v = d.verification
    lines = [f"scheme {d.scheme}   mode {d.mode}",
             f"  guarantee          {d.guarantee}",
             f"  rho                {d.rho:.6g} m^2/s (bump energy {d.params.rho_bump:.6g})",
             f"  gamma (LMI)        {d.gamma:.6g}",
             f"  H-inf verified     {v.hinf_norm:.6g} at {v.hinf_frequency:.4g} rad/s",
             "  peak bounds at rho " + "  ".join(f"{n}={b:.4f}" for n, b in
                                                 zip(("stroke", "tyre_load", "force"), v.peak_bounds)),
             f"  closed loop        stable={v.stable}, max |pole| {abs(v.closed_loop_poles).max():.1f} rad/s,"
             f" slowest decay {-v.closed_loop_poles.real.max():.3g} 1/s",
             f"  controller poles   max |p| {abs(v.controller_poles).max():.1f} rad/s, "
             f"max Re {v.controller_poles.real.max():.3g}",
             f"  cond(I - XY)       {d.split_condition:.3g}",
             f"  solver             {d.solver['name']} {d.solver['status']} "
             f"{d.solver['solve_time_s'] * 1e3:.0f} ms, max LMI residual {d.solver['max_lmi_residual']:.2e}",
             f"  current loop       K = [{d.current_loop.K[0]:.4g} V/A, {d.current_loop.K[1]:.4g} V/(A s)],"
             f" poles {', '.join(f'{p:.4g}' for p in d.current_loop.poles)}"]
    if d.envelope is not None:
        e = d.envelope
        lines.append(f"  envelope           rho_max {e.rho_max:.4g} m^2/s, bump <= {e.bump_height_max_m:.4f} m")
    j = d.to_json()
    order = j["controller_order"]
    lines.append("  controller order   " + (f"{order['before']} -> {order['after']} (balanced truncation)"
                                           if isinstance(order, dict) else f"{order}"))
    lines += _road_lines(j)
    for n in d.notes[1:]:
        lines.append(f"  note               {n}")
    return "\n".join(lines)


LOOP_NAMES = {"ideal_loop": "ideal current loop", "current_loop": "PI current loop"}


def _road(r: dict) -> str:
    return f"class {r['iso_class']} at {r['speed_kmh']:g} km/h"


def _road_lines(j: dict) -> list[str]:
    """The predictions of ``synth --json``, each line naming its road (docs/design-notes.md#json-roads):
    the mode's design road, then the supply road where it is another road."""
    lines = []
    if "design_road" in j:
        r, loop = j["design_road"], LOOP_NAMES.get(j.get("design_model"), j.get("design_model"))
        figs = []
        if "rms_body_acc_wk_predicted" in j:
            figs += [f"W_k RMS {j['rms_body_acc_wk_predicted']:.4g} m/s^2",
                     f"recovered power {j['avg_power_regen_w_predicted']:.4g} W"]
        figs.append(f"RMS voltage {j['rms_voltage_predicted_v']:.3g} V, saturated "
                    f"{100 * j['voltage_saturation_fraction_predicted']:.2f} % of the time")
        src = "[road]" if j.get("mode") == "comfort" else "design.supply"
        lines.append(f"  design road        {_road(r)} ({src}; {loop}, Gaussian): " + ", ".join(figs))
    s, r = j.get("supply_road"), j.get("design_road") or {}
    if s is not None and (s["iso_class"], s["speed_kmh"]) != (r.get("iso_class"), r.get("speed_kmh")):
        lines.append(f"  supply road        {_road(s)} (design.supply; {LOOP_NAMES[s['prediction_model']]}, "
                     f"Gaussian): RMS voltage {s['rms_voltage_predicted_v']:.3g} V, saturated "
                     f"{100 * s['voltage_saturation_fraction_predicted']:.2f} % of the time")
    if s is not None and "rms_voltage_bound_v" in s:
        lines.append(f"  supply-aware       RMS voltage <= {s['rms_voltage_bound_v']:.4g} V and RMS force <= "
                     f"{s['rms_force_bound_n']:.4g} N on {_road(s)}")
    return lines


def run(args: argparse.Namespace) -> int:
    from .. import params as P
    from ..errors import ConfigError, InfeasibleDesign
    from ..plant import SCHEMES
    from ..synthesis.design import MODES

    from .output import Run

    run = Run("synth", args.json)
    with run.phase("load"):
        prm = with_supply(P.load(args.config), args)  # validate everything before the (slow) solver import
        if args.solver is not None:
            prm = P.override(prm, "design", solver=args.solver)
        if args.scheme not in SCHEMES:
            raise ConfigError("--scheme", args.scheme, "allowed one of " + ", ".join(SCHEMES))
        if args.mode is not None and args.mode not in MODES:
            raise ConfigError("--mode", args.mode, "allowed one of " + ", ".join(MODES))
        from ..synthesis import synthesize

    if args.save is not None:  # refuse an unusable path before the (slow) solver runs
        from ..fsutil import check_output_file
        check_output_file(args.save, "--save")  # a new path or a regular file; not a device or symlink
    try:
        with run.phase("synthesis", f"{args.scheme} {args.mode or prm.design.mode}: LMIs and verification"):
            if args.robust:
                if prm.design.supply.enabled:
                    raise ConfigError("--robust", True, "not allowed with the supply-aware design")
                if args.design_envelope:
                    raise ConfigError("--robust", True, "not allowed with --design-envelope")
                from ..synthesis.multimodel import synthesize_robust
                d = synthesize_robust(prm, args.scheme, args.mode)
            else:
                d = synthesize(prm, args.scheme, args.mode, design_envelope=args.design_envelope)
    except InfeasibleDesign as err:
        if args.json and isinstance(err.result, dict):
            run.finish(err.result)  # what the solver found, then the one-line error
        else:
            run.close()
        raise
    if args.save:
        from ..designs import save_design
        with run.phase("save"):
            save_design(d, args.save, "--save")
        run.wrote(args.save)
    run.finish(d.to_json(), _summary(d))
    return 0
