"""`gen-controller simulate`: run the two-layer closed loop (or a passive reference) on a road."""

from __future__ import annotations

import argparse
import json
import sys

from . import add_config_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="closed-loop simulation: metrics as a table or JSON, series as CSV")
    p.add_argument("--scheme", required=True, help="S1, S2, S3, passive (open circuit) or passive-short")
    p.add_argument("--mode", help="paper | rigorous | hinf (default: design.mode)")
    p.add_argument("--design-envelope", action="store_true",
                   help="rigorous mode: design for the largest guaranteed road energy")
    p.add_argument("--design", metavar="FILE", help="design file (synth --save) to simulate instead of the default")
    p.add_argument("--upper", default="discrete", help="discrete (sampled, as the C runs; default) or continuous")
    p.add_argument("--road", default="bump", help="bump (default), iso8608, step or sweep")
    p.add_argument("--class", dest="iso_class", help="ISO 8608 class A-H (default: road.iso_class)")
    p.add_argument("--speed", type=float, help="vehicle speed in km/h (default: bump/road speed)")
    p.add_argument("--duration", type=float, help="simulated time in s")
    p.add_argument("--seed", type=int, help="random-road seed (default: road.seed)")
    p.add_argument("--substeps", type=int, default=1, help="plant steps per lower-loop sample (default 1)")
    add_config_argument(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--csv", metavar="FILE", help="write the time series to FILE (atomically)")
    p.add_argument("--csv-every", type=int, default=1, metavar="N", help="write every N-th plant sample")
    p.set_defaults(func=run)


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


def write_csv(path: str, res, every: int = 1) -> None:
    import io

    import numpy as np

    from ..fsutil import atomic_write_text

    buf = io.StringIO()
    np.savetxt(buf, series_table(res, every), delimiter=",", fmt="%.10g", header=",".join(CSV_COLUMNS),
               comments="")
    atomic_write_text(path, buf.getvalue())


def format_table(m: dict) -> str:
    from ..energy import METRIC_UNITS

    lines = [f"scheme {m['scheme']}   road {m['road']}   mode {m.get('mode') or '-'}"]
    for k, v in m.items():
        if k in ("scheme", "road", "mode"):
            continue
        unit = METRIC_UNITS.get(k, "")
        if isinstance(v, float):
            lines.append(f"  {k:<28} {v:12.6g} {unit}")
        else:
            lines.append(f"  {k:<28} {str(v):>12} {unit}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from .. import params as P
    from .. import road as R
    from ..errors import ConfigError
    from ..simulate import SCHEME_CHOICES, metrics, progress_bar
    from ..simulate import run as sim_run
    from ..synthesis.design import MODES

    prm = P.load(args.config)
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
    if args.csv_every < 1:
        raise ConfigError("--csv-every", args.csv_every, "allowed an integer >= 1")
    if args.substeps < 1:
        raise ConfigError("--substeps", args.substeps, "allowed an integer >= 1")
    if args.csv:
        from pathlib import Path

        from ..fsutil import check_writable_dir
        if Path(args.csv).is_dir():
            raise ConfigError("--csv", args.csv, "must be a file path, not a directory")
        check_writable_dir(Path(args.csv).resolve().parent, "--csv")
    road = R.from_params(prm, args.road, iso_class=args.iso_class, speed_kmh=args.speed,
                         duration=args.duration, seed=args.seed)
    mode = None if passive else (design.mode if design else (args.mode or prm.design.mode))
    res = sim_run(prm, args.scheme, road, mode or "paper", upper=args.upper, design=design,
                  design_envelope=args.design_envelope, substeps=args.substeps,
                  progress=progress_bar(f"{args.scheme} {road.name}"))
    m = metrics(res, prm)
    m = {"scheme": m.pop("scheme"), "road": m.pop("road"), "mode": mode, **m}
    if args.csv:
        write_csv(args.csv, res, args.csv_every)
    if args.json:
        json.dump(m, sys.stdout, indent=2)
        print()
    else:
        print(format_table(m))
    return 0
