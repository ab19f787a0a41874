"""The whole bus demo in one process on python-can's ``virtual`` interface (no vcan needed).

Where SocketCAN is missing (macOS, Windows, containers without the vcan module) the scenarios
still run: the plant node (:class:`.plant_node.PlantNode`, public python-can API), the generated
ECU and drive logic (the C of ``susp_step.c``, through ctypes: :mod:`.cnodes`) each on their own
``can.Bus(interface="virtual")``, in threads of this process, and a recorder bus that logs every
vehicle frame with python-can's writer (``can.Logger``, candump format). The lock-step protocol
fixes the order of the vehicle frames, so the log equals the vcan run's frame for frame (IDs and
payloads; timestamps differ).

:func:`run_one` writes the same files as a vcan session (``plant_out.npz``, ``info.json``,
``ecu.json``, ``drive.json``, ``candump.log``), so :func:`.scenario.collect` reads them unchanged
(:func:`.scenario.run` with ``backend="virtual"`` drives it).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

VEHICLE, HIL = "vcan0", "vcan1"      # virtual channel names (as inside the vcan session)


def _channels(tag: str) -> tuple[str, str]:
    return (f"{VEHICLE}", f"{HIL}") if not tag else (f"{VEHICLE}-{tag}", f"{HIL}-{tag}")


def run_one(bench, sc, d: Path, plant_file: Path, lib_path: Path, timeout: float, tag: str = "") -> None:
    """Run scenario ``sc`` of ``bench`` on virtual buses; write its files into ``d``.

    ``plant_file``: the plant's data (``.npz`` of :func:`.scenario.plant_arrays`); ``lib_path``:
    the node library (:func:`.nodes.build_library`); ``timeout``: s, bound of every wait."""
    import can
    import cantools

    from . import cnodes
    from .plant_node import Faults, PlantNode

    net = bench.net
    pl = np.load(plant_file)
    db = cantools.database.load_file(str(bench.workdir / "suspension.dbc"))
    db.add_dbc_file(str(bench.workdir / "harness.dbc"))
    lib = cnodes.NodeLibrary(lib_path)
    veh, hil = _channels(tag)
    stop = threading.Event()
    opened = []

    def bus(channel, **kw):
        b = can.Bus(interface="virtual", channel=channel, receive_own_messages=False, **kw)
        opened.append(b)
        return b

    reports: dict[str, dict] = {}
    errors: list[BaseException] = []
    recorder = logger = notifier = None
    plant = None
    threads = []
    try:
        if sc.candump:
            recorder = bus(veh)
            logger = can.Logger(str(d / "candump.log"))
            notifier = can.Notifier(recorder, [logger], timeout=0.1)
        ecu_bus = bus(veh, can_filters=None)
        drive_veh, drive_hil = bus(veh), bus(hil, fd=True)
        # every node's bus exists before the plant sends its first frame (virtual buses only
        # receive what is sent after they are made)

        def serve(name, fn, *args, **kw):
            try:
                reports[name] = fn(lib, *args, stop=stop, idle_timeout_s=timeout, **kw)
            except BaseException as e:  # noqa: BLE001 - reported by the main thread
                errors.append(e)
                stop.set()

        threads = [threading.Thread(target=serve, name="susp-ecu", daemon=True,
                                    args=("ecu", cnodes.run_ecu, ecu_bus),
                                    kwargs={"regen": sc.regen, "realtime": sc.realtime,
                                            "suppress": tuple(sc.suppress_cmd) if sc.suppress_cmd else None,
                                            "cycle_s": net.cycle_s}),
                   threading.Thread(target=serve, name="susp-drive", daemon=True,
                                    args=("drive", cnodes.run_drive, drive_veh, drive_hil),
                                    kwargs={"realtime": sc.realtime})]
        for t in threads:
            t.start()
        replay = any(kind == "replay" for items in sc.inject_command.values() for _, _, kind in items)
        listen = ("MotorCommand",) if (sc.realtime or replay) else ("SimEnd",)
        plant = PlantNode(net, db, veh, hil, pl["Phi"], pl["Gu"], pl["Gw"], pl["w"], int(pl["n_lower"]),
                          int(pl["m_sub"]), float(pl["u_bus"]), listen=listen, interface="virtual",
                          timeout_s=min(timeout, 30.0))
        faults = Faults(drop_sensor=[tuple(x) for x in sc.drop_sensor],
                        inject_sensor={int(k): v for k, v in sc.inject_sensor.items()},
                        inject_command={int(k): v for k, v in sc.inject_command.items()})
        t0 = time.perf_counter()
        if sc.realtime:
            plant.run_realtime(faults)
        else:
            plant.run_lockstep(faults)
        wall = time.perf_counter() - t0
        plant.end()
        for t in threads:
            t.join(timeout=10.0)
        if errors:
            raise errors[0]
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=5.0)
        if notifier is not None:
            time.sleep(0.05)
            notifier.stop()
        if logger is not None:
            logger.stop()
        if plant is not None:
            plant.close()
        for b in opened:
            b.shutdown()
    codes = [reports.get(n, {}).get("exit_code", -1) for n in ("ecu", "drive")]
    for n in ("ecu", "drive"):
        rep = {k: v for k, v in reports.get(n, {}).items() if k != "exit_code"}
        (d / f"{n}.json").write_text(json.dumps(rep) + "\n")
    np.savez(d / "plant_out.npz", out_x=plant.out_x, out_u=plant.out_u, out_iref=plant.out_iref,
             out_imeas=plant.out_imeas, out_mode=plant.out_mode, out_flags=plant.out_flags,
             w=pl["w"], m_sub=pl["m_sub"], prediction_error=plant.prediction_error, **plant.rt)
    info = {"ecu": json.loads((d / "ecu.json").read_text()), "drive": json.loads((d / "drive.json").read_text()),
            "exit_codes": codes, "wall_s": wall}
    (d / "info.json").write_text(json.dumps(info))
    if any(c != 0 for c in codes):
        raise RuntimeError(f"node exit codes {codes}: {info}")
