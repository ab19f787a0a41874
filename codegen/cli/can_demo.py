"""`gen-controller can-demo`: the two-layer loop over CAN, ECU and motor-drive nodes, plant node.

Builds the suspension-ECU and motor-drive nodes from the generated C and runs them with the Python
plant node (python-can) on a bus: SocketCAN vcan (``--bus socketcan``, the default: the host's
vcan if it can be made here, else inside user-mode-linux; or the user's existing interfaces with
``--channel``, no root needed), or python-can's ``virtual`` interface in one process
(``--bus virtual``: no vcan at all; the node logic C runs through ctypes). Writes to --out: the
vehicle-bus log (``bus.log``, ``bus.asc`` or ``bus.blf``, python-can's writers), its cantools
decoding (``bus.csv``), a plot (``bus.png``), the summary against the in-process SIL
(``summary.txt``, ``summary.json``), the DBC files and the bus-load report.

SIGTERM and SIGHUP stop it like Ctrl-C: the user-mode-linux guest, the nodes and the temporary
folders go with it (a watchdog process does the same should this process be killed outright).
"""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import DEMO_ROADS, SCHEMES, Choices, add_choice, add_json_argument

BUSES = ("socketcan", "virtual")
LOG_FORMATS = ("log", "asc", "blf")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("can-demo", help="closed loop over CAN (vcan, your interfaces or python-can virtual)")
    add_choice(p, "--scheme", SCHEMES, "one of %(choices)s (default: %(default)s)", default="S1")
    add_choice(p, "--road", DEMO_ROADS, "one of %(choices)s (default: %(default)s)", default="bump")
    p.add_argument("--duration", type=float, help="s (default: bump 3 s, iso8608 params.road.duration)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the plant by the wall clock at the upper rate (default: lock-step)")
    p.add_argument("--regen", action="store_true", help="ECU requests REGEN_ONLY instead of ACTIVE")
    p.add_argument("--design", metavar="FILE", help="design file (synth --save) for the ECU instead of the default")
    add_choice(p, "--bus", Choices("codegen.cli.can_demo:BUSES"),
               "one of %(choices)s (default: %(default)s): socketcan = vcan on this host or inside "
               "user-mode-linux, or the interfaces of --channel; virtual = python-can's in-process "
               "bus, no vcan needed", default="socketcan")
    p.add_argument("--channel", metavar="IF",
                   help="existing SocketCAN interface of the vehicle bus (e.g. vcan0, can0); no root "
                        "needed (README: 'CAN demo on your own host')")
    p.add_argument("--hil-channel", metavar="IF", default=None,
                   help="existing CAN FD interface (MTU 72) of the bench link, with --channel "
                        "(default vcan1)")
    add_choice(p, "--log-format", Choices("codegen.cli.can_demo:LOG_FORMATS"),
               "bus log in --out, one of %(choices)s (default: %(default)s): candump .log, Vector "
               ".asc or .blf (python-can's writers)", default="log")
    p.add_argument("--log", metavar="FILE",
                   help="also write the bus log to FILE; its extension (.log, .asc, .blf) picks the format")
    p.add_argument("--out", default="can-demo", help="output folder (replaced atomically; default ./can-demo)")
    add_config_argument(p)
    add_json_argument(p)
    p.set_defaults(func=run)


def check_channel(name: str, field: str) -> str:
    """An existing network interface name (SocketCAN); ConfigError otherwise."""
    import socket

    from ..errors import ConfigError
    from .options import shown
    if not name or len(name) > 15 or "/" in name or "\0" in name:
        raise ConfigError(field, shown(name), "a network interface name (at most 15 characters), e.g. vcan0")
    try:
        socket.if_nametoindex(name)
    except OSError:
        raise ConfigError(field, name, "no such interface here; set it up once with sudo (README: "
                                       "'CAN demo on your own host')") from None
    return name


def _check_log_path(path: str):
    from pathlib import Path

    from ..errors import ConfigError
    from ..fsutil import check_writable_dir
    p = Path(path)
    if p.suffix.lower() not in (".log", ".asc", ".blf"):
        raise ConfigError("--log", path, "the extension picks the format: .log, .asc or .blf")
    if p.exists() and not p.is_file():
        raise ConfigError("--log", path, "exists and is not a regular file")
    check_writable_dir(p.parent if str(p.parent) else ".", "--log")
    return p


def run(args: argparse.Namespace) -> int:
    import os
    import shutil
    import tempfile

    import cantools

    from .. import params as P
    from .. import road as R
    from ..errors import ConfigError, UserError
    from ..fsutil import atomic_write_tree, check_output_dir
    from ..simulate import metrics
    from ..canbus import dbc, reaper, reference, report, scenario as S, vcan
    from .output import Run

    run_ = Run("can-demo", args.json)

    if args.scheme not in ("S1", "S2", "S3"):
        raise ConfigError("--scheme", args.scheme, "allowed one of S1, S2, S3")
    if args.road not in ("bump", "iso8608"):
        raise ConfigError("--road", args.road, "allowed bump or iso8608")
    channels = None
    if args.channel is not None or args.hil_channel is not None:
        if args.bus != "socketcan":
            raise ConfigError("--channel", args.channel or args.hil_channel, "only with --bus socketcan")
        if args.channel is None:
            raise ConfigError("--hil-channel", args.hil_channel, "needs --channel")
        veh = check_channel(args.channel, "--channel")
        hil = check_channel(args.hil_channel or "vcan1", "--hil-channel")
        if hil == veh:
            raise ConfigError("--hil-channel", hil, "must differ from --channel (the bench link is a second bus)")
        channels = {"vehicle": veh, "hil": hil}
    log_copy = _check_log_path(args.log) if args.log else None
    out = check_output_dir(args.out, "--out", "summary.json")  # before the scenario runs
    prm = P.load(args.config)
    emission = None  # --design: render it before any bus is set up (a bad file fails first)
    if args.design is not None:
        from ..designs import load_design
        from ..emit import build
        emission = build(prm, args.scheme, design=load_design(args.design, prm))
    if args.bus == "virtual":
        backend = "virtual"
    elif channels is not None:
        backend = "channel"
    else:
        backend = vcan.backend()
        if backend is None:
            raise UserError(vcan.unavailable_reason())
    where = {"host": "host vcan", "uml": "user-mode-linux", "channel": channels and channels["vehicle"],
             "virtual": "python-can virtual"}[backend]
    road = R.from_params(prm, args.road, duration=args.duration)
    log_name = f"bus.{args.log_format}"
    with reaper.terminate_as_interrupt():
        td = tempfile.mkdtemp(prefix="can-demo-")
        reaper.watch_path(td)       # removed by the watchdog should this process be killed
        try:
            with run_.phase("build", "generating and compiling the ECU and drive nodes"):
                bench = S.prepare(prm, args.scheme, road, td, emission=emission)
            sc = S.Scenario("demo", realtime=args.realtime, regen=args.regen, candump=True)
            with run_.phase("bus", f"running {args.scheme} on {road.name} over {where}"):
                res = S.run(bench, [sc], backend=backend, channels=channels,
                            timeout=120.0 + 4.0 * road.duration)[0]
            with run_.phase("reference", "in-process SIL references"):
                sil_q = reference.in_process(prm, road, bench.emission, bench.net)
                sil = reference.in_process(prm, road, bench.emission)
            db = cantools.database.load_file(str(bench.workdir / "suspension.dbc"))
            harness = cantools.database.load_file(str(bench.workdir / "harness.dbc"))
            mb, mq, ms = metrics(res.sim), metrics(sil_q), metrics(sil)
            identical = (not args.realtime and bool((res.sim.states == sil_q.states).all()))
            extra = {"scheme": args.scheme, "road": road.name, "duration_s": road.duration,
                     "mode": "real time" if args.realtime else "lock-step",
                     "bus": args.bus, "vcan": where,
                     "wall_time_s": round(res.wall_s, 3),
                     "identical_to_quantised_sil": identical,
                     "ecu": res.ecu, "drive": res.drive, "quantisation": dbc.quantisation(bench.net),
                     "bus_load": dbc.bus_load(bench.net)["load"]}
            if args.realtime:
                extra.update({f"rt_{k}": v for k, v in report.rt_stats(res.rt).items()})
            text, js = report.summary(mb, ms, mq, extra)
            text += "\n" + dbc.bus_load_report(bench.net) + "\n"
            log_path = res.log
            if args.log_format != "log":
                log_path = bench.workdir / log_name
                report.convert_log(res.log, log_path)
            files = {
                log_name: log_path.read_bytes(),
                "bus.csv": report.decoded_csv(res.log, (db, harness)).encode(),
                "bus.png": report.plot_png(res.sim, sil, f"{args.scheme} on {road.name} over {where} "
                                                         f"({extra['mode']})"),
                "summary.txt": text.encode(),
                "summary.json": report.to_json(js).encode(),
                "suspension.dbc": (bench.workdir / "suspension.dbc").read_bytes(),
                "harness.dbc": (bench.workdir / "harness.dbc").read_bytes(),
            }
            if log_copy is not None:
                tmp = log_copy.with_name(f".{log_copy.name}.{os.getpid()}{log_copy.suffix}")
                try:
                    report.convert_log(res.log, tmp)
                    os.replace(tmp, log_copy)          # atomic: an old log is never half-written
                finally:
                    if tmp.exists():
                        tmp.unlink()
        finally:
            shutil.rmtree(td, ignore_errors=True)
            reaper.unwatch_path(td)
        atomic_write_tree(out, files, marker="summary.json")
    run_.wrote_tree(out, files)
    human = f"{text}wrote {', '.join(sorted(files))} to {out}"
    if log_copy is not None:
        run_.wrote(log_copy)
        human += f" and {log_copy}"
    run_.finish({"out": str(out), **js}, human)
    return 0
