"""`gen-controller check`: regenerate the default designs in memory and compare with generated/.

Exit 0 if every file is byte-identical, 1 (with a one-line summary) if anything differs.
"""

from __future__ import annotations

import argparse
import sys

from . import add_config_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="exit 1 if generated/ differs from a fresh generation")
    p.add_argument("--dir", default="generated", metavar="DIR", help="folder to check (default ./generated)")
    add_config_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import params as P
    from ..emit import default_emissions, diff_tree, tree_files

    diffs = diff_tree(args.dir, tree_files(default_emissions(P.load(args.config))))
    if diffs:
        more = f" (+{len(diffs) - 3} more)" if len(diffs) > 3 else ""
        print(f"gen-controller check: {args.dir} is stale: {len(diffs)} difference(s): "
              f"{'; '.join(diffs[:3])}{more}; run `gen-controller` to regenerate", file=sys.stderr)
        return 1
    print(f"{args.dir}: up to date")
    return 0
