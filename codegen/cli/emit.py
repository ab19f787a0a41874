"""`gen-controller emit`: one design, any discretization and precision, to a folder."""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import (METHODS, PRECISIONS, REALIZATIONS, RENDER_MODES, SCHEMES, TARGETS, add_choice,
                      add_json_argument, add_supply_argument, with_supply)


def hz(text: str) -> float:
    return float(text)  # validated (finite, > 0, rule of twice the fastest pole) in codegen.emit


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emit", help="generate C for one scheme (method, rates, precision, target)")
    add_choice(p, "--scheme", SCHEMES, "one of %(choices)s (required unless --design gives it)")
    p.add_argument("--design", metavar="FILE",
                   help="design file to render (`gen-controller synth --save FILE`) instead of the "
                        "default design (packaged paper designs, or a fresh synthesis)")
    add_choice(p, "--mode", RENDER_MODES, "one of %(choices)s (default: design.mode, built in paper); "
                                          "the LMI solver is design.solver: scs fails the verification "
                                          "(see `synth --help`)")
    add_choice(p, "--method", METHODS, "discretization, one of %(choices)s (default: sampling.method, "
                                       "built in tustin)")
    p.add_argument("--prewarp", type=hz, metavar="HZ", help="tustin prewarp frequency (Hz; default: sampling.prewarp_hz, built in none)")
    p.add_argument("--delay", action="store_true", default=None,
                   help="one sample of computation delay in the upper controller (default: sampling.delay, "
                        "built in off)")
    p.add_argument("--rate-upper", type=hz, metavar="HZ", help="upper controller rate (Hz; default: sampling.rate_upper, built in 1000)")
    p.add_argument("--rate-lower", type=hz, metavar="HZ", help="current loop rate (Hz; default: sampling.rate_lower, built in 10000)")
    add_choice(p, "--precision", PRECISIONS, "one of %(choices)s (default: %(default)s)", default="float")
    add_choice(p, "--target", TARGETS, "one of %(choices)s (default: %(default)s)", default="host")
    add_choice(p, "--realization", REALIZATIONS, "state-space form of the C, one of %(choices)s "
                                                 "(default: %(default)s)", default="modal")
    p.add_argument("--design-envelope", action="store_true",
                   help="rigorous mode: design for the largest guaranteed road energy")
    p.add_argument("--robust", action="store_true",
                   help="design against the vertices of the [robust] parameter box (multi-model LMIs)")
    p.add_argument("--report-sil", action="store_true",
                   help="add SIL back-to-back plots (the C compiled with gcc vs the Python reference on "
                        "the bump) to report.html; float/double only; the report then depends on this "
                        "machine's compiler")
    p.add_argument("--report-pil", action="store_true",
                   help="run the PIL on the --target's QEMU board (cortex-m4f or cortex-m0; needs "
                        "qemu-system-arm and arm-none-eabi-gcc): instructions per step and the bit-exact "
                        "comparison with the host build in report.html and manifest.json, the PIL "
                        "program and images under pil/; exit 1 (files written) when the target's "
                        "outputs are not bit-exact")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (replaced atomically)")
    add_supply_argument(p)
    add_config_argument(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import params as P
    from ..errors import ConfigError
    from ..fsutil import check_output_dir
    from .output import Run

    run = Run("emit", args.json)
    check_output_dir(args.out, "--out")  # fail before the (slower) design
    if args.report_sil and args.precision not in ("float", "double"):
        raise ConfigError("--report-sil", args.precision, "allowed with --precision float or double "
                                                          "(fixed point: the bit-true tests)")
    if args.report_pil:  # the options and the tools, before the design
        if args.target == "host":
            raise ConfigError("--report-pil", args.target, "needs --target cortex-m4f or cortex-m0 (a QEMU board)")
        if args.precision == "double":
            raise ConfigError("--report-pil", args.precision, "allowed with --precision float, fixed16 or fixed32")
        from ..errors import UserError
        from ..targets.build import ToolMissing
        from ..targets.pilrun import require_tools
        try:
            require_tools()
        except ToolMissing as exc:
            raise UserError(f"--report-pil: {exc}") from None
    prm = with_supply(P.load(args.config), args)  # and before the heavy imports
    from ..emit import build
    design = None
    if args.design is not None:
        from ..designs import load_design
        for opt, val in (("--mode", args.mode), ("--design-envelope", args.design_envelope or None)):
            if val is not None:
                raise ConfigError(opt, val, "not allowed with --design (the design file fixes it)")
        with run.phase("load", f"{args.design}: design file, verified again"):
            design = load_design(args.design, prm)
        if args.scheme is not None and args.scheme != design.scheme:
            raise ConfigError("--scheme", args.scheme, f"the --design file is for {design.scheme}")
    scheme = args.scheme or (design.scheme if design is not None else None)
    if args.robust:
        if prm.design.supply.enabled:
            raise ConfigError("--robust", True, "not allowed with the supply-aware design")
        if design is not None or args.design_envelope:
            raise ConfigError("--robust", True, "not allowed with --design or --design-envelope")
        if scheme is not None:
            from ..synthesis.multimodel import synthesize_robust
            with run.phase("synthesis", f"{scheme}: multi-model LMIs over the [robust] vertices"):
                design = synthesize_robust(prm, scheme, args.mode)
    if scheme is None:
        raise ConfigError("--scheme", None, "required (S1, S2 or S3) unless --design FILE gives it")
    with run.phase("build", f"{scheme}: design, discretization, verification and rendering"):
        em = build(prm, scheme, mode=args.mode, method=args.method,
                   rate_upper=args.rate_upper, rate_lower=args.rate_lower, prewarp_hz=args.prewarp,
                   delay=args.delay, precision=args.precision, target=args.target,
                   realization=args.realization, design_envelope=args.design_envelope, design=design)
    if args.report_pil:
        from ..codereport import with_pil
        with run.phase("pil", f"report.html: PIL on qemu-system-arm ({args.target})"):
            em = with_pil(em)
        if not em.manifest["pil"]["bit_exact"]:
            run.warn("PIL: the target's outputs differ from the host build or the bit-true model "
                     "(report.html section 8); exit 1")
    if args.report_sil:
        from ..codereport import with_sil
        from ..errors import UserError
        from ..sil import SilError
        with run.phase("sil", "report.html: SIL back-to-back with the host compiler"):
            try:
                em = with_sil(em)
            except SilError as exc:
                raise UserError(f"--report-sil: {exc}") from None
    with run.phase("write"):
        em.write(args.out, "--out")
    run.wrote_tree(args.out, em.files)

    from ..emit import warnings
    for warn in warnings(em.manifest):
        run.warn(warn)
    result = emission_result(em)
    if args.report_pil:  # the counts and the comparison, as the manifest's pil section records them
        sec = em.manifest["pil"]
        result["pil"] = {k: sec[k] for k in ("target", "qemu", "compiler", "bit_exact", "comparisons", "counts")}
    run.finish(result, emission_line(args.out, em))
    # a failed verification, like `check` on a stale tree: the files stay for inspection, the exit
    # status tells a build script (2 stays bad input)
    return 1 if args.report_pil and not em.manifest["pil"]["bit_exact"] else 0


def emission_result(em) -> dict:
    """The JSON result fields of one emission."""
    dd, v = em.discrete, em.discrete.verification
    d = dd.design
    return {"scheme": d.scheme, "mode": d.mode, "prefix": em.prefix, "precision": em.precision,
            "target": em.target, "method": dd.method, "rate_upper_hz": 1 / dd.ts_upper,
            "rate_lower_hz": 1 / dd.ts_lower, "realization": dd.realization_name,
            "design_source": d.solver.get("name"), "gamma": d.gamma, "params_sha256": d.params.digest(),
            "discrete_verification": v.as_dict()}


def emission_line(out, em) -> str:
    v = em.discrete.verification
    return (f"{out}: {em.prefix} ({em.precision}, {em.target}), {len(em.files)} files; "
            f"{em.discrete.method} at {1 / em.discrete.ts_upper:g} Hz, sampled max |z| {v.max_abs_pole:.6f}, "
            f"H-inf {v.hinf_norm:.5g} vs continuous {v.hinf_norm_continuous:.5g} ({v.norm_degradation:+.2%})")
