"""`gen-controller simulate`: run the two-layer closed loop (or a passive reference) on a road."""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import (ISO_CLASSES, RENDER_MODES, ROADS, SIM_SCHEMES, add_choice, add_json_argument,
                      add_supply_argument, with_supply)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="closed-loop simulation: metrics as a table or JSON, series as CSV")
    add_choice(p, "--scheme", SIM_SCHEMES, "one of %(choices)s (required; passive: open circuit, "
                                           "passive-short: shorted winding)", required=True)
    add_choice(p, "--mode", RENDER_MODES, "one of %(choices)s (default: design.mode, built in paper)")
    p.add_argument("--design-envelope", action="store_true",
                   help="rigorous mode: design for the largest guaranteed road energy")
    p.add_argument("--design", metavar="FILE", help="design file (synth --save) to simulate instead of the default")
    p.add_argument("--upper", default="discrete", choices=("discrete", "continuous"), metavar="UPPER",
                   help="upper controller, one of %(choices)s: sampled as the C runs, or the "
                        "continuous design (default: %(default)s)")
    add_choice(p, "--road", ROADS, "one of %(choices)s (default: %(default)s)", default="bump")
    add_choice(p, "--class", ISO_CLASSES, "ISO 8608 class, one of %(choices)s (default: road.iso_class, "
                                          "built in C)", dest="iso_class")
    p.add_argument("--speed", type=float, help="vehicle speed in km/h (default: bump/road speed)")
    p.add_argument("--duration", type=float, help="simulated time in s")
    p.add_argument("--seed", type=int, help="random-road seed (default: road.seed)")
    p.add_argument("--substeps", type=int, default=1,
                   help="plant steps per lower-loop sample (default: %(default)s, at most 1000); a run over the "
                        "memory budget (2 GiB, $GEN_CONTROLLER_MEMORY_BUDGET_MB) is refused before it starts")
    add_supply_argument(p)
    add_config_argument(p)
    add_json_argument(p)
    p.add_argument("--csv", metavar="FILE", help="write the time series to FILE (atomically); "
                                                 "'-': to stdout (then the metrics go to stderr)")
    p.add_argument("--csv-every", type=int, default=1, metavar="N",
                   help="write every N-th plant sample (default: %(default)s)")
    p.set_defaults(func=run)


MAX_SUBSTEPS = 1000  # plant steps per lower sample; beyond, the memory budget refuses any road anyway

CSV_COLUMNS = ("t_s", "stroke_m", "body_velocity_m_s", "tyre_deflection_m", "wheel_velocity_m_s",
               "current_a", "voltage_v", "i_ref_a", "road_velocity_m_s", "force_n", "body_acc_m_s2",
               "stroke_ratio", "tyre_load_ratio", "force_ratio", "p_mech_in_w", "p_copper_w",
               "p_terminal_w", "p_regen_w", "p_eq25_w")


def series_table(res, every: int = 1):
    """(n, len(CSV_COLUMNS)) array of the time series of a SimResult."""
    import numpy as np

    pw = res.powers
    cols = [res.t, *res.states.T, res.current, res.voltage, res.i_ref, res.road_velocity, res.force,
            res.body_acc, *res.z4.T, pw["mech_in"], pw["copper"], pw["terminal"], pw["regen"], pw["eq25"]]
    return np.column_stack(cols)[::every]


def csv_text(res, every: int = 1) -> str:
    """The time series as CSV text, one header line of :data:`CSV_COLUMNS`."""
    import io

    import numpy as np

    buf = io.StringIO()
    np.savetxt(buf, series_table(res, every), delimiter=",", fmt="%.10g", header=",".join(CSV_COLUMNS),
               comments="")
    return buf.getvalue()


def write_csv(path: str, res, every: int = 1) -> None:
    """Write the series to ``path`` atomically, or to stdout for ``path == "-"``."""
    if path == "-":
        import sys

        sys.stdout.write(csv_text(res, every))
        sys.stdout.flush()
        return
    from ..fsutil import atomic_write_text

    atomic_write_text(path, csv_text(res, every), "--csv")


# signals checked for divergence, the controller's output first (where a windup shows first)
_SIGNALS = (("i_ref_a", lambda r: r.i_ref), ("current_a", lambda r: r.current),
            ("voltage_v", lambda r: r.voltage), ("stroke_m", lambda r: r.states[:, 0]),
            ("body_velocity_m_s", lambda r: r.states[:, 1]), ("tyre_deflection_m", lambda r: r.states[:, 2]),
            ("wheel_velocity_m_s", lambda r: r.states[:, 3]))


def check_finite(res) -> None:
    """Raise a one-line :class:`~codegen.errors.UserError` naming the first signal that is not
    finite and the time it became so: a diverged run has no meaningful metrics."""
    import numpy as np

    from ..errors import UserError

    first = None  # (sample index, signal, value)
    for name, get in _SIGNALS:
        x = np.asarray(get(res), float)
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), name, float(x[bad[0]]))
    if first is not None:
        k, name, value = first
        raise UserError(f"the simulation diverged: {name} = {value} at t = {res.t[k]:.6g} s "
                        f"({res.label} on {res.road.name}); no metrics are reported")


def format_table(m: dict) -> str:
    from ..energy import METRIC_UNITS

    r = m.get("simulated_road")
    road = m["road"] + (f" (class {r['iso_class']} at {r['speed_kmh']:g} km/h, seed {r['seed']})" if r else "")
    lines = [f"scheme {m['scheme']}   road {road}   mode {m.get('mode') or '-'}"]
    for k, v in m.items():
        if k in ("scheme", "road", "mode", "simulated_road"):
            continue
        unit = METRIC_UNITS.get(k, "")
        if isinstance(v, float):
            lines.append(f"  {k:<28} {v:12.6g} {unit}")
        else:
            lines.append(f"  {k:<28} {str(v):>12} {unit}")
    return "\n".join(lines)


def _check_cheap_options(args: argparse.Namespace, prm) -> None:
    """The option checks that need no design: run size, seed, duration, the CSV path."""
    import math

    from ..budget import check_budget
    from ..errors import ConfigError
    from ..fsutil import check_output_file
    if not 1 <= args.substeps <= MAX_SUBSTEPS:
        raise ConfigError("--substeps", args.substeps, f"allowed an integer in [1, {MAX_SUBSTEPS}]")
    if args.seed is not None and not 0 <= args.seed <= 2**32 - 1:
        raise ConfigError("--seed", args.seed, f"allowed an integer in [0, {2**32 - 1}] (as road.seed)")
    for opt, val, unit in (("--duration", args.duration, "s"), ("--speed", args.speed, "km/h")):
        if val is not None and not (math.isfinite(val) and val > 0):
            raise ConfigError(opt, val, f"allowed a positive, finite number in {unit}")
    ts_upper = 1.0 / prm.sampling.rate_upper
    if args.duration is not None and math.isfinite(args.duration) and 0 < args.duration < ts_upper * (1 - 1e-9):
        raise ConfigError("--duration", args.duration, f"allowed >= one upper-loop sample ({ts_upper:g} s)")
    duration = args.duration if args.duration is not None else (
        prm.road.duration if args.road == "iso8608" else None)  # other roads: checked by the simulator
    if duration is not None and math.isfinite(duration) and duration > 0:
        rate = prm.sampling.rate_lower
        field = ("--substeps" if args.substeps > 1 else "--duration" if args.duration is not None
                 else "road.duration")
        check_budget(int(round(duration * rate)) * args.substeps, field,
                     args.substeps if args.substeps > 1 else duration, rate)
    if args.csv_every < 1:
        raise ConfigError("--csv-every", args.csv_every, "allowed an integer >= 1")
    if args.csv is not None and args.csv != "-":
        check_output_file(args.csv, "--csv")  # a new path or a regular file: never a device or symlink


def _simulated_road(road) -> dict:
    """``simulated_road`` of ``simulate --json`` on an ISO 8608 road (the road as built, its
    ``info``): the road every figure of the output is for, measured or predicted
    (docs/design-notes.md#json-roads)."""
    return {"iso_class": road.info["class"], "speed_kmh": road.info["speed_kmh"], "seed": road.info["seed"]}


def _predicted_voltage(prm, args: argparse.Namespace, road, design, mode: str) -> dict:
    """Predicted RMS voltage and saturation fraction of the simulated design on the simulated ISO
    road (closed-loop covariance, ideal current loop, Gaussian: docs/design-notes.md#supply-aware-design),
    beside the measured ones."""
    from ..designs import design_for
    from ..synthesis.supply import voltage_statistics
    d = design if design is not None else design_for(prm, args.scheme, mode, args.design_envelope)
    r = _simulated_road(road)
    st = voltage_statistics(prm, d.plant, d.controller, r["iso_class"], r["speed_kmh"])
    # the road is simulated_road's (beside it in the output): the figures without their road keys
    return {"supply_aware": d.supply is not None,
            **{k: v for k, v in st.as_dict().items() if k not in ("iso_class", "speed_kmh")}}


def run(args: argparse.Namespace) -> int:
    import sys

    from .. import params as P
    from .. import road as R
    from ..errors import ConfigError
    from .output import Run

    run = Run("simulate", args.json)
    prm = with_supply(P.load(args.config), args)
    _check_cheap_options(args, prm)  # before the seconds of importing scipy and the solver
    from ..progress import bar as progress_bar
    from ..simulate import SCHEME_CHOICES, metrics
    from ..simulate import run as sim_run
    from ..synthesis.design import MODES
    if args.scheme not in SCHEME_CHOICES:
        raise ConfigError("--scheme", args.scheme, "allowed one of " + ", ".join(SCHEME_CHOICES))
    modes = [m for m in MODES if m != "printed"]  # printed is infeasible by construction
    if args.mode is not None and args.mode not in modes:
        raise ConfigError("--mode", args.mode, "allowed one of " + ", ".join(modes))
    passive = args.scheme.startswith("passive")
    # options that would be silently ignored are refused instead
    if passive and (args.mode is not None or args.design_envelope):
        raise ConfigError("--mode" if args.mode is not None else "--design-envelope",
                          args.mode if args.mode is not None else True,
                          f"not allowed with --scheme {args.scheme} (no controller is designed)")
    design = None
    if args.design is not None:  # the file fixes scheme and mode
        from ..designs import load_design
        if passive or args.mode is not None or args.design_envelope:
            raise ConfigError("--design", args.design, "not allowed with a passive --scheme, --mode or --design-envelope")
        design = load_design(args.design, prm)
        if design.scheme != args.scheme:
            raise ConfigError("--scheme", args.scheme, f"the --design file is for {design.scheme}")
    if args.road != "iso8608":
        for opt, val in (("--class", args.iso_class), ("--seed", args.seed)):
            if val is not None:
                raise ConfigError(opt, val, "allowed only with --road iso8608")
    if args.upper not in ("discrete", "continuous"):
        raise ConfigError("--upper", args.upper, "allowed discrete or continuous")
    if args.iso_class is not None:
        R.iso_gd0(args.iso_class)
    road = R.from_params(prm, args.road, iso_class=args.iso_class, speed_kmh=args.speed,
                         duration=args.duration, seed=args.seed)
    mode = None if passive else (design.mode if design else (args.mode or prm.design.mode))
    with run.phase("simulation", show=False):  # the simulation draws its own progress bar
        res = sim_run(prm, args.scheme, road, mode or "paper", upper=args.upper, design=design,
                      design_envelope=args.design_envelope, substeps=args.substeps,
                      progress=progress_bar(f"{args.scheme} {road.name}"))
    check_finite(res)
    with run.phase("metrics"):
        m = metrics(res, prm)
    m = {"scheme": m.pop("scheme"), "road": m.pop("road"), "mode": mode,
         **({"simulated_road": _simulated_road(road)} if args.road == "iso8608" else {}), **m,
         # the upper controller's state (anti-windup: docs/design-notes.md#upper-anti-windup);
         # None where no discrete controller state exists (passive, --upper continuous)
         "max_abs_controller_state": res.max_abs_controller_state,
         "controller_state_bound": res.controller_state_bound}
    if not passive and args.road == "iso8608":  # beside the measured fraction: the linear prediction
        m.update(_predicted_voltage(prm, args, road, design, mode))
    if args.csv:
        with run.phase("csv"):
            write_csv(args.csv, res, args.csv_every)
        if args.csv != "-":
            run.wrote(args.csv)
    # with the CSV on stdout, the metrics (table or JSON) go to stderr
    run.finish(m, format_table(m), stream=sys.stderr if args.csv == "-" else None)
    return 0
