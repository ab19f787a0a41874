"""`gen-controller pareto`: the comfort-energy Pareto front of comfort-mode designs, each verified and
simulated with its generated C (SIL) on an ISO 8608 road and on the paper's bump (codegen.pareto)."""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import (ISO_CLASSES, SCHEMES, Choices, add_choice, add_cluster_arguments, add_json_argument,
                      check_cluster_arguments)

PARETO_ROADS = Choices("codegen.pareto:ROADS")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pareto", help="comfort-energy Pareto front (comfort-mode designs, SIL of the "
                                      "generated C): pareto.json, pareto.csv, pareto.png")
    add_choice(p, "--scheme", SCHEMES, "scheme label of the designs, one of %(choices)s (default S1)",
               default="S1")
    add_choice(p, "--road", PARETO_ROADS, "design and evaluation road, one of %(choices)s (default iso8608)",
               default="iso8608")
    add_choice(p, "--class", ISO_CLASSES, "ISO 8608 class, one of %(choices)s (default: road.iso_class)",
               dest="iso_class")
    p.add_argument("--speed", type=float, metavar="KMH", help="speed in km/h (default: road.speed_kmh)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: road.duration)")
    p.add_argument("--seed", type=int, help="road seed (default: road.seed)")
    p.add_argument("--points", type=int, default=8, metavar="N", help="designs on the front (default 8)")
    p.add_argument("--min-power", type=float, metavar="W",
                   help="lowest recovered power of the front in W (default: that of the best-comfort design)")
    add_cluster_arguments(p, "the bounds, points and references")
    p.add_argument("--out", default="pareto", metavar="DIR", help="output directory (default ./pareto)")
    add_config_argument(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from .. import params as P
    from ..budget import check_budget
    from ..fsutil import check_output_dir
    from .output import Run

    run = Run("pareto", args.json)
    with run.phase("load"):
        prm = P.load(args.config)
        from ..pareto import check_min_power, check_points, road_params
        check_points(args.points)
        check_cluster_arguments(args)
        prm = road_params(prm, args.iso_class, args.speed, args.duration, args.seed)
        check_min_power(prm, args.min_power)
        rate = prm.sampling.rate_lower
        check_budget(int(round(prm.road.duration * rate)), "--duration", prm.road.duration, rate)
        check_output_dir(args.out, "--out", kind="pareto")  # before minutes of designs
    from .. import pareto
    from ..fsutil import atomic_write_tree
    from ..progress import steps
    with run.phase("sweep", show=False):
        front = pareto.sweep(prm, scheme=args.scheme, points=args.points, min_power=args.min_power,
                             workers=args.workers, scheduler=args.scheduler,
                             progress=None if args.json else steps("pareto", sys.stderr))
    for f in front["failed_points"]:
        run.warn(f"the front point at design.comfort.min_power_w = {f['min_power_w']:.4g} W failed and "
                 f"is left out: {f['error']}")
    if front.get("limit_error"):
        run.warn(f"the comfort limit (docs/design-notes.md#comfort-limit) could not be computed and is left "
                 f"out: {front['limit_error']}")
    with run.phase("write"):
        files = pareto.files(front)
        atomic_write_tree(args.out, files, kind="pareto")
    run.wrote_tree(args.out, files)
    s = pareto.summary(front)
    text = (f"{len(front['points'])} points; best W_k RMS {s['best']['rms_body_acc_wk']:.4f} m/s^2 "
            f"({100 * s['best_vs_passive']:+.1f} % vs passive {s['passive_wk']:.4f}) at "
            f"{s['best']['avg_power_regen_w']:.2f} W; wrote {args.out}/pareto.json, .csv, .png")
    run.finish(front, text)
    return 0
