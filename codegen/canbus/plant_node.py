"""The plant node: quarter car + motor electrics on the bus (python-can, any interface).

It plays three roles of the simulation bench:

- the car and motor (exact discretization of :func:`codegen.simulate._plant_matrices`, the same
  matrices and the same float operations as the in-process loop :func:`codegen.simulate.simulate`);
- the SENSOR ECU: one SuspSensor frame (E2E protected) per upper cycle on the vehicle bus;
- the drive's power stage on the bench link (``susp_hil.h``, CAN FD): once per cycle the plant
  sends the response of the drive's inputs (current, suspension velocity) with zero voltage over
  the cycle, having sent the Markov parameters from the voltage once; the drive runs its 10 kHz
  samples against them and returns the voltages; the plant integrates the cycle with those and
  checks the drive's inputs against its own integration (:attr:`PlantNode.prediction_error`,
  rounding only: the plant is linear). One exchange per cycle instead of one per sample.

Buses: two python-can buses made with the public API, ``can.Bus(interface=..., channel=...)``:
the vehicle bus (classic CAN) and the bench link (``fd=True``); ``interface`` is any python-can
interface (``socketcan``, ``virtual``, ``udp_multicast``, a vendor's). Frames are
``can.Message`` objects, sent with ``Bus.send`` and received with ``Bus.recv``.

Lock-step cycle k (deterministic): injected frames, the PowerSense of the cycle on the bench link,
then SuspSensor(k) -- or SimSyncA(k) when the scenario drops the sensor frame -- on the vehicle
bus. The ECU runs its cycle on the first valid sensor frame (or on SimSyncA) and sends
MotorCommand(k) and SimEcuDone(k); the drive, which has the PowerSense already, runs the cycle on
SimEcuDone(k) and sends MotorStatus(k) and PowerActuate(k). The vehicle frames travel on one bus,
so every receiver sees them in this order. Injected frames precede the genuine ones of the cycle;
"replay" repeats the genuine command of the previous cycle.

Socketcan lock-step fast path (``batch=True``): the same frames, but a cycle's bench-link and
vehicle frames leave in one ``sendmmsg`` and the PowerActuate parts arrive with one ``recvmmsg``
(:class:`.mmsg.BatchSocket`, our own raw socket, not python-can's). Why: under user-mode-linux a
system call costs ~70 us and python-can's ``send``/``recv`` make two to three each (time, select,
send/recv), about 1 ms more per cycle there (examples/can_demo.md has the figures).

Real time: the same frames without SimSync*, paced by the wall clock at the upper rate; the plant
sends SuspSensor, waits for the cycle's MotorCommand at most ``command_budget`` of the period
(else a deadline miss: the drive keeps its previous reference), then exchanges the cycle's
PowerSense / PowerActuate (see :meth:`PlantNode.run_realtime`).
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field

import numpy as np

from . import e2e
from .dbc import Network
from .frames import encode_raw
from .mmsg import BatchSocket, canfd_frame
from .nodes import HIL, HIL_PART_LEN, hil_parts, hil_stream_bytes

MODEL_CYCLE = 0xFFFFFFFF


def cycle_maps(Phi, Gu, Gw, m_sub: int, n_sub: int):
    """Linear maps of one upper cycle of the bench link (``susp_hil.h``).

    The drive's inputs at the start of current-loop sample j of a cycle, y_j = (i_meas [A],
    v [m/s] = body - wheel velocity), are ``y = F s0 + W w + T u``.

    Parameters
    ----------
    Phi, Gu, Gw : plant substep matrices (n, n), (n,), (n,) of ``codegen.simulate._plant_matrices``
        (state: stroke, body velocity, tyre deflection, wheel velocity, motor current, ...).
    m_sub : plant substeps per current-loop sample (the voltage is held over them).
    n_sub : current-loop samples per upper cycle (N).

    Returns
    -------
    F : (N, 2, n), response to the state s0 at the start of the cycle.
    W : (N, 2, N m_sub), response to the road inputs w of the cycle's substeps.
    markov : (N - 1, 2), response at lag l = 1..N-1 to one sample's voltage (A/V, m/s/V).
    T : (N, 2, N), lower-triangular Toeplitz of ``markov``: response to the voltages u (V).
    """
    M, N = m_sub, n_sub
    n = Phi.shape[0]
    C = np.zeros((2, n))
    C[0, 4] = 1.0                    # motor current
    C[1, 1], C[1, 3] = 1.0, -1.0     # suspension velocity: body - wheel
    P = [np.eye(n)]
    for _ in range(N * M):
        P.append(Phi @ P[-1])
    Bu = sum(P[m] @ Gu for m in range(M))          # a sample's voltage, held over M substeps
    F = np.stack([C @ P[j * M] for j in range(N)])
    W = np.zeros((N, 2, N * M))
    for j in range(N):
        for q in range(j * M):
            W[j, :, q] = C @ (P[j * M - 1 - q] @ Gw)
    markov = np.array([C @ (P[(l - 1) * M] @ Bu) for l in range(1, N)]).reshape(N - 1, 2)
    T = np.zeros((N, 2, N))
    for j in range(N):
        for i in range(j):
            T[j, :, i] = markov[j - 1 - i]
    return F, W, markov, T


@dataclass
class Faults:
    """Fault schedule of one scenario (cycles are 0-based upper cycles).

    drop_sensor : [(first, last)] cycles without a SuspSensor frame.
    inject_sensor / inject_command : {cycle: [(id, data hex, kind)]} frames the bench adds to the
        vehicle bus before the cycle's sensor frame (sensor-phase frames first); ``kind`` "replay" sends a copy of
        the previous cycle's genuine MotorCommand (data ignored).
    """

    drop_sensor: list = field(default_factory=list)
    inject_sensor: dict = field(default_factory=dict)
    inject_command: dict = field(default_factory=dict)

    def sensor_dropped(self, k: int) -> bool:
        return any(a <= k <= b for a, b in self.drop_sensor)


class PlantNode:
    """State and buses of the plant; :meth:`run_lockstep` / :meth:`run_realtime` fill the arrays.

    Parameters
    ----------
    vehicle_bus, hil_bus : python-can channels of the vehicle bus and of the bench link.
    interface : python-can interface name (as ``can.Bus(interface=...)``).
    batch : socketcan only: the lock-step fast path (:class:`.mmsg.BatchSocket`); None picks it
        for ``socketcan``.
    bus_kwargs : further keyword arguments of ``can.Bus`` (e.g. a vendor interface's bitrate).
    """

    def __init__(self, net: Network, db, vehicle_bus: str, hil_bus: str, Phi, Gu, Gw, w,
                 n_lower: int, m_sub: int, u_bus: float, timeout_s: float = 10.0,
                 listen: tuple[str, ...] | None = None, *, interface: str = "socketcan",
                 batch: bool | None = None, bus_kwargs: dict | None = None):
        import can
        self.net = net
        self.db = db
        ratio = net.substeps
        self.ratio = ratio
        self.Phi, self.Gu, self.Gw, self.w = Phi, Gu, Gw, w
        self.n_lower, self.m_sub = n_lower, m_sub
        self.n_cycles = -(-n_lower // ratio)
        self.u_bus = float(u_bus)
        self.timeout_s = timeout_s
        self.interface = interface
        names = listen or ("MotorCommand", "MotorStatus", "SimEcuDone")
        ids = [net.message(n).frame_id for n in names]
        kw = dict(bus_kwargs or {})
        self.bus = can.Bus(interface=interface, channel=vehicle_bus, receive_own_messages=False,
                           can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids], **kw)
        self.batch = (interface == "socketcan") if batch is None else bool(batch)
        self.link = None
        self.hil = None
        try:
            if self.batch:
                import socket
                self.link = BatchSocket([HIL["actuate_id"]], timeout_s)
                self.if_vehicle = socket.if_nametoindex(vehicle_bus)
                self.if_hil = socket.if_nametoindex(hil_bus)
            else:
                self.hil = can.Bus(interface=interface, channel=hil_bus, fd=True, receive_own_messages=False,
                                   can_filters=[{"can_id": HIL["actuate_id"], "can_mask": 0x7FF,
                                                 "extended": False}], **kw)
        except BaseException:
            self.bus.shutdown()          # the vehicle bus is open: leave nothing half made
            if self.link is not None:
                self.link.close()
            raise
        self._prediction_maps()
        self.sensor_msg = db.get_message_by_name("SuspSensor")
        sm = net.message("SuspSensor")
        self.sig_stroke, self.sig_vel = sm.signal("Stroke"), sm.signal("BodyVelocity")
        self.sensor_data_id = sm.data_id
        self.ids = {n: net.message(n).frame_id for n in
                    ("SuspSensor", "MotorCommand", "MotorStatus", "SimSyncA", "SimEcuDone", "SimEnd")}
        self.sensor_counter = 0
        n = n_lower * m_sub
        self.out_x = np.empty((n, 5))
        self.out_u = np.empty(n_lower)
        self.out_iref = np.empty(n_lower)       # reference the drive applied
        self.out_imeas = np.empty(n_lower)
        self.out_mode = np.zeros(n_lower, dtype=np.uint8)
        self.out_flags = np.zeros(n_lower, dtype=np.uint8)
        self.s = np.zeros(Phi.shape[0])
        self.rt: dict = {}
        self.prediction_error = np.zeros(2)    # max |drive input - plant|: A, m/s

    def _prediction_maps(self) -> None:
        F, W, self.markov, self.T = cycle_maps(self.Phi, self.Gu, self.Gw, self.m_sub, self.ratio)
        self.F2 = F.reshape(2 * self.ratio, -1)      # (2N, n), rows i_0, v_0, i_1, ...
        self.W2 = W.reshape(2 * self.ratio, -1)      # (2N, N m_sub)

    @staticmethod
    def _payloads(cycle: int, stream: bytes, mode: int = 0) -> list[bytes]:
        """64-byte bench-link payloads of ``stream``: header (cycle, part, mode) + a chunk each."""
        body = HIL_PART_LEN
        return [struct.pack("<IBBH", cycle & 0xFFFFFFFF, p, mode, 0) + stream[p * body:(p + 1) * body]
                + bytes(body - len(stream[p * body:(p + 1) * body])) for p in range(hil_parts(len(stream)))]

    @staticmethod
    def _parts(can_id: int, cycle: int, stream: bytes, mode: int = 0) -> list[bytes]:
        """``struct canfd_frame`` bytes of :meth:`_payloads` (the batch path's layout)."""
        return [canfd_frame(can_id, d) for d in PlantNode._payloads(cycle, stream, mode)]

    def _hil_messages(self, can_id: int, cycle: int, stream: bytes) -> list:
        import can
        return [can.Message(arbitration_id=can_id, data=d, is_fd=True, is_extended_id=False)
                for d in self._payloads(cycle, stream)]

    def _model_messages(self) -> list:
        m = self.markov
        stream = struct.pack(f"<{2 * len(m)}d", *m[:, 0], *m[:, 1])
        return self._hil_messages(HIL["model_id"], MODEL_CYCLE, stream)

    def _free_response(self, k: int) -> np.ndarray:
        """(N, 2): drive inputs of cycle k with zero voltage."""
        N, M = self.ratio, self.m_sub
        base = k * N * M
        win = self.w[base:base + N * M]
        if win.size < N * M:
            win = np.concatenate([win, np.zeros(N * M - win.size)])
        return (self.F2 @ self.s + self.W2 @ win).reshape(N, 2)

    def _sense_messages(self, k: int, y_free: np.ndarray) -> list:
        stream = struct.pack(f"<{2 * self.ratio + 1}d", *y_free[:, 0], *y_free[:, 1], self.u_bus)
        return self._hil_messages(HIL["sense_id"], k, stream)

    # ---- frames ----------------------------------------------------------------------------------
    @staticmethod
    def _raw(msg) -> bytes:
        """Kernel layout (``struct can_frame`` / ``canfd_frame``) of a python-can Message, for the
        batch path (our own packing, field by field from the Message's public attributes)."""
        ident = msg.arbitration_id | (0x80000000 if msg.is_extended_id else 0)
        if msg.is_fd:
            return struct.pack("=IBBBB64s", ident, len(msg.data), 0, 0, 0, bytes(msg.data))
        return struct.pack("=IB3x8s", ident, len(msg.data), bytes(msg.data))

    def _send_cycle(self, hil_msgs: list, vehicle_msgs: list) -> None:
        """The bench-link frames first (queued before the chain starts), then the vehicle frames."""
        if self.batch:
            self.link.send([(self.if_hil, self._raw(m)) for m in hil_msgs]
                           + [(self.if_vehicle, self._raw(m)) for m in vehicle_msgs])
            return
        for m in hil_msgs:
            self.hil.send(m)
        for m in vehicle_msgs:
            self.bus.send(m)

    def _send(self, frame_id: int, data: bytes) -> None:
        import can
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def _sensor_message(self):
        """The python-can Message of this cycle's SuspSensor frame (advances the alive counter)."""
        import can
        s = self.s
        raw = {"Crc": 0, "AliveCounter": self.sensor_counter,
               "Stroke": encode_raw(self.sig_stroke, s[0]), "BodyVelocity": encode_raw(self.sig_vel, s[1])}
        data = self.sensor_msg.encode(raw, scaling=False)
        msg = can.Message(arbitration_id=self.ids["SuspSensor"], is_extended_id=False,
                          data=e2e.protect(self.sensor_data_id, data, self.sensor_counter))
        self.sensor_counter = (self.sensor_counter + 1) % e2e.COUNTER_MODULO
        return msg

    def _inject(self, items, genuine: bytes | None) -> None:
        import can
        for frame_id, data_hex, kind in items:
            if kind == "replay":
                if genuine is None:
                    continue
                data = genuine
            else:
                data = bytes.fromhex(data_hex)
            self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=frame_id > 0x7FF))

    def _actuate_parts(self):
        """The PowerActuate payloads (64 bytes each) that arrived next; [] on timeout."""
        if self.batch:
            return [fr[8:72] for ifindex, _, fr in self.link.recv() if ifindex == self.if_hil]
        m = self.hil.recv(self.timeout_s)
        return [] if m is None else [bytes(m.data)]

    def _actuate(self, k: int) -> tuple[np.ndarray, float, int, bytes]:
        """Receive PowerActuate(k): (voltages (N,), latched i_ref, mode, flags (N bytes))."""
        N = self.ratio
        body = HIL_PART_LEN
        n_parts = hil_parts(hil_stream_bytes(N)["actuate"])
        parts: dict[int, bytes] = {}
        mode = 0
        while len(parts) < n_parts:
            got = self._actuate_parts()
            if not got:
                raise TimeoutError(f"no PowerActuate of cycle {k} within {self.timeout_s} s")
            for data in got:
                cyc, part, mode = struct.unpack_from("<IBB", data, 0)
                if cyc != (k & 0xFFFFFFFF) or part >= n_parts or part in parts:
                    raise RuntimeError(f"bench link out of step: got cycle {cyc} part {part}, expected {k}")
                parts[part] = data[8:8 + body]
        stream = b"".join(parts[p] for p in range(n_parts))
        u = np.frombuffer(stream, dtype="<f8", count=N)
        i_ref = struct.unpack_from("<d", stream, 8 * N)[0]
        return u, i_ref, mode, stream[8 * N + 8:9 * N + 8]

    def _apply(self, k: int, y_free: np.ndarray) -> None:
        """Receive the cycle's voltages and integrate its samples (plant steps included)."""
        u, i_ref, mode, flags = self._actuate(k)
        Phi, Gu, Gw, w, m_sub = self.Phi, self.Gu, self.Gw, self.w, self.m_sub
        s = self.s
        n_valid = min(self.ratio, self.n_lower - k * self.ratio)
        y_true = np.empty((n_valid, 2))
        for j in range(n_valid):
            kl = k * self.ratio + j
            i_meas = float(s[4])
            y_true[j] = i_meas, float(s[1] - s[3])
            U = float(u[j])
            self.out_u[kl], self.out_imeas[kl] = U, i_meas
            self.out_iref[kl] = 0.0 if flags[j] & 2 else i_ref    # regen clamp: reference dropped
            self.out_mode[kl], self.out_flags[kl] = mode, flags[j]
            base = kl * m_sub
            for m in range(m_sub):
                s = Phi @ s + (Gu * U + Gw * w[base + m])
                self.out_x[base + m] = s[:5]
        self.s = s
        # the drive's inputs (formula of susp_hil.h) against the plant's own integration
        y_pred = y_free[:n_valid] + (self.T[:n_valid] @ u)
        np.maximum(self.prediction_error, np.abs(y_pred - y_true).max(axis=0), out=self.prediction_error)

    def end(self) -> None:
        self._send(self.ids["SimEnd"], b"\0\0\0\0")

    def close(self) -> None:
        try:
            self.bus.shutdown()
        finally:
            if self.link is not None:
                self.link.close()
            if self.hil is not None:
                self.hil.shutdown()

    # ---- loops -----------------------------------------------------------------------------------
    def run_lockstep(self, faults: Faults) -> None:
        import can
        ids = self.ids
        last_cmd = None
        self._send_cycle(self._model_messages(), [])
        for k in range(self.n_cycles):
            if k in faults.inject_sensor:
                self._inject(faults.inject_sensor[k], None)
            if k in faults.inject_command:
                while (m := self.bus.recv(0.0)) is not None:   # commands of earlier cycles
                    if m.arbitration_id == ids["MotorCommand"]:
                        last_cmd = bytes(m.data)
                self._inject(faults.inject_command[k], last_cmd)
            y_free = self._free_response(k)
            if faults.sensor_dropped(k):
                vehicle = can.Message(arbitration_id=ids["SimSyncA"], is_extended_id=False,
                                      data=struct.pack("<I", k & 0xFFFFFFFF))
            else:
                vehicle = self._sensor_message()
            self._send_cycle(self._sense_messages(k, y_free), [vehicle])
            self._apply(k, y_free)

    def run_realtime(self, faults: Faults, command_budget: float = 0.6) -> None:
        """Wall-clock paced run; fills ``self.rt``.

        Cycle k starts at t0 + k T (or at once when the previous cycle overran). The plant sends
        SuspSensor, waits for the cycle's MotorCommand at most ``command_budget`` T after sending,
        then exchanges the cycle's PowerSense / PowerActuate and integrates it. ``latency_s``:
        sensor sent -> command received (NaN: none within the budget, the drive keeps its previous
        reference); ``missed``: no command within the budget or the cycle ended after its period
        (judged at the start of the next cycle); ``late_start_s``: start behind schedule;
        ``slips``: cycles that started more than a period late (the schedule is re-anchored there
        rather than run in a burst).

        The vehicle frames go through the python-can Bus (``send``, ``recv(timeout)``); under
        user-mode-linux each of those calls costs two to three system calls of ~70 us
        (examples/can_demo.md).
        """
        cmd_id = self.ids["MotorCommand"]
        bus = self.bus
        T = self.net.cycle_s
        n = self.n_cycles
        lat = np.full(n, np.nan)
        overrun = np.zeros(n, dtype=bool)
        late_start = np.zeros(n)
        self._send_cycle(self._model_messages(), [])
        t0 = time.monotonic() + 0.05
        slips = 0
        prev_end = None                  # (cycle, deadline) whose overrun the next clock read judges
        for k in range(n):
            t_k = t0 + k * T
            now = time.monotonic()
            if prev_end is not None:
                overrun[prev_end[0]] = now > prev_end[1]
            if now > t_k + T:            # a whole period behind: re-anchor instead of bursting
                t0 = now - k * T
                t_k = now
                slips += 1
                start = now
            elif now < t_k:
                time.sleep(t_k - now)
                start = time.monotonic()
            else:
                start = now
            while bus.recv(0.0) is not None:   # stale commands (ECU timer cycles): drop them
                pass
            late_start[k] = start - t_k
            dropped = faults.sensor_dropped(k)
            if not dropped:
                bus.send(self._sensor_message())
            if k in faults.inject_sensor:
                self._inject(faults.inject_sensor[k], None)
            if not dropped:
                left = command_budget * T
                deadline = start + left
                while left > 0:
                    msg = bus.recv(left)
                    now = time.monotonic()
                    if msg is None:
                        break
                    if msg.arbitration_id == cmd_id:
                        lat[k] = now - start
                        break
                    left = deadline - now
            y_free = self._free_response(k)
            self._send_cycle(self._sense_messages(k, y_free), [])
            self._apply(k, y_free)
            prev_end = (k, max(t_k, start) + T)
        if prev_end is not None:
            overrun[prev_end[0]] = time.monotonic() > prev_end[1]
        missed = ~np.isfinite(lat) | overrun
        self.rt = {"latency_s": lat, "overrun": overrun, "late_start_s": late_start, "missed": missed,
                   "slips": np.array(slips)}
