"""`gen-controller generate` (also `gen-controller` without arguments): write the default designs.

S1, S2 and S3 on the built-in (paper) parameters, paper mode, float, one folder each under ``--out``
(default ./generated). The whole ``--out`` tree (S1, S2, S3 and its ownership stamp) is replaced in one
atomic exchange: a reader, or a run stopped at any instant (even by SIGKILL), sees either the complete
old tree or the complete new one, never S1 from one config and S2/S3 from another.

The controllers are the designs shipped in the package (``codegen/data/designs``) whenever the
synthesis inputs are the built-in ones, a fresh synthesis otherwise (:func:`codegen.designs.design_for`):
the LMI optimum's gamma is unique, its controller is not (another BLAS kernel or solver release
moves it), and a fixed design is what makes the output byte-reproducible on any machine. The
output folder is never read. ``--resynthesize`` renders a fresh synthesis instead of the packaged
designs (to see what this machine's solver makes; it changes nothing later commands use).
"""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import add_json_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generate", help="write S1, S2, S3 (paper mode, float) to ./generated (the default)")
    p.add_argument("--out", default="generated", metavar="DIR", help="output folder (default ./generated)")
    p.add_argument("--resynthesize", action="store_true",
                   help="render a fresh LMI synthesis instead of the packaged designs (output only: "
                        "later commands still use the packaged designs)")
    add_config_argument(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .. import params as P
    from ..fsutil import STAMP, atomic_write_tree, check_output_dir
    from .output import Run

    run = Run("generate", getattr(args, "json", False))
    out = Path(args.out)
    check_output_dir(out, "--out", kind="generate")  # before the (slower) designs and heavy imports
    params = P.load(args.config)
    from ..emit import default_emissions, tree_files, warnings
    from .emit import emission_result
    with run.phase("build", "S1-S3: designs, discretization, verification and rendering"):
        # everything is designed and verified before anything is written
        emissions = default_emissions(params, resynthesize=bool(getattr(args, "resynthesize", False)))
    lines, results = [], {}
    with run.phase("write"):
        atomic_write_tree(out, tree_files(emissions), "--out", kind="generate")  # S1-S3 in one step
    run.wrote(out / STAMP)
    for scheme, em in emissions.items():
        run.wrote_tree(out / scheme, em.files)
        for warn in warnings(em.manifest):
            run.warn(f"{scheme}: {warn}")
        v = em.discrete.verification
        src = "packaged design" if "design_file" in em.discrete.design.solver else "synthesized"
        lines.append(f"{out / scheme}: {em.prefix} ({em.precision}, {src}), {len(em.files)} files, sampled max |z| "
                     f"{v.max_abs_pole:.6f}, H-inf {v.hinf_norm:.5g} (continuous {v.hinf_norm_continuous:.5g})")
        results[scheme] = emission_result(em)
    run.finish({"out": str(out), "emissions": results}, "\n".join(lines))
    return 0
