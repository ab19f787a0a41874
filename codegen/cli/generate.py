"""`gen-controller generate` (also `gen-controller` without arguments): write the default designs.

S1, S2 and S3 on the built-in (paper) parameters, paper mode, float, one folder each under ``--out``
(default ./generated). Each folder is replaced atomically.

A folder whose manifest records a design for the same inputs is regenerated from that recorded
controller (verified again), not from a fresh synthesis: the LMI optimum's gamma is unique, its
controller is not (another BLAS kernel or solver release moves it), and the recorded design is what
makes the output byte-reproducible on any machine. ``--resynthesize`` solves the LMIs afresh.
"""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import add_json_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="write S1, S2, S3 (paper mode, float) to ./generated (the default)")
    p.add_argument("--out", default="generated", metavar="DIR", help="output folder (default ./generated)")
    p.add_argument("--resynthesize", action="store_true",
                   help="solve the LMIs afresh instead of using the designs recorded in --out")
    add_config_argument(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .. import params as P
    from ..emit import default_emissions
    from ..emit import DEFAULT_SCHEMES
    from ..fsutil import check_output_dir
    from .emit import emission_result
    from .output import Run

    run = Run("generate", getattr(args, "json", False))
    out = Path(args.out)
    for scheme in DEFAULT_SCHEMES:
        check_output_dir(out / scheme, "--out")
    params = P.load(args.config)
    recorded = None if getattr(args, "resynthesize", False) else out
    with run.phase("build", "S1-S3: designs, discretization, verification and rendering"):
        emissions = default_emissions(params, recorded=recorded)  # everything is verified before writing

    from ..emit import warnings
    lines, results = [], {}
    for scheme, em in emissions.items():
        with run.phase("write"):
            em.write(out / scheme, "--out")
        run.wrote_tree(out / scheme, em.files)
        for warn in warnings(em.manifest):
            run.warn(f"{scheme}: {warn}")
        v = em.discrete.verification
        src = "recorded design" if em.discrete.design.solver.get("name") == "recorded" else "synthesized"
        lines.append(f"{out / scheme}: {em.prefix} ({em.precision}, {src}), {len(em.files)} files, sampled max |z| "
                     f"{v.max_abs_pole:.6f}, H-inf {v.hinf_norm:.5g} (continuous {v.hinf_norm_continuous:.5g})")
        results[scheme] = emission_result(em)
    run.finish({"out": str(out), "emissions": results}, "\n".join(lines))
    return 0
