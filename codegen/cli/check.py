"""`gen-controller check`: is generated/ what the current code makes of the built-in default?

Two questions, both must hold:

1. rendering: the designs recorded in the folder's manifests, verified again, regenerate every
   file byte for byte (templates, discretization and emission unchanged);
2. synthesis: a fresh LMI solution for each scheme reaches the recorded gamma (relative 1e-5) and
   its verified closed-loop H-infinity norm agrees with the recorded design's (relative 1e-4).
   The controllers themselves are not compared: the optimum is unique in gamma, not in the
   controller (another BLAS kernel or solver release moves it).

Exit 0 if both hold, 1 (with a one-line summary) if not. With ``--json`` the result is one object
``{"status": "up-to-date" | "stale", "differences": [...], "stale_files": [...], ...}`` (also
when stale, still exit 1).
"""

from __future__ import annotations

import argparse
import sys

from . import add_config_argument
from .options import add_json_argument

GAMMA_RTOL = 1e-5
NORM_RTOL = 1e-4


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="exit 1 if generated/ differs from what the code generates")
    p.add_argument("--dir", default="generated", metavar="DIR", help="folder to check (default ./generated)")
    add_config_argument(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import params as P
    from ..emit import DEFAULT_SCHEMES, default_emissions, diff_tree, tree_files
    from ..synthesis import synthesize_cached
    from .output import Run

    run = Run("check", args.json)
    params = P.load(args.config)
    with run.phase("render", f"re-rendering the designs recorded in {args.dir}"):
        emissions = default_emissions(params, recorded=args.dir)
        diffs = diff_tree(args.dir, tree_files(emissions))
    files = [d.split(" ", 1)[1] for d in diffs if d.split(" ", 1)[0] in ("changed", "missing", "extra")]
    missing = [s for s in DEFAULT_SCHEMES if emissions[s].discrete.design.solver.get("name") != "recorded"]
    if missing:
        diffs = [f"no valid recorded design for {s}" for s in missing] + diffs
    synthesis = {}
    for s in DEFAULT_SCHEMES:
        rec = emissions[s].discrete.design
        with run.phase("synthesis", f"{s}: fresh synthesis against the recorded gamma"):
            fresh = synthesize_cached(params, s, "paper")
        dg = abs(fresh.gamma - rec.gamma) / rec.gamma
        dn = abs(fresh.verification.hinf_norm - rec.verification.hinf_norm) / rec.verification.hinf_norm
        synthesis[s] = {"gamma_recorded": rec.gamma, "gamma_fresh": fresh.gamma, "gamma_rel_diff": dg,
                        "hinf_recorded": rec.verification.hinf_norm,
                        "hinf_fresh": fresh.verification.hinf_norm, "hinf_rel_diff": dn}
        if dg > GAMMA_RTOL or dn > NORM_RTOL:
            diffs.append(f"{s}: a fresh synthesis gives gamma {fresh.gamma:.7g} (recorded {rec.gamma:.7g}), "
                         f"verified H-inf {fresh.verification.hinf_norm:.7g} (recorded "
                         f"{rec.verification.hinf_norm:.7g}); run `gen-controller --resynthesize`")
    result = {"dir": str(args.dir), "status": "stale" if diffs else "up-to-date", "differences": diffs,
              "stale_files": files, "synthesis": synthesis,
              "tolerances": {"gamma_rtol": GAMMA_RTOL, "hinf_rtol": NORM_RTOL}}
    if diffs:
        more = f" (+{len(diffs) - 3} more)" if len(diffs) > 3 else ""
        print(f"gen-controller check: {args.dir} is stale: {len(diffs)} difference(s): "
              f"{'; '.join(diffs[:3])}{more}; run `gen-controller` to regenerate", file=sys.stderr)
        run.finish(result)
        return 1
    run.finish(result, f"{args.dir}: up to date (recorded designs re-render byte for byte; a fresh "
                       f"synthesis reaches the recorded gamma)")
    return 0
