"""The plant node: quarter car + motor electrics on the bus (python-can, ``socketcan`` interface).

It plays three roles of the simulation bench:

- the car and motor (exact discretization of :func:`codegen.simulate._plant_matrices`, the same
  matrices and the same float operations as the in-process loop :func:`codegen.simulate.simulate`);
- the SENSOR ECU: one SuspSensor frame (E2E protected) per upper cycle on the vehicle bus;
- the drive's power stage: one PowerSense/PowerActuate exchange per current-loop sample with the
  motor drive on the bench link (``susp_hil.h``; raw AF_CAN socket, CAN FD, because a python-can
  round trip costs about 3x more system calls and this link carries 10 exchanges per cycle).

Lock-step cycle k (deterministic): injected frames, then SuspSensor(k) -- or SimSyncA(k) when
the scenario drops the sensor frame. The ECU runs its cycle on the first valid sensor frame (or on
SimSyncA) and sends MotorCommand(k), then SimEcuDone(k); the drive, which reads the vehicle bus
until SimEcuDone(k), latches the cycle's reference, sends MotorStatus(k) and only then serves the
bench link, where the plant has already queued the first PowerSense of the cycle. The vehicle
frames travel on one interface, so every receiver sees them in this order, and the plant needs no
vehicle-bus reads at all: one python-can send per cycle (python-can costs ~3 system calls per
operation, about 8 us each under user-mode-linux). Injected frames precede the genuine ones of
the cycle; "replay" repeats the genuine command of the previous cycle.

Real time: the same frames without SimSync*, paced by the wall clock at the upper rate; the plant
waits for the cycle's MotorCommand at most ``command_budget`` of the period (else a deadline miss:
the drive keeps its previous reference), then runs the samples of the cycle.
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

CANFD_FMT = "=IBBBB64s"
CANFD_MTU = 72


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
        self.hil = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.hil.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FD_FRAMES, 1)
        self.hil.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.hil.bind((hil_bus,))
        # kernel receive timeout instead of settimeout: no poll() before every recv()
        self.hil.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                            struct.pack("ll", int(timeout_s), int((timeout_s % 1) * 1e6)))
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

    # ---- frames ----------------------------------------------------------------------------------
    def _send(self, frame_id: int, data: bytes) -> None:
        import can
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    def _sync(self, name: str, k: int) -> None:
        self._send(self.ids[name], struct.pack("<I", k & 0xFFFFFFFF))

    def _sensor(self, k: int) -> None:
        s = self.s
        raw = {"Crc": 0, "AliveCounter": self.sensor_counter,
               "Stroke": encode_raw(self.sig_stroke, s[0]), "BodyVelocity": encode_raw(self.sig_vel, s[1])}
        data = self.sensor_msg.encode(raw, scaling=False)
        self._send(self.ids["SuspSensor"], e2e.protect(self.sensor_data_id, data, self.sensor_counter))
        self.sensor_counter = (self.sensor_counter + 1) % e2e.COUNTER_MODULO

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

    def _wait_for(self, frame_id: int, timeout: float | None = None):
        """Receive until a frame with ``frame_id``; returns (msg, [other msgs]) or (None, others)."""
        seen = []
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = self.timeout_s if deadline is None else deadline - time.monotonic()
            if left <= 0:
                return None, seen
            msg = self.bus.recv(left)
            if msg is None:
                if deadline is None:
                    raise TimeoutError(f"no frame 0x{frame_id:03X} within {self.timeout_s} s")
                return None, seen
            if msg.arbitration_id == frame_id:
                return msg, seen
            seen.append(msg)

    def _samples(self, k: int) -> None:
        """The current-loop samples of cycle k (plant steps included)."""
        Phi, Gu, Gw, w, m_sub = self.Phi, self.Gu, self.Gw, self.w, self.m_sub
        pack, unpack = struct.pack, struct.unpack_from
        sense_id = 0x300
        s = self.s
        for j in range(self.ratio):
            kl = k * self.ratio + j
            if kl >= self.n_lower:
                break
            i_meas = float(s[4])
            v = float(s[1] - s[3])
            payload = pack("<IB3xddd", k & 0xFFFFFFFF, j, i_meas, v, self.u_bus)
            self.hil.send(pack(CANFD_FMT, sense_id, 32, 0, 0, 0, payload))
            while True:
                fr = self.hil.recv(CANFD_MTU)
                if unpack("=I", fr)[0] == 0x301:
                    break
            cyc, jj, mode, flags = unpack("<IBBB", fr, 8)
            U, i_ref = unpack("<dd", fr, 16)
            if cyc != (k & 0xFFFFFFFF) or jj != j:
                raise RuntimeError(f"bench link out of step: got cycle {cyc} sample {jj}, expected {k} {j}")
            self.out_u[kl], self.out_iref[kl], self.out_imeas[kl] = U, i_ref, i_meas
            self.out_mode[kl], self.out_flags[kl] = mode, flags
            base = kl * m_sub
            for m in range(m_sub):
                s = Phi @ s + (Gu * U + Gw * w[base + m])
                self.out_x[base + m] = s[:5]
        self.s = s

    def end(self) -> None:
        self._send(self.ids["SimEnd"], b"\0\0\0\0")
        self.hil.send(struct.pack(CANFD_FMT, self.ids["SimEnd"], 4, 0, 0, 0, b"\0" * 4))

    def close(self) -> None:
        try:
            self.bus.shutdown()
        finally:
            self.hil.close()

    # ---- loops -----------------------------------------------------------------------------------
    def run_lockstep(self, faults: Faults) -> None:
        ids = self.ids
        last_cmd = None
        for k in range(self.n_cycles):
            if k in faults.inject_sensor:
                self._inject(faults.inject_sensor[k], None)
            if k in faults.inject_command:
                while (m := self.bus.recv(0.0)) is not None:   # commands of earlier cycles
                    if m.arbitration_id == ids["MotorCommand"]:
                        last_cmd = bytes(m.data)
                self._inject(faults.inject_command[k], last_cmd)
            if faults.sensor_dropped(k):
                self._sync("SimSyncA", k)
            else:
                self._sensor(k)
            self._samples(k)

    def run_realtime(self, faults: Faults, command_budget: float = 0.6) -> None:
        """Wall-clock paced run; fills ``self.rt``.

        Cycle k starts at t0 + k T (or at once when the previous cycle overran). The plant sends
        SuspSensor, waits for the cycle's MotorCommand at most ``command_budget`` T after sending,
        then runs the cycle's samples. ``latency_s``: sensor sent -> command received (NaN: none
        within the budget, the drive keeps its previous reference); ``missed``: no command within
        the budget or the cycle ended after its period; ``late_start_s``: start behind schedule; ``slips``: cycles that started more than a period late
        (the schedule is re-anchored there rather than run in a burst).
        """
        ids = self.ids
        T = self.net.cycle_s
        lat = np.full(self.n_cycles, np.nan)
        overrun = np.zeros(self.n_cycles, dtype=bool)
        late_start = np.zeros(self.n_cycles)
        t0 = time.monotonic() + 0.05
        slips = 0
        for k in range(self.n_cycles):
            t_k = t0 + k * T
            now = time.monotonic()
            if now > t_k + T:            # a whole period behind: re-anchor instead of bursting
                t0 = now - k * T
                t_k = now
                slips += 1
            elif now < t_k:
                time.sleep(t_k - now)
            while self.bus.recv(0.0) is not None:   # stale commands (ECU timer cycles)
                pass
            start = time.monotonic()
            late_start[k] = start - t_k
            if not faults.sensor_dropped(k):
                self._sensor(k)
            if k in faults.inject_sensor:
                self._inject(faults.inject_sensor[k], None)
            if not faults.sensor_dropped(k):
                msg, _ = self._wait_for(ids["MotorCommand"], timeout=command_budget * T)
                if msg is not None:
                    lat[k] = time.monotonic() - start
            self._samples(k)
            overrun[k] = time.monotonic() > max(t_k, start) + T
        missed = ~np.isfinite(lat) | overrun
        self.rt = {"latency_s": lat, "overrun": overrun, "late_start_s": late_start, "missed": missed,
                   "slips": np.array(slips)}
