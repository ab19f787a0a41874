"""`gen-controller report`: reproduce the paper's simulations and power table, with figures."""

from __future__ import annotations

import argparse

from . import add_config_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="paper-reproduction report: report.md, PNG figures, metrics.json")
    add_config_argument(p)
    p.add_argument("--out", default="report", metavar="DIR", help="output directory (default ./report)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from .. import params as P
    from ..budget import check_budget
    from ..fsutil import check_output_dir

    prm = P.load(args.config)
    rate = prm.sampling.rate_lower  # the longest run of the report is the random road
    check_budget(int(round(prm.road.duration * rate)), "road.duration", prm.road.duration, rate)
    check_output_dir(args.out, "--out", kind="report")  # all before the heavy imports
    from ..report import write_report
    files = write_report(prm, args.out)
    if sys.stderr.isatty():  # quiet unless on a terminal
        print(f"wrote {len(files)} files to {args.out}/ (report.md, "
              f"{sum(1 for f in files if f.endswith('.png'))} figures, metrics.json)", file=sys.stderr)
    return 0
