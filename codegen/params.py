"""Parameters of the regenerative suspension and of the design, with validation.

The built-in default is the paper's (Yu et al. 2020, Tables 1 and 2; supply 48 V). A TOML file
overrides any subset, section by section::

    [vehicle]
    ms = 350.0
    [design.pole_region]
    disk_radius = 1000.0

Every field has a unit and an allowed range; a value outside it (including NaN, a wrong type, a
wrong unit scale such as ``hmax = 80``) or an unknown key raises :class:`~codegen.errors.ConfigError`
with a one-line message naming the field, its value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from .errors import ConfigError

G = 9.8  # m/s^2, as in the paper


def _num(lo: float, hi: float, unit: str, *, lo_open: bool = False, doc: str = "") -> Any:
    """Field metadata for a real number in [lo, hi] (or (lo, hi] with ``lo_open``)."""
    return {"kind": "num", "lo": lo, "hi": hi, "unit": unit, "lo_open": lo_open, "doc": doc}


def _int(lo: int, hi: int, doc: str = "") -> Any:
    return {"kind": "int", "lo": lo, "hi": hi, "doc": doc}


def _choice(*choices: str, doc: str = "") -> Any:
    return {"kind": "choice", "choices": choices, "doc": doc}


def _optnum(lo: float, hi: float, unit: str, doc: str = "") -> Any:
    return {"kind": "optnum", "lo": lo, "hi": hi, "unit": unit, "doc": doc}


def _bool(doc: str = "") -> Any:
    return {"kind": "bool", "doc": doc}


def _box(section: str, doc: str = "") -> Any:
    """Field metadata for an uncertainty interval of parameter ``<section>.<name>``: a relative
    half-width r in [0, 1) (nominal x (1 -/+ r)), an absolute [lo, hi], or None (not uncertain)."""
    return {"kind": "box", "section": section, "doc": doc}


@dataclass(frozen=True)
class Vehicle:
    """Quarter car of Table 1 (masses kg, stiffness N/m, damping N s/m)."""

    ms: float = field(default=320.0, metadata=_num(1.0, 5000.0, "kg", lo_open=True, doc="sprung mass"))
    mu: float = field(default=40.0, metadata=_num(1.0, 1000.0, "kg", lo_open=True, doc="unsprung mass"))
    ku: float = field(default=200_000.0, metadata=_num(1e3, 1e7, "N/m", doc="tyre stiffness"))
    ks: float = field(default=18_000.0, metadata=_num(100.0, 1e6, "N/m", doc="suspension stiffness"))
    cs: float = field(default=1_000.0, metadata=_num(0.0, 1e5, "N s/m", doc="suspension damping"))


@dataclass(frozen=True)
class Motor:
    """BLDC motor D110BLD2000-48A-30S with ball screw (Table 2)."""

    supply_voltage: float = field(default=48.0, metadata=_num(1.0, 1000.0, "V", doc="DC bus voltage"))
    rated_power: float = field(default=2000.0, metadata=_num(1.0, 1e5, "W"))
    rated_speed_rpm: float = field(default=3000.0, metadata=_num(1.0, 1e5, "r/min"))
    rated_torque: float = field(default=6.37, metadata=_num(0.01, 1e3, "N m"))
    max_torque: float = field(default=19.1, metadata=_num(0.01, 1e3, "N m"))
    rated_current: float = field(default=52.08, metadata=_num(0.01, 1e4, "A"))
    resistance: float = field(default=0.92, metadata=_num(1e-4, 1e3, "ohm", doc="armature resistance R"))
    inductance: float = field(default=0.3, metadata=_num(1e-6, 10.0, "H", doc="armature inductance L"))
    phi: float = field(default=90.0, metadata=_num(0.1, 1e4, "N/A", doc="screw-motor constant (u = phi I)"))


@dataclass(frozen=True)
class Limits:
    """Constraint limits: |stroke| <= hmax, |tyre dynamic load| <= static load, |u| <= umax."""

    hmax: float = field(default=0.08, metadata=_num(0.005, 0.5, "m", doc="bump-stop distance"))
    umax: float = field(default=1000.0, metadata=_num(1.0, 1e5, "N", doc="actuator force limit"))
    tyre_static_load: float | None = field(
        default=None, metadata=_optnum(1.0, 1e6, "N", doc="tyre static load; default (ms + mu) g"))


@dataclass(frozen=True)
class Bump:
    """The paper's bump (Am/2)(1 - cos(2 pi l / L)) passed at constant speed."""

    height: float = field(default=0.1, metadata=_num(1e-4, 0.5, "m", lo_open=True, doc="Am"))
    length: float = field(default=5.0, metadata=_num(0.05, 100.0, "m", doc="L"))
    speed_kmh: float = field(default=30.0, metadata=_num(0.1, 300.0, "km/h", lo_open=True))


@dataclass(frozen=True)
class PoleRegion:
    """Closed-loop pole region (LMI D-region); 0 disables each part."""

    disk_radius: float = field(default=2 * math.pi * 200.0, metadata=_num(
        0.0, 1e6, "rad/s", doc="all closed-loop poles inside |s| < r (0: off)"))
    min_decay: float = field(default=0.0, metadata=_num(0.0, 1e4, "1/s", doc="Re(s) < -alpha (0: off)"))
    max_angle_deg: float = field(default=0.0, metadata=_num(
        0.0, 89.9, "deg", doc="damping sector |arg(-s)| < theta (0: off)"))
    min_damping_ratio: float = field(default=0.05, metadata=_num(
        0.0, 0.99, "-", doc="every closed-loop pole has damping ratio >= zeta: the sector "
                            "|arg(-s)| < acos(zeta) (0: off; with max_angle_deg the narrower "
                            "sector is used)"))

    @property
    def sector_angle_deg(self) -> float:
        """Half-angle (deg) of the sector LMI actually imposed: the narrower of max_angle_deg and
        acos(min_damping_ratio); 0 when neither is set."""
        angles = [a for a in (self.max_angle_deg,
                              math.degrees(math.acos(self.min_damping_ratio)) if self.min_damping_ratio > 0 else 0.0)
                  if a > 0]
        return min(angles) if angles else 0.0


@dataclass(frozen=True)
class Comfort:
    """Weights and constraints of ``--mode comfort`` (codegen.synthesis.comfort,
    docs/design-notes.md#comfort-energy-design). The design road is ``[road]`` (ISO 8608 class and
    speed: road velocity white with that intensity); the objective is E[a_wk^2] (m^2/s^4) plus the
    weighted terms below."""

    stroke_weight: float = field(default=0.0, metadata=_num(
        0.0, 1e3, "m/s^2", doc="weight on the RMS stroke: adds (stroke_weight x stroke / hmax)^2"))
    force_weight: float = field(default=0.0, metadata=_num(
        0.0, 1e3, "m/s^2", doc="weight on the RMS force: adds (force_weight x u / umax)^2"))
    energy_weight: float = field(default=0.0, metadata=_num(
        0.0, 1e3, "m^2/s^4/W", doc="weight on the power not recovered, ku q / 2 - P_regen (W): "
                                   "trades comfort for recovered power"))
    min_power_w: float | None = field(default=None, metadata=_optnum(
        -1e4, 1e4, "W", doc="constraint: average recovered power on the design road >= this "
                            "(guaranteed by the LMIs on the design model's current loop); unset: none"))
    voltage_rms_max: float | None = field(default=23.0, metadata=_optnum(
        0.1, 1e4, "V", doc="constraint: RMS winding voltage on the design road (of the design model's "
                           "current loop) <= this; 23 V with the 48 V supply is a Gaussian saturation "
                           "fraction of 3.7 % (simulated: 4.0 % at the best-comfort point); unset: none"))
    peak_constraints: bool = field(default=False, metadata=_bool(
        "per-channel energy-to-peak constraints |z4_i| <= 1 at design.rho (the rigorous form)"))
    hinf_bound: float | None = field(default=None, metadata=_optnum(
        1e-3, 1e6, "-", doc="optional H-infinity bound on the scheme's performance output"))
    wk_design_order: int = field(default=2, metadata=_int(
        2, 8, doc="states of the W_k approximation used in the design: 2 (second-order gain fit), 4 "
                  "(a-v transition and upward step), 6 (+ 0.4 Hz high-pass) or 8 (full); the "
                  "verification always uses 8"))
    current_loop_model: bool = field(default=True, metadata=_bool(
        "design with the continuous PI current loop of the lower layer in the design model (plant "
        "input: the force command phi i_ref; states I and the loop's integral): the recovered power "
        "uses the real current and the winding voltage is the loop's output, so predictions match "
        "the two-layer simulation; false: an ideal current loop behind a leaky input integrator"))
    solver_tolerance: float = field(default=3e-9, metadata=_num(
        1e-12, 1e-4, "-", doc="clarabel gap and feasibility tolerance of the comfort LMIs: the problem "
                              "has no measurement noise and the solver creeps towards its infimum. The "
                              "first (unequilibrated) solve usually stops on stalled steps in 30-40 "
                              "iterations before reaching it; the tolerance decides where the equilibrated "
                              "fallback stops (docs/design-notes.md#comfort-energy-design)"))
    fill_voltage_budget: bool = field(default=False, metadata=_bool(
        "redesign once at a model voltage budget scaled up by the share of voltage_rms_max the first "
        "design's exact PI loop leaves unused (the LMI certificate is conservative where the solver "
        "stops), kept only when its exact loop stays within voltage_rms_max and its W_k RMS is lower: "
        "one more design; the front uses it at S1's power (docs/design-notes.md#comfort-energy-design)"))
    reduced_order: int = field(default=6, metadata=_int(
        0, 64, doc="balanced truncation of the controller to at most this many states (0: no "
                   "reduction); the reduced closed loop is verified again. 6: the default design's 8 "
                   "states lose two with Hankel singular values below 3e-4 of the largest"))


@dataclass(frozen=True)
class Supply:
    """Supply-aware design (docs/design-notes.md#supply-aware-design): the RMS winding voltage on a
    design road as a further LMI constraint, in every mode. Off by default (the packaged designs
    are made without it)."""

    enabled: bool = field(default=False, metadata=_bool(
        "add the voltage constraint (also --supply-aware on synth, emit, simulate, report)"))
    voltage_margin: float = field(default=0.1, metadata=_num(
        0.0, 0.9, "-", doc="fraction of motor.supply_voltage kept for the current loop: the design "
                           "limit is (1 - margin) x supply"))
    target_saturation: float = field(default=0.1, metadata=_num(
        0.0, 0.5, "-", lo_open=True, doc="fraction of time |U| may exceed the design limit on the "
                                         "design road (Gaussian U: RMS <= limit / k, P(|N| > k) = target)"))
    force_saturation: float = field(default=0.15, metadata=_num(
        0.0, 0.5, "-", lo_open=True, doc="fraction of time |u| may exceed limits.umax on the design "
                                         "road (the i_ref clamp; beyond it the voltage cannot be "
                                         "shaped): RMS force <= umax / k, P(|N| > k) = this"))
    iso_class: str = field(default="E", metadata=_choice(
        *"ABCDEFGH", doc="ISO 8608 class of the design road (white road velocity)"))
    speed_kmh: float = field(default=60.0, metadata=_num(
        0.1, 300.0, "km/h", lo_open=True, doc="speed on the design road"))


@dataclass(frozen=True)
class DesignSettings:
    """Settings of the upper-layer LMI synthesis."""

    mode: str = field(default="paper", metadata=_choice("paper", "rigorous", "hinf", "printed", "comfort"))
    rho: float | None = field(default=None, metadata=_optnum(
        1e-9, 1e3, "m^2/s", doc="road energy int(w^2 dt); default: the bump's"))
    peak_form: str = field(default="per-channel", metadata=_choice("per-channel", "lumped"))
    solver: str = field(default="clarabel", metadata=_choice(
        "clarabel", "scs", doc="LMI solver; scs (first order) fails the a-posteriori verification "
                               "for S2 and S3 in every mode and S1 in paper mode: use clarabel"))
    lmi_margin: float = field(default=1e-7, metadata=_num(0.0, 1e-2, "-", doc="strictness of LMIs"))
    tie_break: float = field(default=1e-5, metadata=_num(0.0, 1.0, "-", doc="weight of the regularizer"))
    envelope_margin: float = field(default=0.98, metadata=_num(
        0.1, 1.0, "-", lo_open=False, doc="fraction of rho_max used by --design-envelope"))
    hinf_tolerance: float = field(default=1e-3, metadata=_num(0.0, 0.1, "-"))
    pole_region: PoleRegion = field(default_factory=PoleRegion)
    comfort: Comfort = field(default_factory=Comfort)
    supply: Supply = field(default_factory=Supply)


@dataclass(frozen=True)
class CurrentLoop:
    """Lower layer: integral state feedback, gains by pole placement."""

    bandwidth_hz: float = field(default=150.0, metadata=_num(0.1, 1e4, "Hz", lo_open=True,
                                                             doc="natural frequency of the current loop"))
    damping: float = field(default=0.9, metadata=_num(0.1, 5.0, "-"))
    anti_windup: str = field(default="back-calculation", metadata=_choice("back-calculation", "clamping", "none"))
    tracking_gain: float = field(default=1.0, metadata=_num(0.0, 100.0, "-",
                                                           doc="back-calculation gain, in units of the optimum"))


@dataclass(frozen=True)
class AntiWindup:
    """Anti-windup conditioning of the upper controller (docs/design-notes.md#upper-anti-windup):
    observer form xi+ = Ad xi + Bd y + L (u_applied - u), u_applied the force actually applied
    (i_ref limit, or the measured current while the supply limits the current loop)."""

    upper: str = field(default="observer", metadata=_choice(
        "observer", "none", doc="observer: state bounded under saturation (Ad - L Cd Schur), "
                                "unsaturated steps unchanged; none: no conditioning"))
    pole_radius: float = field(default=0.98, metadata=_num(
        0.05, 0.9999, "-", doc="every pole of the saturated dynamics Ad - L Cd inside |z| < radius"))
    weight: float = field(default=100.0, metadata=_num(
        1e-6, 1e6, "-", lo_open=True, doc="measurement-noise weight of the gain's Riccati equation "
                                          "(R = (weight umax)^2): larger gives a smaller L; the "
                                          "default 100 is close to the smallest correction that "
                                          "keeps the saturated poles inside pole_radius"))


@dataclass(frozen=True)
class Sampling:
    """Rates and discretization of the two loops."""

    rate_upper: float = field(default=1000.0, metadata=_num(1.0, 1e6, "Hz", lo_open=True))
    rate_lower: float = field(default=10000.0, metadata=_num(1.0, 1e7, "Hz", lo_open=True))
    method: str = field(default="tustin", metadata=_choice("tustin", "zoh"))
    prewarp_hz: float | None = field(default=None, metadata=_optnum(1e-3, 1e6, "Hz"))
    delay: bool = field(default=False, metadata=_bool("one sample of computation delay"))
    max_norm_degradation: float = field(default=0.10, metadata=_num(0.0, 10.0, "-"))


@dataclass(frozen=True)
class Road:
    """Random road for simulations and reports (ISO 8608)."""

    iso_class: str = field(default="C", metadata=_choice(*"ABCDEFGH"))
    speed_kmh: float = field(default=30.0, metadata=_num(0.1, 300.0, "km/h", lo_open=True))
    duration: float = field(default=60.0, metadata=_num(0.01, 3600.0, "s", lo_open=True))
    seed: int = field(default=0, metadata=_int(0, 2**32 - 1))


@dataclass(frozen=True)
class Sensors:
    """Plausibility ranges of the controller's inputs: a reading beyond them (or NaN/Inf) makes the
    generated step return its safe output (0 A, 0 V) and set a fault status."""

    stroke_range: float | None = field(default=None, metadata=_optnum(
        1e-4, 10.0, "m", doc="|stroke| limit, at least limits.hmax (a smaller range faults in normal "
                             "travel); default 2 x limits.hmax (beyond the bump stops is not physical)"))
    body_velocity_range: float = field(default=5.0, metadata=_num(
        0.01, 100.0, "m/s", lo_open=True, doc="|body velocity| limit (10x the paper bump's peak road velocity)"))
    current_range: float | None = field(default=None, metadata=_optnum(
        0.01, 1e5, "A", doc="|measured current| limit, at least umax / phi (the largest commanded "
                             "current); default 2 x the motor's peak current"))


@dataclass(frozen=True)
class Robust:
    """Parameter box of `gen-controller robust` and of `--robust` designs: each entry is a relative
    half-width (0.1 = +/-10 % about the configured value) or an absolute [lo, hi] in the
    parameter's unit; unset = not uncertain. Any field of [vehicle] or [motor] may be listed."""

    ms: tuple[float, float] | float | None = field(default=(320.0, 450.0), metadata=_box(
        "vehicle", "sprung mass: empty car to +130 kg of passengers and luggage per corner"))
    mu: tuple[float, float] | float | None = field(default=None, metadata=_box("vehicle"))
    ku: tuple[float, float] | float | None = field(default=0.15, metadata=_box("vehicle", "tyre stiffness"))
    ks: tuple[float, float] | float | None = field(default=0.10, metadata=_box("vehicle", "spring"))
    cs: tuple[float, float] | float | None = field(default=0.20, metadata=_box("vehicle", "damper"))
    supply_voltage: tuple[float, float] | float | None = field(default=None, metadata=_box("motor"))
    rated_power: tuple[float, float] | float | None = field(default=None, metadata=_box("motor"))
    rated_speed_rpm: tuple[float, float] | float | None = field(default=None, metadata=_box("motor"))
    rated_torque: tuple[float, float] | float | None = field(default=None, metadata=_box("motor"))
    max_torque: tuple[float, float] | float | None = field(default=None, metadata=_box("motor"))
    rated_current: tuple[float, float] | float | None = field(default=None, metadata=_box("motor"))
    resistance: tuple[float, float] | float | None = field(default=0.20, metadata=_box(
        "motor", "winding resistance (temperature)"))
    inductance: tuple[float, float] | float | None = field(default=None, metadata=_box("motor"))
    phi: tuple[float, float] | float | None = field(default=0.05, metadata=_box(
        "motor", "screw-motor constant (magnet temperature, screw lead tolerance)"))

    def intervals(self, params: "Params") -> dict[str, tuple[str, float, float]]:
        """{name: (section, lo, hi)} of the listed parameters, absolute, in the parameter's unit."""
        out = {}
        for f in fields(self):
            spec = getattr(self, f.name)
            if spec is None:
                continue
            section = f.metadata["section"]
            nominal = getattr(getattr(params, section), f.name)
            if isinstance(spec, tuple):
                lo, hi = spec
            else:
                lo, hi = nominal * (1.0 - spec), nominal * (1.0 + spec)
            out[f.name] = (section, float(lo), float(hi))
        return out


@dataclass(frozen=True)
class Params:
    """Everything a design depends on. Immutable; build variants with :func:`dataclasses.replace`."""

    vehicle: Vehicle = field(default_factory=Vehicle)
    motor: Motor = field(default_factory=Motor)
    limits: Limits = field(default_factory=Limits)
    bump: Bump = field(default_factory=Bump)
    design: DesignSettings = field(default_factory=DesignSettings)
    current_loop: CurrentLoop = field(default_factory=CurrentLoop)
    anti_windup: AntiWindup = field(default_factory=AntiWindup)
    sampling: Sampling = field(default_factory=Sampling)
    road: Road = field(default_factory=Road)
    sensors: Sensors = field(default_factory=Sensors)
    robust: Robust = field(default_factory=Robust)

    # ---- derived quantities (SI) -------------------------------------------------------------
    @property
    def tyre_static_load(self) -> float:
        """Static tyre load (N): configured, or (ms + mu) g."""
        if self.limits.tyre_static_load is not None:
            return self.limits.tyre_static_load
        return (self.vehicle.ms + self.vehicle.mu) * G

    @property
    def i_max(self) -> float:
        """Current corresponding to umax (A)."""
        return self.limits.umax / self.motor.phi

    @property
    def bump_speed(self) -> float:
        """Bump passing speed (m/s)."""
        return self.bump.speed_kmh / 3.6

    @property
    def rho_bump(self) -> float:
        """Energy int(w^2 dt) of the bump's road velocity (m^2/s): Am^2 pi^2 V / (2 L)."""
        b = self.bump
        return b.height**2 * math.pi**2 * self.bump_speed / (2.0 * b.length)

    @property
    def rho(self) -> float:
        """Disturbance energy used by the peak constraints (m^2/s)."""
        return self.design.rho if self.design.rho is not None else self.rho_bump

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        """sha256 of the canonical JSON of every field: identifies the inputs of a design."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(blob.encode()).hexdigest()


# ---- validation ------------------------------------------------------------------------------

def _fmt_range(meta: dict) -> str:
    lo, hi, unit = meta["lo"], meta["hi"], meta.get("unit", "")
    left = "(" if meta.get("lo_open") else "["
    return f"allowed {left}{lo:g}, {hi:g}] {unit}".rstrip()


def _check_value(path: str, value: Any, meta: dict) -> Any:
    kind = meta["kind"]
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(path, value, "allowed true or false")
        return value
    if kind == "choice":
        if not isinstance(value, str) or value not in meta["choices"]:
            raise ConfigError(path, value, "allowed one of " + ", ".join(meta["choices"]))
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int) or not meta["lo"] <= value <= meta["hi"]:
            raise ConfigError(path, value, f"allowed an integer in [{meta['lo']}, {meta['hi']}]")
        return value
    if kind == "optnum" and value is None:
        return None
    if kind == "box":
        return _check_box(path, value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(path, value, "must be a number; " + _fmt_range(meta))
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range (e.g. 400 digits)
        raise ConfigError(path, value, _fmt_range(meta)) from None
    lo, hi = meta["lo"], meta["hi"]
    ok = math.isfinite(v) and (v > lo if meta.get("lo_open") else v >= lo) and v <= hi
    if not ok:
        raise ConfigError(path, value, _fmt_range(meta))
    return v


def _check_box(path: str, value: Any) -> Any:
    allowed = "allowed a relative half-width in [0, 1) or an absolute [lo, hi] with lo <= hi"
    if value is None:
        return None
    num = lambda v: not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
    if isinstance(value, (list, tuple)):
        if len(value) != 2 or not all(num(v) for v in value):
            raise ConfigError(path, value, allowed)
        lo, hi = float(value[0]), float(value[1])
        if lo > hi:
            raise ConfigError(path, list(value), f"lower bound {lo:g} > upper bound {hi:g}; {allowed}")
        return (lo, hi)
    if not num(value) or not 0.0 <= value < 1.0:
        raise ConfigError(path, value, allowed)
    return float(value)


def _check_robust_vertices(params: "Params") -> None:
    """Every vertex of the box must be a valid value of its parameter (e.g. no negative mass)."""
    box = params.robust.intervals(params)
    for name, (section, lo, hi) in box.items():
        meta = dict(next(f for f in fields(getattr(params, section)) if f.name == name).metadata)
        for v in (lo, hi):
            try:
                _check_value(f"{section}.{name}", v, meta)
            except ConfigError as exc:
                spec = getattr(params.robust, name)
                raise ConfigError(f"robust.{name}", list(spec) if isinstance(spec, tuple) else spec,
                                  f"vertex {section}.{name} = {v:g} is not physical ({exc.allowed})") from None


def _build(cls: type, data: dict, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(prefix or "config", data, "must be a table")
    known = {f.name: f for f in fields(cls)}
    for key in data:
        if key not in known:
            shown_key = key if len(key) <= 80 else key[:80] + "..."
            where = f"{prefix}.{shown_key}" if prefix else shown_key
            raise ConfigError(where, data[key], "unknown key; allowed keys: " + ", ".join(known))
    kwargs = {}
    for name, f in known.items():
        path = f"{prefix}.{name}" if prefix else name
        if name not in data:
            continue
        value = data[name]
        sub = f.default_factory() if f.default_factory is not dataclasses.MISSING else None  # type: ignore[misc]
        if sub is not None and is_dataclass(sub):
            kwargs[name] = _build(type(sub), value, path)
        else:
            kwargs[name] = _check_value(path, value, dict(f.metadata))
    return cls(**kwargs)


def validate(params: Params) -> Params:
    """Check every field of ``params`` (also one built in code) and the cross-field rules."""
    def walk(obj: Any, prefix: str) -> None:
        for f in fields(obj):
            path = f"{prefix}.{f.name}" if prefix else f.name
            val = getattr(obj, f.name)
            if is_dataclass(val):
                walk(val, path)
            else:
                _check_value(path, val, dict(f.metadata))
    walk(params, "")
    s = params.sampling
    if s.rate_lower < s.rate_upper:
        raise ConfigError("sampling.rate_lower", s.rate_lower,
                          f"allowed >= sampling.rate_upper ({s.rate_upper:g} Hz)")
    if abs(s.rate_lower / s.rate_upper - round(s.rate_lower / s.rate_upper)) > 1e-9:
        raise ConfigError("sampling.rate_lower", s.rate_lower,
                          f"allowed an integer multiple of sampling.rate_upper ({s.rate_upper:g} Hz)")
    if s.prewarp_hz is not None and s.prewarp_hz >= s.rate_upper / 2:
        raise ConfigError("sampling.prewarp_hz", s.prewarp_hz,
                          f"allowed below the upper Nyquist frequency {s.rate_upper / 2:g} Hz")
    if 1.0 / params.road.duration > s.rate_upper:
        raise ConfigError("road.duration", params.road.duration,
                          f"allowed >= one upper-loop sample, 1 / sampling.rate_upper = {1 / s.rate_upper:g} s")
    sens = params.sensors
    if sens.stroke_range is not None and sens.stroke_range < params.limits.hmax:
        raise ConfigError("sensors.stroke_range", sens.stroke_range,
                          f"allowed >= limits.hmax ({params.limits.hmax:g} m): a smaller range would fault "
                          "in normal travel")
    if sens.current_range is not None and sens.current_range < params.i_max:
        raise ConfigError("sensors.current_range", sens.current_range,
                          f"allowed >= limits.umax / motor.phi ({params.i_max:g} A, the largest commanded "
                          "current): a smaller range would fault in normal operation")
    if params.motor.max_torque < params.motor.rated_torque:
        raise ConfigError("motor.max_torque", params.motor.max_torque,
                          f"allowed >= motor.rated_torque ({params.motor.rated_torque:g} N m)")
    _check_robust_vertices(params)
    return params


def from_dict(data: dict) -> Params:
    """Params from a nested dict (a parsed TOML file); missing keys keep the defaults."""
    return validate(_build(Params, data, ""))


MAX_CONFIG_BYTES = 1 << 20  # a config is a few kB; anything over 1 MiB is not one


def _read_config(path: str | Path) -> bytes:
    """The bytes of a config file: only a regular file, at most :data:`MAX_CONFIG_BYTES`.

    A FIFO, device (``/dev/zero``), socket or directory is refused without reading it; the file
    is opened non-blocking so that one swapped for a FIFO after the check cannot block either.
    """
    import os
    import stat
    shown = str(path)
    if shown == "":
        raise ConfigError("--config", shown, "must name a TOML file")
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            kind = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                    else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a file")
            raise ConfigError("--config", shown, f"is {kind}; allowed a regular TOML file")
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise ConfigError("--config", shown, "is not a regular file; allowed a regular TOML file")
            chunks, size = [], 0
            while size <= MAX_CONFIG_BYTES:
                chunk = os.read(fd, MAX_CONFIG_BYTES + 1 - size)
                if not chunk:
                    break
                chunks.append(chunk)
                size += len(chunk)
        finally:
            os.close(fd)
    except OSError as exc:
        raise ConfigError("--config", shown, f"cannot be read ({exc.strerror or exc})") from None
    data = b"".join(chunks)
    if len(data) > MAX_CONFIG_BYTES:
        raise ConfigError("--config", shown, f"is larger than {MAX_CONFIG_BYTES >> 20} MiB; "
                                             "allowed a TOML config of at most 1 MiB")
    return data


def parse_toml(data: bytes, shown: str = "--config") -> dict:
    """Parse the bytes of a TOML config into a dict, every failure a one-line ConfigError.

    A leading UTF-8 byte-order mark (written by some Windows editors) is skipped; text that is not
    UTF-8, a syntax error, a number too large for Python (over 4300 digits) and arrays nested too
    deeply for the parser are refused with the reason.
    """
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]  # UTF-8 BOM: TOML is UTF-8 anyway; tomllib would call it an invalid statement
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError("--config", shown, f"is not UTF-8 text (byte {exc.start}; TOML files are UTF-8)") from None
    _check_key_depth(text, shown)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--config", shown, f"is not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError("--config", shown, "is not a usable TOML file (arrays or tables nested too deeply)") from None
    except (ValueError, OverflowError) as exc:  # e.g. an integer literal over 4300 digits
        reason = str(exc).split(";")[0].splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError("--config", shown, f"is not a usable TOML file ({reason[:120]})") from None


MAX_KEY_DEPTH = 32  # the schema is 3 levels deep; tomllib's time and memory grow as depth^2


def _check_key_depth(text: str, shown: str) -> None:
    """Refuse dotted keys or table headers with more than :data:`MAX_KEY_DEPTH` parts before
    parsing: a 200 kB key ``a.a.a...`` makes tomllib allocate tens of GB."""
    for number, line in enumerate(text.splitlines(), 1):
        line = line.lstrip()
        key = line[1:line.find("]")] if line.startswith("[") else line.partition("=")[0]
        if key.count(".") >= MAX_KEY_DEPTH:
            raise ConfigError("--config", shown, f"line {number}: a key nested more than {MAX_KEY_DEPTH} "
                                                 "levels deep; allowed the sections of the schema")


def load(path: str | Path | None) -> Params:
    """Load a TOML config (``None``: the built-in default) and validate it.

    Only a regular file of at most 1 MiB is read (see :func:`parse_toml` for the text rules).
    """
    if path is None:
        return validate(Params())
    data = parse_toml(_read_config(path), str(path))
    try:
        return from_dict(data)
    except RecursionError:
        raise ConfigError("--config", str(path), "is not a usable config (values nested too deeply)") from None


def override(params: Params, section: str, **changes: Any) -> Params:
    """Return ``params`` with fields of one section replaced, validated (``section`` may be dotted)."""
    parts = section.split(".")
    objs = [params]
    for part in parts:
        objs.append(getattr(objs[-1], part))
    new = replace(objs[-1], **changes)
    for obj, part in zip(reversed(objs[:-1]), reversed(parts)):
        new = replace(obj, **{part: new})
    return validate(new)
