"""The generated ECU and motor-drive logic on any python-can bus, through ctypes.

The node logic is the generated C (``susp_step.c`` over ``susp_nodes.c`` and the frame C), built
into one shared library by :func:`.nodes.build_library`; this module only moves python-can
``Message`` objects in and out of its step functions, so the SocketCAN executables and these
runners apply the same code to the same frames. Used where the SocketCAN executables cannot run:
python-can's ``virtual`` interface (``can-demo --bus virtual``: everything in one process),
``udp_multicast``, vendor interfaces (``can-node ecu|drive --bus ...``).

Runners: :func:`run_ecu` (one bus) and :func:`run_drive` (vehicle bus and bench link: the frames
of both buses reach one queue through a python-can ``Notifier`` per bus; the lock-step protocol
makes the result independent of how the two buses interleave, see ``susp_step.h``).
"""

from __future__ import annotations

import ctypes
import json
import queue
import threading
import time
from pathlib import Path

EFF_FLAG = 0x80000000
STEP_END = -1
STEP_PROTOCOL = -2
BUS_VEHICLE, BUS_HIL = 0, 1
OUT_MAX = 16          # >= SUSP_STEP_OUT_MAX of any network (1 + actuate parts)


class Frame(ctypes.Structure):
    """``susp_frame_t`` of susp_step.h."""

    _fields_ = [("id", ctypes.c_uint32), ("len", ctypes.c_uint8), ("fd", ctypes.c_uint8),
                ("bus", ctypes.c_uint8), ("pad", ctypes.c_uint8), ("data", ctypes.c_uint8 * 64)]


class NodeLibrary:
    """The shared library of the node logic, with its step functions typed."""

    def __init__(self, path: str | Path):
        L = ctypes.CDLL(str(path))
        vp, fp = ctypes.c_void_p, ctypes.POINTER(Frame)
        L.susp_ecu_node_size.restype = ctypes.c_size_t
        L.susp_drive_node_size.restype = ctypes.c_size_t
        L.susp_ecu_node_init.argtypes = [vp, ctypes.c_uint8, ctypes.c_int, ctypes.c_int64, ctypes.c_int64]
        L.susp_ecu_node_rx.argtypes = [vp, fp, fp]
        L.susp_ecu_node_cycle.argtypes = [vp, fp]
        L.susp_ecu_node_cycles.argtypes = [vp]
        L.susp_ecu_node_cycles.restype = ctypes.c_uint32
        L.susp_ecu_node_report.argtypes = [vp, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_size_t]
        L.susp_drive_node_init.argtypes = [vp, ctypes.c_int]
        L.susp_drive_node_rx.argtypes = [vp, fp, fp]
        L.susp_drive_node_report.argtypes = [vp, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_size_t]
        self.lib = L


def _frame_in(msg, bus: int) -> Frame:
    f = Frame()
    f.id = msg.arbitration_id | (EFF_FLAG if msg.is_extended_id else 0)
    data = bytes(msg.data)[:64]
    f.len = len(data)
    f.fd = 1 if msg.is_fd else 0
    f.bus = bus
    ctypes.memmove(f.data, data, len(data))
    return f


def _message(f: Frame):
    import can
    return can.Message(arbitration_id=f.id & ~EFF_FLAG & 0x1FFFFFFF, is_extended_id=bool(f.id & EFF_FLAG),
                       data=bytes(f.data[:f.len]), is_fd=bool(f.fd))


class _Node:
    size_fn = ""
    report_fn = ""

    def __init__(self, lib: NodeLibrary):
        self.L = lib.lib
        self.state = ctypes.create_string_buffer(int(getattr(self.L, self.size_fn)()))
        self.out = (Frame * OUT_MAX)()

    def _outputs(self, n: int) -> list[tuple[int, object]]:
        return [(int(self.out[i].bus), _message(self.out[i])) for i in range(n)]

    def report(self, why: str) -> dict:
        buf = ctypes.create_string_buffer(4096)
        n = getattr(self.L, self.report_fn)(self.state, why.encode(), buf, len(buf))
        if n < 0:
            raise RuntimeError("node report does not fit its buffer")
        return json.loads(buf.value.decode())


class EcuLogic(_Node):
    """The suspension ECU's step functions (``susp_ecu_node_*``)."""

    size_fn, report_fn = "susp_ecu_node_size", "susp_ecu_node_report"

    def __init__(self, lib: NodeLibrary, *, regen: bool = False, realtime: bool = False,
                 suppress: tuple[int, int] | None = None):
        super().__init__(lib)
        a, b = suppress if suppress else (-1, -2)
        self.L.susp_ecu_node_init(self.state, 1 if regen else 0, 1 if realtime else 0, a, b)

    def rx(self, msg) -> list[tuple[int, object]] | None:
        """Frames to send for one received vehicle frame; None on SimEnd."""
        n = self.L.susp_ecu_node_rx(self.state, ctypes.byref(_frame_in(msg, BUS_VEHICLE)), self.out)
        return None if n == STEP_END else self._outputs(n)

    def cycle(self) -> list[tuple[int, object]]:
        return self._outputs(self.L.susp_ecu_node_cycle(self.state, self.out))

    @property
    def cycles(self) -> int:
        return int(self.L.susp_ecu_node_cycles(self.state))


class DriveLogic(_Node):
    """The motor drive's step functions (``susp_drive_node_*``)."""

    size_fn, report_fn = "susp_drive_node_size", "susp_drive_node_report"

    def __init__(self, lib: NodeLibrary, *, realtime: bool = False):
        super().__init__(lib)
        self.L.susp_drive_node_init(self.state, 1 if realtime else 0)

    def rx(self, msg, bus: int) -> list[tuple[int, object]] | None:
        """Frames to send for one received frame of ``bus``; None on SimEnd; RuntimeError on a
        bench-link protocol error."""
        n = self.L.susp_drive_node_rx(self.state, ctypes.byref(_frame_in(msg, bus)), self.out)
        if n == STEP_END:
            return None
        if n == STEP_PROTOCOL:
            raise RuntimeError("bench protocol error")
        return self._outputs(n)


def run_ecu(lib: NodeLibrary, bus, *, regen: bool = False, realtime: bool = False,
            suppress: tuple[int, int] | None = None, cycle_s: float = 1e-3, idle_timeout_s: float = 10.0,
            stop: threading.Event | None = None, ready=None) -> dict:
    """Serve the ECU on the python-can ``bus`` until SimEnd (or the idle timeout); its report.

    Real time: without a sensor frame the cycle runs 1.5 periods after the last one (as the
    SocketCAN executable)."""
    ecu = EcuLogic(lib, regen=regen, realtime=realtime, suppress=suppress)
    if ready is not None:
        ready()
    last_activity = time.monotonic()
    next_deadline = None
    while stop is None or not stop.is_set():
        wait = 0.5
        if realtime and next_deadline is not None:
            wait = max(0.0, next_deadline - time.monotonic())
        msg = bus.recv(wait)
        now = time.monotonic()
        if msg is None:
            if realtime and next_deadline is not None and now >= next_deadline:
                out = ecu.cycle()
                next_deadline = time.monotonic() + 1.5 * cycle_s
            elif now - last_activity > idle_timeout_s:
                return ecu.report("idle timeout") | {"exit_code": 3}
            else:
                continue
        else:
            last_activity = now
            before = ecu.cycles
            out = ecu.rx(msg)
            if out is None:
                return ecu.report("end") | {"exit_code": 0}
            if realtime and ecu.cycles != before:
                next_deadline = time.monotonic() + 1.5 * cycle_s
        for _, m in out:
            bus.send(m)
    return ecu.report("stopped") | {"exit_code": 1}


class _Tagger:
    """python-can Listener that queues (bus role, message)."""

    def __init__(self, q: queue.Queue, role: int):
        self.q, self.role = q, role

    def __call__(self, msg) -> None:
        self.q.put((self.role, msg))

    def on_message_received(self, msg) -> None:
        self.q.put((self.role, msg))

    def stop(self) -> None:
        pass

    def on_error(self, exc) -> None:
        self.q.put((-1, exc))


def run_drive(lib: NodeLibrary, vehicle, hil, *, realtime: bool = False, idle_timeout_s: float = 10.0,
              stop: threading.Event | None = None, ready=None) -> dict:
    """Serve the motor drive on the python-can buses ``vehicle`` and ``hil`` until SimEnd."""
    import can
    drive = DriveLogic(lib, realtime=realtime)
    q: queue.Queue = queue.Queue()
    notifiers = [can.Notifier(vehicle, [_Tagger(q, BUS_VEHICLE)], timeout=0.1),
                 can.Notifier(hil, [_Tagger(q, BUS_HIL)], timeout=0.1)]
    buses = {BUS_VEHICLE: vehicle, BUS_HIL: hil}
    try:
        if ready is not None:
            ready()
        last_activity = time.monotonic()
        while stop is None or not stop.is_set():
            try:
                role, msg = q.get(timeout=0.5)
            except queue.Empty:
                if time.monotonic() - last_activity > idle_timeout_s:
                    return drive.report("idle timeout") | {"exit_code": 3}
                continue
            if role < 0:
                return drive.report("socket error") | {"exit_code": 4, "error": str(msg)}
            last_activity = time.monotonic()
            try:
                out = drive.rx(msg, role)
            except RuntimeError:
                return drive.report("bench protocol error") | {"exit_code": 5}
            if out is None:
                return drive.report("end") | {"exit_code": 0}
            for b, m in out:
                buses[b].send(m)
        return drive.report("stopped") | {"exit_code": 1}
    finally:
        for n in notifiers:
            n.stop()
