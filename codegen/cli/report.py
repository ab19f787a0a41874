"""`gen-controller report`: reproduce the paper's simulations and power table, with figures."""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import (add_cluster_arguments, add_json_argument, add_supply_argument, check_cluster_arguments,
                      with_supply)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="paper-reproduction report: report.md, PNG figures, metrics.json")
    add_config_argument(p)
    p.add_argument("--design", metavar="FILE", action="append",
                   help="design file (synth --save) replacing the default design of its scheme and mode "
                        "(repeatable, one per scheme and mode)")
    add_supply_argument(p)
    add_cluster_arguments(p, "the designs and simulations of the comfort-energy front")
    p.add_argument("--out", default="report", metavar="DIR", help="output directory (default ./report)")
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from .. import params as P
    from ..budget import check_budget
    from ..fsutil import check_output_dir
    from .output import Run

    run = Run("report", args.json)
    prm = with_supply(P.load(args.config), args)
    check_cluster_arguments(args)
    rate = prm.sampling.rate_lower  # the longest run of the report is the random road
    check_budget(int(round(prm.road.duration * rate)), "road.duration", prm.road.duration, rate)
    check_output_dir(args.out, "--out", kind="report")  # all before the heavy imports
    from ..designs import load_design
    from ..report import write_report
    with run.phase("load", "design files, verified again"):
        designs = [load_design(f, prm) for f in args.design or []]
    with run.phase("report", show=False):  # each simulation draws its own progress bar
        files = write_report(prm, args.out, designs=designs, workers=args.workers,
                             scheduler=args.scheduler)
    run.wrote_tree(args.out, files)
    if sys.stderr.isatty() and not args.json:  # quiet unless on a terminal
        print(f"wrote {len(files)} files to {args.out}/ (report.md, "
              f"{sum(1 for f in files if f.endswith('.png'))} figures, metrics.json)", file=sys.stderr)
    run.finish({"out": str(args.out), "params_sha256": prm.digest(),
                "figures": sorted(f for f in files if f.endswith(".png")),
                "metrics": json.loads(files["metrics.json"])})
    return 0
