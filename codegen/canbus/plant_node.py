"""The plant node: quarter car + motor electrics on the bus (python-can, ``socketcan`` interface).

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

Lock-step cycle k (deterministic): injected frames (python-can), then, in one batch
(:class:`.mmsg.BatchSocket`, one ``sendmmsg``), the PowerSense of the cycle on the bench link and
SuspSensor(k) -- or SimSyncA(k) when the scenario drops the sensor frame -- on the vehicle bus.
The ECU runs its cycle on the first valid sensor frame (or on SimSyncA) and sends MotorCommand(k)
and SimEcuDone(k); the drive, which has the PowerSense queued already, runs the cycle on
SimEcuDone(k) and sends MotorStatus(k) and PowerActuate(k). The vehicle frames travel on one
interface, so every receiver sees them in this order. Why batches: under user-mode-linux every
system call costs ~70 us, and python-can's ``send`` makes three (time, select, send); the SuspSensor
frame is a python-can ``Message`` encoded by python-can's ``build_can_frame``. Injected frames
precede the genuine ones of the cycle; "replay" repeats the genuine command of the previous cycle.

Real time: the same frames without SimSync*, paced by the wall clock at the upper rate; the plant
sends SuspSensor on python-can's socket, waits for the cycle's MotorCommand at most
``command_budget`` of the period (else a deadline miss: the drive keeps its previous reference),
then exchanges the cycle's PowerSense / PowerActuate (see :meth:`PlantNode.run_realtime`).
"""

from __future__ import annotations

import socket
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
    """State and buses of the plant; :meth:`run_lockstep` / :meth:`run_realtime` fill the arrays."""

    def __init__(self, net: Network, db, vehicle_bus: str, hil_bus: str, Phi, Gu, Gw, w,
                 n_lower: int, m_sub: int, u_bus: float, timeout_s: float = 10.0,
                 listen: tuple[str, ...] | None = None):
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
        names = listen or ("MotorCommand", "MotorStatus", "SimEcuDone")
        ids = [net.message(n).frame_id for n in names]
        self.bus = can.Bus(interface="socketcan", channel=vehicle_bus, receive_own_messages=False,
                           can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
        self.link = BatchSocket([HIL["actuate_id"]], timeout_s)
        self.if_vehicle = socket.if_nametoindex(vehicle_bus)
        self.if_hil = socket.if_nametoindex(hil_bus)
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
    def _parts(can_id: int, cycle: int, stream: bytes, mode: int = 0) -> list[bytes]:
        body = HIL_PART_LEN
        out = []
        for p in range(hil_parts(len(stream))):
            chunk = stream[p * body:(p + 1) * body]
            out.append(canfd_frame(can_id, struct.pack("<IBBH", cycle & 0xFFFFFFFF, p, mode, 0)
                                   + chunk + bytes(body - len(chunk))))
        return out

    def _model_frames(self) -> list[tuple[int, bytes]]:
        m = self.markov
        stream = struct.pack(f"<{2 * len(m)}d", *m[:, 0], *m[:, 1])
        return [(self.if_hil, f) for f in self._parts(HIL["model_id"], MODEL_CYCLE, stream)]

    def _free_response(self, k: int) -> np.ndarray:
        """(N, 2): drive inputs of cycle k with zero voltage."""
        N, M = self.ratio, self.m_sub
        base = k * N * M
        win = self.w[base:base + N * M]
        if win.size < N * M:
            win = np.concatenate([win, np.zeros(N * M - win.size)])
        return (self.F2 @ self.s + self.W2 @ win).reshape(N, 2)

    def _sense_frames(self, k: int, y_free: np.ndarray) -> list[tuple[int, bytes]]:
        stream = struct.pack(f"<{2 * self.ratio + 1}d", *y_free[:, 0], *y_free[:, 1], self.u_bus)
        return [(self.if_hil, f) for f in self._parts(HIL["sense_id"], k, stream)]

    # ---- frames ----------------------------------------------------------------------------------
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

    def _actuate(self, k: int) -> tuple[np.ndarray, float, int, bytes]:
        """Receive PowerActuate(k): (voltages (N,), latched i_ref, mode, flags (N bytes))."""
        N = self.ratio
        body = HIL_PART_LEN
        n_parts = hil_parts(hil_stream_bytes(N)["actuate"])
        parts: dict[int, bytes] = {}
        mode = 0
        while len(parts) < n_parts:
            got = self.link.recv()
            if not got:
                raise TimeoutError(f"no PowerActuate of cycle {k} within {self.timeout_s} s")
            for ifindex, _, fr in got:
                cyc, part, mode = struct.unpack_from("<IBB", fr, 8)
                if ifindex != self.if_hil or cyc != (k & 0xFFFFFFFF) or part >= n_parts or part in parts:
                    raise RuntimeError(f"bench link out of step: got cycle {cyc} part {part}, expected {k}")
                parts[part] = fr[16:16 + body]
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
            self.link.close()

    # ---- loops -----------------------------------------------------------------------------------
    def run_lockstep(self, faults: Faults) -> None:
        from can.interfaces.socketcan.socketcan import build_can_frame
        ids = self.ids
        last_cmd = None
        self.link.send(self._model_frames())
        for k in range(self.n_cycles):
            if k in faults.inject_sensor:
                self._inject(faults.inject_sensor[k], None)
            if k in faults.inject_command:
                while (m := self.bus.recv(0.0)) is not None:   # commands of earlier cycles
                    if m.arbitration_id == ids["MotorCommand"]:
                        last_cmd = bytes(m.data)
                self._inject(faults.inject_command[k], last_cmd)
            y_free = self._free_response(k)
            frames = self._sense_frames(k, y_free)
            if faults.sensor_dropped(k):
                vehicle = struct.pack("=IB3x8s", ids["SimSyncA"], 4, struct.pack("<I", k & 0xFFFFFFFF))
            else:
                vehicle = build_can_frame(self._sensor_message())
            frames.append((self.if_vehicle, vehicle))
            self.link.send(frames)          # bench link first: queued before the chain starts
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

        The vehicle frames are python-can Messages on python-can's SocketCAN socket, written with
        ``build_can_frame`` and read with ``capture_message``; the Bus's ``send``/``recv`` wrappers
        are bypassed here because their time() and select() calls cost ~80 us each under
        user-mode-linux (about 8 of the ~18 system calls of a cycle).
        """
        import select

        from can.interfaces.socketcan.socketcan import build_can_frame, capture_message
        sock = self.bus.socket
        cmd_id = self.ids["MotorCommand"]
        T = self.net.cycle_s
        n = self.n_cycles
        lat = np.full(n, np.nan)
        overrun = np.zeros(n, dtype=bool)
        late_start = np.zeros(n)
        self.link.send(self._model_frames())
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
            while True:                  # stale commands (ECU timer cycles): drop them
                try:
                    sock.recv(72, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    break
            late_start[k] = start - t_k
            dropped = faults.sensor_dropped(k)
            if not dropped:
                sock.send(build_can_frame(self._sensor_message()))
            if k in faults.inject_sensor:
                self._inject(faults.inject_sensor[k], None)
            if not dropped:
                left = command_budget * T
                deadline = start + left
                while left > 0:
                    ready, _, _ = select.select([sock], [], [], left)
                    if not ready:
                        break
                    msg = capture_message(sock)
                    now = time.monotonic()
                    if msg is not None and msg.arbitration_id == cmd_id:
                        lat[k] = now - start
                        break
                    left = deadline - now
            y_free = self._free_response(k)
            self.link.send(self._sense_frames(k, y_free))
            self._apply(k, y_free)
            prev_end = (k, max(t_k, start) + T)
        if prev_end is not None:
            overrun[prev_end[0]] = time.monotonic() > prev_end[1]
        missed = ~np.isfinite(lat) | overrun
        self.rt = {"latency_s": lat, "overrun": overrun, "late_start_s": late_start, "missed": missed,
                   "slips": np.array(slips)}
