"""The vehicle network of the suspension: messages, signal scaling, DBC text and bus load.

Three ECUs share one CAN bus: SENSOR (stroke and body-velocity sensing; in the simulation the plant
node), SUSP_ECU (upper controller) and MOTOR_DRIVE (current loop of the ball-screw motor). All
periodic frames run at the upper rate ``sampling.rate_upper``:

================  ======  =================  ===============================================
frame             ID      sender             content
================  ======  =================  ===============================================
SuspSensor        0x101   SENSOR             stroke (m), body velocity (m/s)
MotorCommand      0x111   SUSP_ECU           current reference (A), mode, ECU flags
MotorStatus       0x121   MOTOR_DRIVE        measured current (A), bus voltage (V), electrical
                                             power (W), drive state, fault bits
================  ======  =================  ===============================================

Every frame carries AUTOSAR E2E profile 1 protection (:mod:`.e2e`): CRC in byte 0, alive counter
in the low nibble of byte 1, a per-frame 16-bit data ID (DBC attribute ``E2E_DataID``).

Signal ranges follow the configured limits: stroke and body velocity the controller's plausibility
ranges (``params.sensors``; stroke 2 x hmax by default, or ``stroke_span`` x hmax), current reference exactly +/- i_max = umax / phi (the encoder saturates to it),
measured current +/- 2 i_max, voltage 0 .. 1.25 x supply, electrical power +/- 1.5 x supply x 2 i_max.
Each 16-bit signal gets the smallest "nice" factor (1, 2, 2.5 or 5 x 10^k) that covers its range;
the factor is the quantisation step of the bus (see :func:`quantisation`).

A second, harness-only description (:func:`harness_dbc_text`) names the frames the simulation
bench adds in lock-step mode (cycle synchronisation; IDs 0x7F0, 0x7F1, 0x7F3, lowest priority). They are not
part of the vehicle network and not counted in its bus load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from ..errors import ConfigError
from ..params import Params



MODES = {"ACTIVE": 0, "REGEN_ONLY": 1, "SAFE": 2}        # value 3 is invalid on the bus
BITRATES = (500_000, 1_000_000)


@dataclass(frozen=True)
class SignalSpec:
    """One signal: Intel (little-endian) bit layout, physical = raw * factor + offset."""

    name: str
    start: int
    length: int
    signed: bool = False
    factor: float = 1.0
    offset: float = 0.0
    minimum: float | None = None
    maximum: float | None = None
    unit: str = ""
    comment: str = ""
    choices: dict[int, str] = field(default_factory=dict)

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1

    @property
    def is_scaled(self) -> bool:
        return self.factor != 1.0 or self.offset != 0.0 or self.minimum is not None


@dataclass(frozen=True)
class MessageSpec:
    name: str
    frame_id: int
    dlc: int
    sender: str
    receivers: tuple[str, ...]
    signals: tuple[SignalSpec, ...]
    cycle_s: float
    data_id: int | None = None          # E2E data ID; None: not protected (harness frames)
    comment: str = ""

    def signal(self, name: str) -> SignalSpec:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(name)


@dataclass(frozen=True)
class Network:
    """The whole vehicle network of one design; ``messages`` are the DBC frames.

    Timeouts are in upper-rate cycles: the motor drive enters the safe state after
    ``cmd_timeout_cycles`` cycles without a valid command; the ECU holds its last command for
    ``sensor_hold_cycles`` cycles without a valid sensor frame, then degrades to safe; either leaves
    its fallback after ``recover_cycles`` consecutive valid frames. ``max_delta_counter`` is the
    largest accepted alive-counter step.
    """

    messages: tuple[MessageSpec, ...]
    harness: tuple[MessageSpec, ...]
    cycle_s: float
    rate_lower: float
    i_max: float
    u_max: float
    cmd_timeout_cycles: int = 3
    sensor_hold_cycles: int = 3
    recover_cycles: int = 3
    max_delta_counter: int = 3
    stroke_span: float | None = None
    digest: str = ""

    def message(self, name: str) -> MessageSpec:
        for m in self.messages + self.harness:
            if m.name == name:
                return m
        raise KeyError(name)

    @property
    def substeps(self) -> int:
        """Lower-rate samples per upper cycle."""
        return int(round(self.rate_lower * self.cycle_s))


def nice_factor(span: float, raw_span: int) -> float:
    """Smallest 1, 2, 2.5 or 5 x 10^k >= span / raw_span (the LSB of a signal covering +/- span)."""
    need = span / raw_span
    k = math.floor(math.log10(need))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        f = float(f"{m}e{k}")
        if f >= need * (1 - 1e-12):
            return f
    return float(f"1e{k + 1}")  # pragma: no cover


def _s16(name: str, start: int, span: float, unit: str, comment: str, *, lo: float | None = None,
         length: int = 16, signed: bool = True) -> SignalSpec:
    lo = -span if lo is None else lo
    raw_span = (1 << (length - 1)) - 1 if signed else (1 << length) - 1
    f = nice_factor(max(abs(lo), abs(span)), raw_span)
    return SignalSpec(name, start, length, signed, f, 0.0, lo, span, unit, comment)


def _flag(name: str, bit: int, comment: str) -> SignalSpec:
    return SignalSpec(name, bit, 1, comment=comment)


def network(params: Params, *, cmd_timeout_cycles: int = 3, sensor_hold_cycles: int = 3,
            recover_cycles: int = 3, max_delta_counter: int = 3, stroke_span: float | None = None) -> Network:
    """The vehicle network for ``params`` (rates from ``sampling``, ranges from ``limits``/``motor``)."""
    for name, v, lo, hi in (("cmd_timeout_cycles", cmd_timeout_cycles, 1, 250),
                            ("sensor_hold_cycles", sensor_hold_cycles, 0, 250),
                            ("recover_cycles", recover_cycles, 1, 250),
                            ("max_delta_counter", max_delta_counter, 1, 14)):
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ConfigError(name, v, f"allowed an integer in [{lo}, {hi}]")
    if stroke_span is not None and not 1.0 <= stroke_span <= 10.0:
        raise ConfigError("stroke_span", stroke_span, "allowed [1, 10] x hmax")
    cycle = 1.0 / params.sampling.rate_upper
    i_max = params.i_max
    u_sup = params.motor.supply_voltage
    # stroke and body velocity: the upper controller's plausibility ranges (params.sensors), so
    # that every value the bus can carry is one the controller accepts and every plausible value
    # is carried unsaturated
    from ..discretize import InputRanges
    ranges = InputRanges.for_params(params)
    v_span = ranges.body_velocity
    s_span = ranges.stroke if stroke_span is None else stroke_span * params.limits.hmax
    modes = {v: k for k, v in MODES.items()}
    e2e = (SignalSpec("Crc", 0, 8, comment="E2E profile 1 CRC-8 SAE J1850 over data ID and bytes 1..n-1"),
           SignalSpec("AliveCounter", 8, 4, comment="E2E profile 1 alive counter 0..14"))
    sensor = MessageSpec(
        "SuspSensor", 0x101, 6, "SENSOR", ("SUSP_ECU",), e2e + (
            _s16("Stroke", 16, s_span, "m", "suspension stroke xs - xu"),
            _s16("BodyVelocity", 32, v_span, "m/s", "sprung-mass velocity dxs"),
        ), cycle, 0x0A01, "Suspension sensors, sampled at the start of each control cycle")
    command = MessageSpec(
        "MotorCommand", 0x111, 5, "SUSP_ECU", ("MOTOR_DRIVE",), e2e + (
            SignalSpec("Mode", 12, 2, choices=dict(modes) | {3: "INVALID"},
                       comment="ACTIVE: follow CurrentRef; REGEN_ONLY: only currents that absorb "
                               "power; SAFE: zero current"),
            _s16("CurrentRef", 16, i_max, "A", "motor current reference, saturated to +/- i_max"),
            _flag("SensorTimeout", 32, "ECU holds its last command (sensor frames missing)"),
            _flag("Degraded", 33, "ECU degraded to safe"),
            _flag("LimitActive", 34, "current reference limited to +/- i_max"),
            _flag("DriveFault", 35, "ECU sees the motor drive in safe state"),
        ), cycle, 0x0A11, "Current command to the motor drive")
    status = MessageSpec(
        "MotorStatus", 0x121, 8, "MOTOR_DRIVE", ("SUSP_ECU",), e2e + (
            SignalSpec("DriveState", 12, 2, choices=dict(modes) | {3: "INVALID"},
                       comment="mode the drive applies"),
            _flag("FaultCmdTimeout", 16, "no valid command for the configured timeout"),
            _flag("FaultCmdCrc", 17, "a command with a wrong CRC was rejected this cycle"),
            _flag("FaultCmdCounter", 18, "a command with a repeated or jumping counter was rejected"),
            _flag("FaultCmdDlc", 19, "a command with a wrong DLC was rejected"),
            _flag("FaultUnknownId", 20, "a frame with an unknown ID was seen"),
            _flag("VoltageSaturated", 21, "terminal voltage at the supply limit"),
            _flag("RegenClamp", 22, "REGEN_ONLY clamped a motoring current to zero"),
            _s16("BusVoltage", 24, 1.25 * u_sup, "V", "DC bus voltage", lo=0.0, length=8, signed=False),
            _s16("CurrentMeasured", 32, 2.0 * i_max, "A", "measured motor current"),
            _s16("PowerElectrical", 48, 1.5 * u_sup * 2.0 * i_max, "W",
                 "U I at the motor terminals (negative: regenerating)"),
        ), cycle, 0x0A21, "Motor drive status")
    harness = tuple(MessageSpec(n, i, 4, snd, (rcv,), (SignalSpec("Cycle", 0, 32),), cycle, None, c)
                    for n, i, snd, rcv, c in (
                        ("SimSyncA", 0x7F0, "SIM", "SUSP_ECU", "lock-step: a cycle without a sensor frame"),
                        ("SimEcuDone", 0x7F1, "SUSP_ECU", "MOTOR_DRIVE",
                         "lock-step: ECU finished the cycle; the drive latches on it"),
                        ("SimEnd", 0x7F3, "SIM", "SUSP_ECU", "lock-step: scenario over, nodes exit")))
    return Network(messages=(sensor, command, status), harness=harness, cycle_s=cycle,
                   rate_lower=params.sampling.rate_lower, i_max=i_max, u_max=u_sup,
                   cmd_timeout_cycles=cmd_timeout_cycles, sensor_hold_cycles=sensor_hold_cycles,
                   recover_cycles=recover_cycles, max_delta_counter=max_delta_counter,
                   stroke_span=stroke_span, digest=params.digest())


def _env():
    from ..templating import environment
    return environment("can")   # the package's one Jinja environment; names are "can/<file>.j2"


def _fmt(x: float) -> str:
    return repr(float(x)) if x != int(x) or abs(x) >= 1e15 else str(int(x))


def _template_text(net: Network, harness: bool) -> str:
    msgs = net.harness if harness else net.messages
    nodes = ("SIM", "SUSP_ECU", "MOTOR_DRIVE") if harness else ("SENSOR", "SUSP_ECU", "MOTOR_DRIVE")
    return _env().get_template("can/suspension.dbc.j2").render(
        net=net, messages=msgs, nodes=nodes, harness=harness, fmt=_fmt,
        cycle_ms=max(1, int(round(net.cycle_s * 1e3))), cycle_us=int(round(net.cycle_s * 1e6)))


def database(net: Network, harness: bool = False):
    """The network as a cantools ``Database`` (parsed from ``templates/can/suspension.dbc.j2``;
    cantools validates layout, ranges, attributes and value tables while parsing)."""
    import cantools
    return cantools.database.load_string(_template_text(net, harness), database_format="dbc", strict=True)


def dbc_text(net: Network, harness: bool = False) -> str:
    """The DBC file of the vehicle network (``harness``: of the simulation-bench frames), written by
    cantools from :func:`database`, so the file is exactly what cantools reads back."""
    return database(net, harness).as_dbc_string()


def quantisation(net: Network) -> dict[str, float]:
    """Bus quantisation step (LSB) of the signals in the control loop: stroke m, body velocity m/s,
    current reference A."""
    s, c = net.message("SuspSensor"), net.message("MotorCommand")
    return {"stroke": s.signal("Stroke").factor, "body_velocity": s.signal("BodyVelocity").factor,
            "i_ref": c.signal("CurrentRef").factor}


def frame_bits_worst_case(dlc: int, extended: bool = False) -> int:
    """Bits on the wire of a classic CAN data frame, worst-case bit stuffing included.

    Standard ID: 47 fixed bits (SOF, ID, RTR, IDE, r0, DLC, CRC, delimiters, ACK, EOF, 3 bits of
    interframe space) + 8 per data byte, and at most one stuff bit per 4 bits of the 34 + 8 dlc
    stuffed bits after the first (Davis, Burns, Bril, Lukkien 2007): 135 bits for 8 bytes.
    """
    if extended:
        return 67 + 8 * dlc + (54 + 8 * dlc - 1) // 4
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def bus_load(net: Network, bitrates: tuple[int, ...] = BITRATES) -> dict:
    """Bus load of the periodic vehicle frames, worst-case stuffing.

    Returns
    -------
    dict with ``frames`` (name -> bits per frame, frames per second) and ``load`` (bit rate ->
    fraction of the bus, 0..1+), ``bits_per_second`` total.
    """
    frames = {m.name: {"bits": frame_bits_worst_case(m.dlc), "per_second": 1.0 / m.cycle_s}
              for m in net.messages}
    bps = sum(f["bits"] * f["per_second"] for f in frames.values())
    return {"frames": frames, "bits_per_second": bps,
            "load": {int(r): bps / r for r in bitrates}}


def bus_load_report(net: Network, bitrates: tuple[int, ...] = BITRATES) -> str:
    """Human-readable bus-load lines (what ``can-demo`` prints and writes)."""
    bl = bus_load(net, bitrates)
    lines = [f"{'frame':14s} {'bits (worst case)':>18s} {'frames/s':>9s}"]
    for n, f in bl["frames"].items():
        lines.append(f"{n:14s} {f['bits']:18d} {f['per_second']:9.0f}")
    for r, load in bl["load"].items():
        verdict = "ok" if load <= 0.5 else ("high (> 50 %)" if load <= 1.0 else "OVERLOADED")
        lines.append(f"bus load at {r / 1e3:.0f} kbit/s: {100 * load:.1f} %  {verdict}")
    return "\n".join(lines)


def with_timeouts(net: Network, **changes) -> Network:
    return replace(net, **changes)
