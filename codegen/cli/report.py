"""`gen-controller report`: reproduce the paper's simulations and power table, with figures."""

from __future__ import annotations

import argparse

from . import add_config_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="paper-reproduction report: report.md, PNG figures, metrics.json")
    add_config_argument(p)
    p.add_argument("--design", metavar="FILE", action="append", default=[],
                   help="design file (synth --save) replacing the default design of its scheme and mode "
                        "(repeatable, one per scheme and mode)")
    p.add_argument("--out", default="report", metavar="DIR", help="output directory (default ./report)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from .. import params as P
    from ..report import write_report

    from ..designs import load_design
    prm = P.load(args.config)
    designs = [load_design(f, prm) for f in args.design]
    files = write_report(prm, args.out, designs=designs)
    if sys.stderr.isatty():  # quiet unless on a terminal
        print(f"wrote {len(files)} files to {args.out}/ (report.md, "
              f"{sum(1 for f in files if f.endswith('.png'))} figures, metrics.json)", file=sys.stderr)
    return 0
