"""`gen-controller can-node plant|ecu|drive`: ONE node of the CAN demo on its own (rest-bus simulation).

Each node joins an existing bus, so a user's own ECU or motor drive can take the place of the
generated one: start the nodes you keep (``ecu``, ``drive``: they print ``ready``), then the
``plant``, which runs the scenario and ends the others with SimEnd.

- ``plant``: the car + motor and the sensor (python-can, public API, any interface). With
  ``--out`` it writes the run's metrics (``summary.json``) and arrays (``plant.npz``).
- ``ecu`` / ``drive``: the generated C. On ``--bus socketcan`` the SocketCAN executables built from
  the generated C run in place of this process (exec); on any other python-can interface the same
  node logic C runs through ctypes over python-can.

Buses: ``--channel`` (vehicle bus) and ``--hil-channel`` (the bench link between plant and drive,
CAN FD; default ``vcan1``). python-can's ``virtual`` interface connects the nodes of one process
only; between processes use socketcan (vcan). (``udp_multicast`` mixes the two buses: both groups
share python-can's default port; examples/can_demo.md.)
"""

from __future__ import annotations

import argparse

from . import add_config_argument
from .options import DEMO_ROADS, SCHEMES, Choices, add_choice, add_json_argument

ROLES = ("plant", "ecu", "drive")


def __getattr__(name: str):
    # INTERFACES: python-can's interface names, read only when argparse checks --bus (importing
    # python-can for every gen-controller call would cost its start-up)
    if name == "INTERFACES":
        import can
        return tuple(sorted(can.VALID_INTERFACES))
    raise AttributeError(name)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("can-node", help="run one node (plant, ecu or drive) of the CAN demo on an existing bus")
    p.add_argument("role", choices=ROLES, help="which node")
    p.add_argument("--channel", required=True, metavar="IF", help="vehicle bus (e.g. vcan0, can0)")
    p.add_argument("--hil-channel", default="vcan1", metavar="IF",
                   help="bench link between plant and drive, CAN FD (default vcan1)")
    add_choice(p, "--bus", Choices("codegen.cli.can_node:INTERFACES"),
               "python-can interface (default: %(default)s; e.g. virtual, udp_multicast, pcan, kvaser)",
               default="socketcan", metavar="INTERFACE")
    add_choice(p, "--scheme", SCHEMES, "design of ecu/drive, one of %(choices)s (default: %(default)s)",
               default="S1")
    p.add_argument("--design", metavar="FILE", help="ecu/drive: design file (synth --save) instead of the default")
    add_choice(p, "--road", DEMO_ROADS, "plant: road, one of %(choices)s (default: %(default)s)", default="bump")
    p.add_argument("--duration", type=float, help="plant: s (default: bump 3 s, iso8608 params.road.duration)")
    p.add_argument("--realtime", action="store_true", help="wall-clock paced (every node must agree)")
    p.add_argument("--regen", action="store_true", help="ecu: request REGEN_ONLY instead of ACTIVE")
    p.add_argument("--report", metavar="FILE", help="ecu/drive: write the node's JSON report at exit")
    p.add_argument("--idle-timeout", type=float, default=10.0, metavar="S",
                   help="ecu/drive: exit 3 after this long without traffic (default 10 s)")
    p.add_argument("--build-dir", metavar="DIR",
                   help="ecu/drive: where the node C is written and built (default: the user cache)")
    p.add_argument("--out", metavar="DIR", help="plant: write summary.json and plant.npz there")
    add_config_argument(p)
    add_json_argument(p)    # ecu/drive: the node's report; their 'ready' line then goes to stderr
    p.set_defaults(func=run)


def _check(args) -> None:
    import math

    import can

    from ..errors import ConfigError
    from .can_demo import check_channel
    if args.bus not in can.VALID_INTERFACES:
        raise ConfigError("--bus", args.bus, "a python-can interface: " + ", ".join(sorted(can.VALID_INTERFACES)))
    if args.bus == "socketcan":
        check_channel(args.channel, "--channel")
        if args.role != "ecu":
            check_channel(args.hil_channel, "--hil-channel")
    if args.role != "ecu" and args.hil_channel == args.channel:
        raise ConfigError("--hil-channel", args.hil_channel, "must differ from --channel")
    if not (math.isfinite(args.idle_timeout) and 0.01 <= args.idle_timeout <= 86400):
        raise ConfigError("--idle-timeout", args.idle_timeout, "allowed 0.01 to 86400 s")
    if args.role != "plant" and args.out:
        raise ConfigError("--out", args.out, "only for the plant node")
    if args.role == "plant" and args.report:
        raise ConfigError("--report", args.report, "only for ecu and drive")
    if args.role == "plant" and args.design:
        raise ConfigError("--design", args.design, "only for ecu and drive (the plant has no controller)")


def _build(args, prm):
    """The node C of ``args.scheme`` built in the build folder (one builder at a time)."""
    import fcntl
    from pathlib import Path

    from .. import emit
    from ..canbus import dbc, nodes
    from ..fsutil import cache_dir
    d = Path(args.build_dir) if args.build_dir else cache_dir() / f"can-node-{args.scheme}"
    d.mkdir(parents=True, exist_ok=True)
    net = dbc.network(prm)
    if args.design is not None:
        from ..designs import load_design
        em = emit.build(prm, args.scheme, design=load_design(args.design, prm))
    else:
        em = emit.build(prm, args.scheme)
    with open(d / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)      # the ecu and the drive may start together
        if args.bus == "socketcan":
            return net, nodes.build_nodes(net, em, d), None
        return net, None, nodes.build_library(net, em, d)


def run(args: argparse.Namespace) -> int:
    from .. import params as P
    from ..errors import UserError

    _check(args)
    prm = P.load(args.config)
    try:
        if args.role == "plant":
            return _run_plant(args, prm)
        net, build, lib = _build(args, prm)
        if build is not None:
            return _exec_c_node(args, build)
        return _run_ctypes_node(args, net, lib)
    except BusOpenError as e:
        raise UserError(f"--bus {args.bus} --channel {e.channel}: cannot use the bus: {e}") from None


class BusOpenError(Exception):
    """A python-can bus could not be made (python-can's own words: a missing driver or package, an
    unknown or busy channel, an unresolvable address)."""

    def __init__(self, channel: str, exc: BaseException):
        super().__init__(" ".join(str(exc).split())[:300] or type(exc).__name__)
        self.channel = channel


def _open(make, channel: str):
    """``make()`` (a python-can Bus, or an object that opens some), bus errors as BusOpenError."""
    import gc
    import logging

    import can
    try:
        return make()
    except (can.CanError, OSError, ValueError) as e:
        err = BusOpenError(channel, e)
        # the half-made Bus dies with the traceback; python-can's __del__ would then log "was not
        # properly shut down" on stderr after our one-line error: drop it quietly here
        logging.disable(logging.WARNING)
        try:
            e.__traceback__ = None
            gc.collect()
        finally:
            logging.disable(logging.NOTSET)
    raise err from None


def _exec_c_node(args, build) -> int:
    import os
    import sys
    exe = str(build.ecu if args.role == "ecu" else build.drive)
    argv = [exe, "--bus", args.channel]
    if args.role == "drive":
        argv += ["--hil", args.hil_channel]
    if args.realtime:
        argv.append("--realtime")
    if args.regen and args.role == "ecu":
        argv.append("--regen")
    if args.report:
        argv += ["--report", args.report]
    argv += ["--idle-timeout-ms", str(int(round(args.idle_timeout * 1000)))]
    sys.stdout.flush()
    sys.stderr.flush()
    if not args.json:
        os.execv(exe, argv)      # the generated node itself, with this process's pid and stdio
    return _c_node_json(args, argv)


def _c_node_json(args, argv: list[str]) -> int:
    """Run the C node as a child; its 'ready' line to stderr, then its report as one JSON object."""
    import json
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    from ..canbus import reaper
    with tempfile.TemporaryDirectory(prefix="can-node-") as td, reaper.terminate_as_interrupt():
        rep_path = Path(args.report) if args.report else Path(td) / "report.json"
        if not args.report:
            argv = [*argv, "--report", str(rep_path)]
        p = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)
        try:
            for line in p.stdout:
                print(line.rstrip("\n"), file=sys.stderr, flush=True)
            code = p.wait()
        finally:
            if p.poll() is None:
                p.terminate()
                p.wait()
        rep = json.loads(rep_path.read_text()) if rep_path.exists() else {}
    _finish(args, {"role": args.role, "exit_code": code, "report": rep})
    return code


def _finish(args, result: dict, human: str | None = None, written=()) -> None:
    from .output import Run
    run_ = Run("can-node", args.json)
    for path in written:
        run_.wrote(path)
    run_.finish(result, human)


def _run_ctypes_node(args, net, lib_path) -> int:
    import json
    import sys

    import can

    from ..canbus import cnodes, reaper
    lib = cnodes.NodeLibrary(lib_path)
    opened = []

    def bus(channel, **kw):
        b = _open(lambda: can.Bus(interface=args.bus, channel=channel, receive_own_messages=False, **kw),
                  channel)
        opened.append(b)
        return b

    def ready():
        print("ready", flush=True, file=sys.stderr if args.json else sys.stdout)

    with reaper.terminate_as_interrupt():
        try:
            if args.role == "ecu":
                rep = cnodes.run_ecu(lib, bus(args.channel), regen=args.regen, realtime=args.realtime,
                                     cycle_s=net.cycle_s, idle_timeout_s=args.idle_timeout, ready=ready)
            else:
                rep = cnodes.run_drive(lib, bus(args.channel), bus(args.hil_channel, fd=True),
                                       realtime=args.realtime, idle_timeout_s=args.idle_timeout, ready=ready)
        finally:
            for b in opened:
                b.shutdown()
    code = rep.pop("exit_code")
    if args.report:
        from pathlib import Path
        Path(args.report).write_text(json.dumps(rep) + "\n")
    if args.json:
        _finish(args, {"role": args.role, "exit_code": code, "report": rep})
    if code != 0:
        print(f"gen-controller can-node {args.role}: {rep['exit']}", file=sys.stderr)
    return code


def _run_plant(args, prm) -> int:
    import io
    import json
    import time

    import numpy as np

    from .. import road as R
    from ..canbus import dbc, reaper, scenario as S
    from ..canbus.plant_node import Faults, PlantNode
    from ..fsutil import atomic_write_tree, check_output_dir
    from ..simulate import metrics
    out = check_output_dir(args.out, "--out", "summary.json") if args.out else None
    road = R.from_params(prm, args.road, duration=args.duration)
    net = dbc.network(prm)
    db = dbc.database(net)          # the plant encodes SuspSensor with cantools
    pl = S.plant_arrays(prm, road, road.duration)
    with reaper.terminate_as_interrupt():
        plant = _open(lambda: PlantNode(net, db, args.channel, args.hil_channel, pl["Phi"], pl["Gu"], pl["Gw"],
                                        pl["w"], int(pl["n_lower"]), int(pl["m_sub"]), float(pl["u_bus"]),
                                        listen=("MotorCommand",) if args.realtime else ("SimEnd",),
                                        interface=args.bus),
                      f"{args.channel}/{args.hil_channel}")
        try:
            t0 = time.perf_counter()
            if args.realtime:
                plant.run_realtime(Faults())
            else:
                plant.run_lockstep(Faults())
            wall = time.perf_counter() - t0
            plant.end()
        except TimeoutError as e:
            from ..errors import UserError
            raise UserError(f"{e}: are the ecu and drive nodes running on {args.channel} and "
                            f"{args.hil_channel} (start them first)?") from None
        finally:
            plant.close()
    arrays = {"out_x": plant.out_x, "out_u": plant.out_u, "out_iref": plant.out_iref,
              "out_imeas": plant.out_imeas, "out_mode": plant.out_mode, "out_flags": plant.out_flags,
              "w": pl["w"], "m_sub": pl["m_sub"], "prediction_error": plant.prediction_error, **plant.rt}
    sim = S.sim_result(prm, road, arrays, f"plant node on {args.channel}")
    m = metrics(sim)
    summary = {"role": "plant", "bus": args.bus, "channel": args.channel, "hil_channel": args.hil_channel,
               "road": road.name, "duration_s": road.duration, "cycles": plant.n_cycles,
               "mode": "real time" if args.realtime else "lock-step", "wall_time_s": round(wall, 3),
               "prediction_error": [float(x) for x in plant.prediction_error],
               "metrics": {k: float(v) for k, v in m.items()
                           if isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, bool)}}
    written = []
    human = (f"plant: {plant.n_cycles} cycles on {args.channel} in {wall:.2f} s; peak stroke ratio "
             f"{m['peak_stroke_ratio']:.4g}, rms body acc {m['rms_body_acc']:.4g} m/s^2")
    if out is not None:
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        files = {"summary.json": (json.dumps(summary, indent=1, sort_keys=True) + "\n").encode(),
                 "plant.npz": buf.getvalue()}
        atomic_write_tree(out, files, marker="summary.json")
        written = [out / k for k in sorted(files)]
        human += f"\nwrote plant.npz, summary.json to {out}"
    summary.pop("role")
    _finish(args, {"role": "plant", **summary}, human, written)
    return 0
