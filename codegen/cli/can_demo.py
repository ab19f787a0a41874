"""`gen-controller can-demo`: the two-layer loop over virtual CAN (SocketCAN vcan).

Builds the suspension-ECU and motor-drive executables from the generated C, runs them with the
Python plant node on vcan (the host's, or inside user-mode-linux), and writes to --out: the candump
log (``bus.log``), its cantools decoding (``bus.csv``), a plot (``bus.png``), the summary against
the in-process SIL (``summary.txt``, ``summary.json``), the DBC files and the bus-load report.
"""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import DEMO_ROADS, SCHEMES, add_choice, add_json_argument


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("can-demo", help="closed loop over virtual CAN: ECU and motor-drive nodes, plant node")
    add_choice(p, "--scheme", SCHEMES, "one of %(choices)s (default: %(default)s)", default="S1")
    add_choice(p, "--road", DEMO_ROADS, "one of %(choices)s (default: %(default)s)", default="bump")
    p.add_argument("--duration", type=float, help="s (default: bump 3 s, iso8608 params.road.duration)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the plant by the wall clock at the upper rate (default: lock-step)")
    p.add_argument("--regen", action="store_true", help="ECU requests REGEN_ONLY instead of ACTIVE")
    p.add_argument("--design", metavar="FILE", help="design file (synth --save) for the ECU instead of the default")
    p.add_argument("--out", default="can-demo", help="output folder (replaced atomically; default ./can-demo)")
    add_config_argument(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import tempfile

    import cantools

    from .. import params as P
    from .. import road as R
    from ..errors import ConfigError, UserError
    from ..fsutil import atomic_write_tree, check_output_dir
    from ..simulate import metrics
    from ..canbus import dbc, reference, report, scenario as S, vcan
    from .output import Run

    run_ = Run("can-demo", args.json)

    if args.scheme not in ("S1", "S2", "S3"):
        raise ConfigError("--scheme", args.scheme, "allowed one of S1, S2, S3")
    if args.road not in ("bump", "iso8608"):
        raise ConfigError("--road", args.road, "allowed bump or iso8608")
    out = check_output_dir(args.out, "--out", "summary.json")  # before the scenario runs
    prm = P.load(args.config)
    emission = None  # --design: render it before any bus is set up (a bad file fails first)
    if args.design is not None:
        from ..designs import load_design
        from ..emit import build
        emission = build(prm, args.scheme, design=load_design(args.design, prm))
    if vcan.backend() is None:
        raise UserError(vcan.unavailable_reason())
    road = R.from_params(prm, args.road, duration=args.duration)
    with tempfile.TemporaryDirectory(prefix="can-demo-") as td:
        with run_.phase("build", "generating and compiling the ECU and drive nodes"):
            bench = S.prepare(prm, args.scheme, road, td, emission=emission)
        sc = S.Scenario("demo", realtime=args.realtime, regen=args.regen, candump=True)
        with run_.phase("bus", f"running {args.scheme} on {road.name} over vcan"):
            res = S.run(bench, [sc], timeout=120.0 + 4.0 * road.duration)[0]
        with run_.phase("reference", "in-process SIL references"):
            sil_q = reference.in_process(prm, road, bench.emission, bench.net)
            sil = reference.in_process(prm, road, bench.emission)
        db = cantools.database.load_file(str(bench.workdir / "suspension.dbc"))
        harness = cantools.database.load_file(str(bench.workdir / "harness.dbc"))
        mb, mq, ms = metrics(res.sim), metrics(sil_q), metrics(sil)
        identical = (not args.realtime and bool((res.sim.states == sil_q.states).all()))
        extra = {"scheme": args.scheme, "road": road.name, "duration_s": road.duration,
                 "mode": "real time" if args.realtime else "lock-step",
                 "vcan": "host" if res.backend == "host" else "user-mode-linux",
                 "wall_time_s": round(res.wall_s, 3),
                 "identical_to_quantised_sil": identical,
                 "ecu": res.ecu, "drive": res.drive, "quantisation": dbc.quantisation(bench.net),
                 "bus_load": dbc.bus_load(bench.net)["load"]}
        if args.realtime:
            extra.update({f"rt_{k}": v for k, v in report.rt_stats(res.rt).items()})
        text, js = report.summary(mb, ms, mq, extra)
        text += "\n" + dbc.bus_load_report(bench.net) + "\n"
        files = {
            "bus.log": res.log.read_bytes(),
            "bus.csv": report.decoded_csv(res.log, (db, harness)).encode(),
            "bus.png": report.plot_png(res.sim, sil, f"{args.scheme} on {road.name} over vcan "
                                                     f"({extra['mode']}, {extra['vcan']})"),
            "summary.txt": text.encode(),
            "summary.json": report.to_json(js).encode(),
            "suspension.dbc": (bench.workdir / "suspension.dbc").read_bytes(),
            "harness.dbc": (bench.workdir / "harness.dbc").read_bytes(),
        }
    atomic_write_tree(out, files, marker="summary.json")
    run_.wrote_tree(out, files)
    run_.finish({"out": str(out), **js}, f"{text}wrote {', '.join(sorted(files))} to {out}")
    return 0
