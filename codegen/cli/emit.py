"""`gen-controller emit`: one design, any discretization and precision, to a folder."""

from __future__ import annotations

import argparse

from . import add_config_argument


def hz(text: str) -> float:
    return float(text)  # validated (finite, > 0, rule of twice the fastest pole) in codegen.emit


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emit", help="generate C for one scheme (method, rates, precision, target)")
    p.add_argument("--scheme", help="S1, S2 or S3 (required unless --design gives it)")
    p.add_argument("--design", metavar="FILE",
                   help="design file to render (`gen-controller synth --save FILE`) instead of the "
                        "default design (packaged paper designs, or a fresh synthesis)")
    p.add_argument("--mode", help="paper | rigorous | hinf (default: design.mode)")
    p.add_argument("--method", help="tustin | zoh (default: sampling.method)")
    p.add_argument("--prewarp", type=hz, metavar="HZ", help="tustin prewarp frequency (Hz)")
    p.add_argument("--delay", action="store_true", default=None,
                   help="one sample of computation delay in the upper controller")
    p.add_argument("--rate-upper", type=hz, metavar="HZ", help="upper controller rate (Hz)")
    p.add_argument("--rate-lower", type=hz, metavar="HZ", help="current loop rate (Hz)")
    p.add_argument("--precision", default="float", help="float | double | fixed16 | fixed32")
    p.add_argument("--target", default="host", help="host | cortex-m4f | cortex-m0")
    p.add_argument("--realization", default="modal", help="modal (default) | schur | direct")
    p.add_argument("--design-envelope", action="store_true",
                   help="rigorous mode: design for the largest guaranteed road energy")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (replaced atomically)")
    add_config_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from .. import params as P
    from ..emit import build
    from ..errors import ConfigError
    from ..fsutil import check_output_dir

    check_output_dir(args.out, "--out")  # fail before the (slower) design
    prm = P.load(args.config)
    design = None
    if args.design is not None:
        from ..designs import load_design
        for opt, val in (("--mode", args.mode), ("--design-envelope", args.design_envelope or None)):
            if val is not None:
                raise ConfigError(opt, val, "not allowed with --design (the design file fixes it)")
        design = load_design(args.design, prm)
        if args.scheme is not None and args.scheme != design.scheme:
            raise ConfigError("--scheme", args.scheme, f"the --design file is for {design.scheme}")
    scheme = args.scheme or (design.scheme if design is not None else None)
    if scheme is None:
        raise ConfigError("--scheme", None, "required (S1, S2 or S3) unless --design FILE gives it")
    em = build(prm, scheme, mode=args.mode, method=args.method,
               rate_upper=args.rate_upper, rate_lower=args.rate_lower, prewarp_hz=args.prewarp,
               delay=args.delay, precision=args.precision, target=args.target,
               realization=args.realization, design_envelope=args.design_envelope, design=design)
    em.write(args.out, "--out")
    import sys

    from ..emit import warnings
    for warn in warnings(em.manifest):
        print(f"gen-controller: warning: {warn}", file=sys.stderr)
    v = em.discrete.verification
    print(f"{args.out}: {em.prefix} ({em.precision}, {em.target}), {len(em.files)} files; "
          f"{em.discrete.method} at {1 / em.discrete.ts_upper:g} Hz, sampled max |z| {v.max_abs_pole:.6f}, "
          f"H-inf {v.hinf_norm:.5g} vs continuous {v.hinf_norm_continuous:.5g} ({v.norm_degradation:+.2%})")
    return 0
