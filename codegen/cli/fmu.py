"""`gen-controller fmu`: an FMI 2.0 or 3.0 Co-Simulation FMU of one scheme's two-layer controller."""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import PRECISIONS, SCHEMES, add_choice, add_json_argument

FMI_VERSIONS = ("2", "3")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fmu", help="FMI 2.0 or 3.0 Co-Simulation FMU of the two-layer controller (linux64 "
                                   "binary built with gcc, sources inside)")
    add_choice(p, "--scheme", SCHEMES, "one of %(choices)s (required unless --design gives it)")
    add_choice(p, "--precision", PRECISIONS, "arithmetic of the C inside, one of %(choices)s "
                                             "(default: %(default)s)", default="float")
    add_choice(p, "--fmi-version", FMI_VERSIONS, "FMI standard of the FMU, one of %(choices)s (default: "
                                                 "%(default)s; 3 = FMI 3.0, binary in x86_64-linux)", default="2")
    p.add_argument("--design", metavar="FILE",
                   help="design file (`gen-controller synth --save FILE`) instead of the default design")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder (replaced atomically): <model>.fmu and manifest.json")
    add_config_argument(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import params as P
    from ..emit import build
    from ..errors import ConfigError
    from ..fmu import build_fmu
    from ..fsutil import check_output_dir
    from .output import Run

    run = Run("fmu", args.json)
    check_output_dir(args.out, "--out")  # fail before the (slower) design and build
    prm = P.load(args.config)
    design = None
    if args.design is not None:
        from ..designs import load_design
        with run.phase("load", f"{args.design}: design file, verified again"):
            design = load_design(args.design, prm)
        if args.scheme is not None and args.scheme != design.scheme:
            raise ConfigError("--scheme", args.scheme, f"the --design file is for {design.scheme}")
    scheme = args.scheme or (design.scheme if design is not None else None)
    if scheme is None:
        raise ConfigError("--scheme", None, "required (S1, S2 or S3) unless --design FILE gives it")
    with run.phase("emit", f"{scheme}: design, discretization, verification and rendering"):
        em = build(prm, scheme, precision=args.precision, design=design)
    with run.phase("build", f"{scheme}: FMI wrapper, gcc, modelDescription.xml, zip"):
        fmu = build_fmu(em, fmi_version=f"{args.fmi_version}.0")
    with run.phase("write"):
        files = fmu.write(args.out, "--out")
    run.wrote_tree(args.out, files)
    from ..emit import warnings
    for warn in warnings(em.manifest):
        run.warn(warn)
    result = {"scheme": scheme, "precision": args.precision, "fmi_version": fmu.fmi_version,
              "fmu_type": "CoSimulation", "model_identifier": fmu.model_identifier, "guid": fmu.guid,
              "step_size_s": fmu.step_size, "fmu": str(fmu.filename),
              "platforms": fmu.manifest()["platforms"],
              "params_sha256": prm.digest()}
    run.finish(result, f"{args.out}/{fmu.filename}: FMI {fmu.fmi_version} Co-Simulation, {scheme} {args.precision}, "
                       f"step {fmu.step_size:g} s, GUID {fmu.guid}")
    return 0
