"""Closed-loop scenarios over the bus: prepare on the host, run inside vcan (host or UML), collect.

Host side: :func:`prepare` builds the nodes for a design and the plant's exact discretization for a
road; :func:`run` runs a list of :class:`Scenario` in ONE vcan session (one user-mode-linux boot
when the host has no vcan) and returns a :class:`ScenarioResult` each: the closed loop as a
:class:`codegen.simulate.SimResult` (so :func:`codegen.simulate.metrics` applies unchanged), the
nodes' reports, the candump log and, in real time, latency and deadline statistics.

Inside the vcan session, ``python -m codegen.canbus.scenario SPEC.json`` starts candump, the ECU
and the drive, runs the plant node, ends the nodes with SimEnd and writes each scenario's arrays
and reports next to the spec (hostfs: the host reads them after the boot).
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UserError

BUSES = {"vehicle": "vcan0", "hil": "vcan1"}


@dataclass
class Scenario:
    """One run. ``suppress_cmd``: (first, last) cycles in which the ECU sends no MotorCommand.
    ``drop_sensor``, ``inject_sensor``, ``inject_command``: see :class:`.plant_node.Faults`."""

    name: str
    realtime: bool = False
    regen: bool = False
    suppress_cmd: tuple[int, int] | None = None
    drop_sensor: list = field(default_factory=list)
    inject_sensor: dict = field(default_factory=dict)
    inject_command: dict = field(default_factory=dict)
    candump: bool = True
    duration: float | None = None      # s; default the road's
    plant_batch: bool | None = None    # socketcan: batched raw-socket path (None: in lock-step)


@dataclass
class Bench:
    params: object
    scheme: str
    road: object
    net: object
    nodes: object
    workdir: Path
    substeps: int
    emission: object


@dataclass
class ScenarioResult:
    scenario: Scenario
    sim: object                 # codegen.simulate.SimResult
    ecu: dict
    drive: dict
    log: Path | None
    wall_s: float
    rt: dict
    applied_mode: np.ndarray
    applied_flags: np.ndarray
    backend: str
    prediction_error: np.ndarray    # max |drive input - plant| over the run: (A, m/s)


def prepare(params, scheme: str, road, workdir: str | Path, *, emission=None, substeps: int = 1,
            sanitize: bool = False, **net_options) -> Bench:
    """Build the nodes for ``scheme`` and write the plant data for ``road`` into ``workdir``."""
    from .. import emit
    from . import dbc
    from .nodes import build_nodes

    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    net = dbc.network(params, **net_options)
    if emission is None:
        emission = emit.build(params, scheme)
    nodes = build_nodes(net, emission, wd / "nodes", sanitize=sanitize)
    (wd / "suspension.dbc").write_text(dbc.dbc_text(net))
    (wd / "harness.dbc").write_text(dbc.dbc_text(net, harness=True))
    return Bench(params, scheme, road, net, nodes, wd, substeps, emission)


def plant_arrays(params, road, duration: float, substeps: int = 1) -> dict:
    """The plant node's data for ``road`` over ``duration`` s: substep matrices Phi (n, n), Gu (n,),
    Gw (n,), road velocity w (m/s, one per substep), n_lower, m_sub, bus voltage u_bus (V)."""
    from ..simulate import _plant_matrices
    ts_l = 1.0 / params.sampling.rate_lower
    n_lower = max(1, int(round(duration / ts_l)))
    h = ts_l / substeps
    t = np.arange(n_lower * substeps + 1) * h
    w = np.ascontiguousarray(road.velocity_avg(t))
    Phi, Gu, Gw, _ = _plant_matrices(params, None, False, h)
    return {"Phi": Phi, "Gu": Gu, "Gw": Gw, "w": w, "n_lower": n_lower, "m_sub": substeps,
            "u_bus": params.motor.supply_voltage}


def _plant_file(bench: Bench, duration: float) -> Path:
    arr = plant_arrays(bench.params, bench.road, duration, bench.substeps)
    path = bench.workdir / f"plant-{arr['n_lower']}.npz"
    np.savez(path, **arr)
    return path


def _fresh_run_dir(bench: Bench, i: int, sc: Scenario) -> Path:
    d = bench.workdir / f"run-{i:02d}-{sc.name}"
    d.mkdir(parents=True, exist_ok=True)
    for f in d.iterdir():
        f.unlink()
    return d


def _python() -> str:
    return os.path.realpath(sys.executable)


def run(bench: Bench, scenarios: list[Scenario], *, backend: str | None = None,
        timeout: float = 300.0, channels: dict[str, str] | None = None) -> list[ScenarioResult]:
    """Run ``scenarios`` in one bus session; raises UserError if no bus can be had.

    ``backend``: ``"host"`` (vcan made here, root), ``"uml"`` (one user-mode-linux boot),
    ``"channel"`` (the existing SocketCAN interfaces ``channels`` = {"vehicle": IF, "hil": IF},
    no root needed), ``"virtual"`` (python-can's virtual interface in this process,
    :mod:`.virtual`); default: host or uml, whichever works here (:func:`.vcan.backend`).
    """
    from . import uml, vcan

    if backend == "virtual":
        from . import nodes, virtual
        lib = nodes.build_library(bench.net, bench.emission, bench.workdir / "nodes")
        for i, sc in enumerate(scenarios):
            d = _fresh_run_dir(bench, i, sc)
            duration = sc.duration if sc.duration is not None else bench.road.duration
            virtual.run_one(bench, sc, d, _plant_file(bench, duration), lib, timeout)
        (bench.workdir / "backend.txt").write_text("virtual")
        return collect(bench, scenarios)
    if backend == "channel" and not channels:
        raise ValueError("backend 'channel' needs channels")
    backend = backend or vcan.backend()
    if backend is None:
        raise UserError(vcan.unavailable_reason())
    root = Path(__file__).resolve().parents[2]
    runs = []
    for i, sc in enumerate(scenarios):
        d = _fresh_run_dir(bench, i, sc)
        duration = sc.duration if sc.duration is not None else bench.road.duration
        runs.append({"scenario": asdict(sc), "dir": str(d), "plant": str(_plant_file(bench, duration))})
    spec = {"runs": runs, "ecu": str(bench.nodes.ecu), "drive": str(bench.nodes.drive),
            "dbc": str(bench.workdir / "suspension.dbc"), "harness_dbc": str(bench.workdir / "harness.dbc"),
            "params": bench.params.to_dict(), "net_options": _net_options(bench.net)}
    if backend == "host":
        buses = vcan.host_bus_names()
        names = list(buses)
        spec["buses"] = {"vehicle": names[0], "hil": names[1]}
    elif backend == "channel":
        spec["buses"] = {"vehicle": channels["vehicle"], "hil": channels["hil"]}
    else:
        spec["buses"] = dict(BUSES)
    spec_path = bench.workdir / "spec.json"
    spec_path.write_text(json.dumps(spec, indent=1))
    cmd = f"{shlex.quote(_python())} -m codegen.canbus.scenario {shlex.quote(str(spec_path))}"
    env = {"PYTHONPATH": str(root), "HOME": str(bench.workdir), "MPLBACKEND": "Agg",
           "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    # the plant's float operations must round like the host's in-process reference: same BLAS kernel
    if "OPENBLAS_CORETYPE" in os.environ:
        env["OPENBLAS_CORETYPE"] = os.environ["OPENBLAS_CORETYPE"]
    if backend == "uml":
        res = uml.run(cmd, env=env, timeout=timeout)
        if res.timed_out:
            raise UserError(f"the vcan scenario did not finish within {timeout:g} s (user-mode-linux "
                            f"killed); last output: {res.output[-300:]!r}")
        if res.returncode != 0:
            raise RuntimeError(f"vcan scenario failed inside user-mode-linux (exit {res.returncode}):\n"
                               f"{res.output[-3000:]}\n--- console ---\n{res.console[-1500:]}")
    else:
        if backend == "host" and not vcan.create_host_buses(buses):
            raise UserError("cannot create host vcan interfaces (needs root and the vcan module)")
        try:
            r = _run_host(shlex.split(cmd), {**os.environ, **env}, timeout)
        finally:
            if backend == "host":
                vcan.delete_host_buses(buses)
        if r.returncode != 0:
            raise RuntimeError(f"vcan scenario failed (exit {r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    (bench.workdir / "backend.txt").write_text(backend)
    return collect(bench, scenarios)


def _run_host(argv: list[str], env: dict, timeout: float) -> subprocess.CompletedProcess:
    """Run the session script on this host in its own process group: on timeout or interruption
    the whole group (plant, nodes, candump) is killed, and the reaper kills it if we die."""
    from . import reaper

    p = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    reaper.watch_group(p.pid)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        raise UserError(f"the bus scenario did not finish within {timeout:g} s (killed)") from None
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        p.wait()
        reaper.unwatch_group(p.pid)
    return subprocess.CompletedProcess(argv, p.returncode, out, err)


def collect(bench: Bench, scenarios: list[Scenario]) -> list[ScenarioResult]:
    """Read the results of an earlier :func:`run` of the same scenarios from ``bench.workdir``."""
    backend = (bench.workdir / "backend.txt").read_text().strip()
    return [_collect(bench, sc, bench.workdir / f"run-{i:02d}-{sc.name}", backend)
            for i, sc in enumerate(scenarios)]


def _net_options(net) -> dict:
    return {k: getattr(net, k) for k in ("cmd_timeout_cycles", "sensor_hold_cycles", "recover_cycles",
                                         "max_delta_counter", "stroke_span")}


def sim_result(params, road, arrays: dict, label: str):
    """A :class:`codegen.simulate.SimResult` from the plant node's arrays (same post-processing as
    :func:`codegen.simulate.simulate`)."""
    from .. import energy as E
    from ..simulate import SimResult

    out_x, out_u = arrays["out_x"], arrays["out_u"]
    m_sub = int(arrays["m_sub"])
    n_lower = out_u.size
    ts_l = 1.0 / params.sampling.rate_lower
    h = ts_l / m_sub
    n = n_lower * m_sub
    t = np.arange(n + 1) * h
    w = arrays["w"][:n]
    x_all = np.vstack([np.zeros((1, 5)), out_x])
    U_pts = np.repeat(out_u, m_sub)
    iref_pts = np.repeat(arrays["out_iref"], m_sub)
    z = np.column_stack([x_all[:-1], U_pts, w])
    F7 = E.plant_generator(params, False)
    Wq = E.quadrature_matrices(F7, E.power_forms(params), h)
    return SimResult(params=params, road=road, label=label, t=t, states=x_all[:, :4].copy(),
                     current=x_all[:, 4].copy(), voltage=np.append(U_pts, U_pts[-1]),
                     i_ref=np.append(iref_pts, iref_pts[-1]), road_velocity=np.append(w, w[-1]),
                     lower_i_ref=arrays["out_iref"], lower_i_meas=arrays["out_imeas"], lower_u=out_u,
                     ts_lower=ts_l, ts_upper=1.0 / params.sampling.rate_upper, substeps=m_sub,
                     open_circuit=False, engine="vcan", step_energy=E.step_energies(z, Wq),
                     tracks_reference=True)


def _collect(bench: Bench, sc: Scenario, d: Path, backend: str) -> ScenarioResult:
    arr = dict(np.load(d / "plant_out.npz"))
    plant = arr
    info = json.loads((d / "info.json").read_text())
    sim = sim_result(bench.params, bench.road, arr, f"{bench.scheme} over vcan")
    rt = {k: plant[k] for k in ("latency_s", "overrun", "late_start_s", "missed", "slips") if k in plant}
    log = d / "candump.log"
    return ScenarioResult(scenario=sc, sim=sim, ecu=info["ecu"], drive=info["drive"],
                          log=log if log.exists() else None, wall_s=info["wall_s"], rt=rt,
                          applied_mode=arr["out_mode"], applied_flags=arr["out_flags"], backend=backend,
                          prediction_error=arr["prediction_error"])


# ---- inside the vcan session ---------------------------------------------------------------------

def _start_node(argv: list[str]) -> subprocess.Popen:
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    if line.strip() != "ready":
        p.kill()
        err = p.stderr.read()
        raise RuntimeError(f"{argv[0]} did not start: {line!r} {err[-500:]}")
    return p


def _stop(p: subprocess.Popen, timeout: float = 10.0) -> int:
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return -9


def _receivers(iface: str) -> int:
    """Raw-socket receivers of ``iface`` without filters (/proc/net/can/rcvlist_all)."""
    try:
        text = Path("/proc/net/can/rcvlist_all").read_text()
    except OSError:
        return 0
    return sum(1 for line in text.splitlines() if line.split()[:1] == [iface])


def _run_one(spec: dict, r: dict) -> None:
    import cantools

    from .plant_node import Faults, PlantNode

    sc = r["scenario"]
    d = Path(r["dir"])
    buses = spec["buses"]
    pl = np.load(r["plant"])

    from ..params import from_dict
    from . import dbc as D
    net = D.network(from_dict(spec["params"]), **spec["net_options"])
    db = cantools.database.load_file(spec["dbc"])
    db.add_dbc_file(spec["harness_dbc"])
    procs = []
    dump = None
    recorder = None
    if sc["candump"] and shutil.which("candump") is None:
        # a host without can-utils (--channel): python-can records the vehicle bus instead
        import can
        rbus = can.Bus(interface="socketcan", channel=buses["vehicle"], receive_own_messages=False)
        rlog = can.Logger(str(d / "candump.log"))
        recorder = (rbus, rlog, can.Notifier(rbus, [rlog], timeout=0.1))
    elif sc["candump"]:
        before = _receivers(buses["vehicle"])
        # why nice -15 in lock-step: the log must be complete; candump reads one frame per system
        # call and, at equal priority, falls behind the batched loop until its queue overflows. In
        # real time the loop leaves idle time, and a prioritised candump would delay the nodes.
        nice = [] if sc["realtime"] else ["nice", "-n", "-15"]
        dump = subprocess.Popen([*nice, "candump", "-L", "-r", "16777216", buses["vehicle"]],
                                stdout=open(d / "candump.log", "w"), stderr=subprocess.DEVNULL)
        # candump prints no readiness signal: wait until its socket shows in the kernel's
        # receive list, so the log starts with the first frame of the scenario
        deadline = time.monotonic() + 10.0
        while _receivers(buses["vehicle"]) <= before:
            if time.monotonic() > deadline or dump.poll() is not None:
                raise RuntimeError("candump did not start")
            time.sleep(0.01)
    rt_flag = ["--realtime"] if sc["realtime"] else []
    ecu_argv = [spec["ecu"], "--bus", buses["vehicle"], "--report", str(d / "ecu.json"), *rt_flag]
    if sc["regen"]:
        ecu_argv.append("--regen")
    if sc["suppress_cmd"]:
        a, b = sc["suppress_cmd"]
        ecu_argv += ["--suppress-tx", f"{a}:{b}"]
    drive_argv = [spec["drive"], "--bus", buses["vehicle"], "--hil", buses["hil"], "--report",
                  str(d / "drive.json"), *rt_flag]
    plant = None
    try:
        procs.append(_start_node(ecu_argv))
        procs.append(_start_node(drive_argv))
        replay = any(kind == "replay" for items in sc["inject_command"].values() for _, _, kind in items)
        if sc["realtime"]:
            listen = ("MotorCommand",)
        else:
            listen = ("MotorCommand",) if replay else ("SimEnd",)   # SimEnd: own frame, never received
        plant = PlantNode(net, db, buses["vehicle"], buses["hil"], pl["Phi"], pl["Gu"], pl["Gw"],
                          pl["w"], int(pl["n_lower"]), int(pl["m_sub"]), float(pl["u_bus"]), listen=listen,
                          batch=sc.get("plant_batch"))
        faults = Faults(drop_sensor=[tuple(x) for x in sc["drop_sensor"]],
                        inject_sensor={int(k): v for k, v in sc["inject_sensor"].items()},
                        inject_command={int(k): v for k, v in sc["inject_command"].items()})
        t0 = time.perf_counter()
        if sc["realtime"]:
            plant.run_realtime(faults)
        else:
            plant.run_lockstep(faults)
        wall = time.perf_counter() - t0
        plant.end()
        codes = [_stop(p) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        if plant is not None:
            plant.close()
        if dump is not None:
            time.sleep(0.05)
            dump.send_signal(signal.SIGINT)
            _stop(dump, 5.0)
        if recorder is not None:
            time.sleep(0.05)
            recorder[2].stop()
            recorder[1].stop()
            recorder[0].shutdown()
    extra = {k: v for k, v in plant.rt.items()}
    np.savez(d / "plant_out.npz", out_x=plant.out_x, out_u=plant.out_u, out_iref=plant.out_iref,
             out_imeas=plant.out_imeas, out_mode=plant.out_mode, out_flags=plant.out_flags,
             w=pl["w"], m_sub=pl["m_sub"], prediction_error=plant.prediction_error, **extra)
    info = {"ecu": json.loads((d / "ecu.json").read_text()), "drive": json.loads((d / "drive.json").read_text()),
            "exit_codes": codes, "wall_s": wall}
    (d / "info.json").write_text(json.dumps(info))
    if any(c != 0 for c in codes):
        raise RuntimeError(f"node exit codes {codes}: {info}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    spec = json.loads(Path(argv[0]).read_text())
    for r in spec["runs"]:
        _run_one(spec, r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
