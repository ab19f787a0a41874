"""`gen-controller check`: is generated/ what the current code makes of the built-in default?

Two questions, both must hold:

1. rendering: the packaged designs (``codegen/data/designs``), verified again, render every file
   of the folder byte for byte (templates, discretization and emission unchanged, nothing missing,
   nothing extra);
2. synthesis: a fresh LMI solution for each scheme reaches the packaged gamma (relative 1e-5) and
   its verified closed-loop H-infinity norm agrees with the packaged design's (relative 1e-4).
   The controllers themselves are not compared: the optimum is unique in gamma, not in the
   controller (another BLAS kernel or solver release moves it).

Exit 0 if both hold, 1 (with a one-line summary) if not; 2 if ``--dir`` is not a folder. With
``--json`` the result is one object ``{"status": "up-to-date" | "stale", "differences": [...],
"stale_files": [...], ...}`` (also when stale, still exit 1).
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
    from ..designs import DEFAULT_SCHEMES, packaged_designs
    from ..emit import default_emissions, diff_tree, tree_files
    from ..errors import ConfigError
    from ..synthesis import synthesize_cached
    from .output import Run

    run = Run("check", args.json)
    import os
    if not os.path.isdir(args.dir):  # os.path, not Path: False (not OSError) for a name too long
        raise ConfigError("--dir", args.dir, "no such folder (a folder written by `gen-controller`)"
                          if not os.path.lexists(args.dir) else "must be a folder written by `gen-controller`")
    params = P.load(args.config)
    packaged = packaged_designs(params)  # refuses (one line) parameters the packaged designs are not for
    with run.phase("render", f"rendering the packaged designs against {args.dir}"):
        emissions = default_emissions(params)
        diffs = diff_tree(args.dir, tree_files(emissions))
    files = [d.split(" ", 1)[1] for d in diffs if d.split(" ", 1)[0] in ("changed", "missing", "extra")]
    synthesis = {}
    for s in DEFAULT_SCHEMES:
        rec = packaged[s]
        with run.phase("synthesis", f"{s}: fresh synthesis against the packaged gamma"):
            fresh = synthesize_cached(params, s, "paper")
        dg = abs(fresh.gamma - rec.gamma) / rec.gamma
        dn = abs(fresh.verification.hinf_norm - rec.verification.hinf_norm) / rec.verification.hinf_norm
        synthesis[s] = {"gamma_packaged": rec.gamma, "gamma_fresh": fresh.gamma, "gamma_rel_diff": dg,
                        "hinf_packaged": rec.verification.hinf_norm,
                        "hinf_fresh": fresh.verification.hinf_norm, "hinf_rel_diff": dn}
        if dg > GAMMA_RTOL or dn > NORM_RTOL:
            diffs.append(f"{s}: a fresh synthesis gives gamma {fresh.gamma:.7g} (packaged {rec.gamma:.7g}), "
                         f"verified H-inf {fresh.verification.hinf_norm:.7g} (packaged "
                         f"{rec.verification.hinf_norm:.7g}); save a new design with `gen-controller synth "
                         f"--scheme {s} --mode paper --save codegen/data/designs/{s}.json`")
    result = {"dir": str(args.dir), "status": "stale" if diffs else "up-to-date", "differences": diffs,
              "stale_files": files, "synthesis": synthesis,
              "tolerances": {"gamma_rtol": GAMMA_RTOL, "hinf_rtol": NORM_RTOL}}
    if diffs:
        more = f" (+{len(diffs) - 3} more)" if len(diffs) > 3 else ""
        print(f"gen-controller check: {args.dir} is stale: {len(diffs)} difference(s): "
              f"{'; '.join(diffs[:3])}{more}; run `gen-controller` to regenerate", file=sys.stderr)
        run.finish(result)
        return 1
    run.finish(result, f"{args.dir}: up to date (the packaged designs render it byte for byte; a fresh "
                       f"synthesis reaches the packaged gamma)")
    return 0
