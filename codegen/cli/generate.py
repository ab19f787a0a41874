"""`gen-controller generate` (also `gen-controller` without arguments): write the default designs.

S1, S2 and S3 on the built-in (paper) parameters, paper mode, float, one folder each under ``--out``
(default ./generated). The whole ``--out`` tree (S1, S2, S3 and its ownership stamp) is replaced in one
atomic exchange: a reader, or a run stopped at any instant (even by SIGKILL), sees either the complete
old tree or the complete new one, never S1 from one config and S2/S3 from another.

A folder whose manifest records a design for the same inputs is regenerated from that recorded
controller (verified again), not from a fresh synthesis: the LMI optimum's gamma is unique, its
controller is not (another BLAS kernel or solver release moves it), and the recorded design is what
makes the output byte-reproducible on any machine. ``--resynthesize`` solves the LMIs afresh.
"""

from __future__ import annotations

import argparse

from . import add_config_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="write S1, S2, S3 (paper mode, float) to ./generated (the default)")
    p.add_argument("--out", default="generated", metavar="DIR", help="output folder (default ./generated)")
    p.add_argument("--resynthesize", action="store_true",
                   help="solve the LMIs afresh instead of using the designs recorded in --out")
    add_config_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .. import params as P
    from ..fsutil import atomic_write_tree, check_output_dir

    out = Path(args.out)
    check_output_dir(out, "--out", kind="generate")  # before the (slower) designs
    params = P.load(args.config)
    from ..emit import default_emissions, tree_files
    recorded = None if getattr(args, "resynthesize", False) else out
    emissions = default_emissions(params, recorded=recorded)  # everything is verified before writing
    import sys

    from ..emit import warnings
    atomic_write_tree(out, tree_files(emissions), "--out", kind="generate")  # S1-S3 in one step
    for scheme, em in emissions.items():
        for warn in warnings(em.manifest):
            print(f"gen-controller: warning: {scheme}: {warn}", file=sys.stderr)
        v = em.discrete.verification
        src = "recorded design" if em.discrete.design.solver.get("name") == "recorded" else "synthesized"
        print(f"{out / scheme}: {em.prefix} ({em.precision}, {src}), {len(em.files)} files, sampled max |z| "
              f"{v.max_abs_pole:.6f}, H-inf {v.hinf_norm:.5g} (continuous {v.hinf_norm_continuous:.5g})")
    return 0
