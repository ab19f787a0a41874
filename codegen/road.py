"""Road inputs: the paper's bump, ISO 8608 random roads (classes A-H), a step and a sine sweep.

A :class:`Road` is a road *displacement* profile xg(t) (m) as seen by a wheel travelling at constant
speed, over ``[0, duration]`` s. The model is driven by the road velocity w = dxg/dt; the simulator
holds w constant over each plant step and uses the step average

    w_k = (xg(t_{k+1}) - xg(t_k)) / (t_{k+1} - t_k)            (:meth:`Road.velocity_avg`)

so the integrated road displacement is exact at every plant sample, whatever the step, and halving
the step resolves the same road more finely instead of drawing a new one.

ISO 8608 (2016): one-sided displacement PSD Gd(n) = Gd(n0) (n / n0)^-2, n0 = 0.1 cycles/m, waviness 2,
Gd(n0) = 16e-6 x 4^k m^3 for class A (k = 0) to H (k = 7); class C is 256e-6 m^3 (the paper prints
2.56e-6, a misprint: docs/design-notes.md#road-roughness). In time at speed V the road velocity is then white with the one-sided
PSD (2 pi n0)^2 Gd(n0) V (m^2/s^2/Hz), the paper's model. The profile is synthesised in the spatial
frequency domain (independent Gaussian Fourier coefficients, seeded, reproducible) on a grid of
``dx`` = 0.01 m with Gd exactly ISO from 0.011 cycles/m up to the grid's Nyquist 50 cycles/m (the
1/n^2 law continued beyond 2.83 cycles/m, so w stays white as in the paper) and flat at Gd(0.011)
below 0.011 cycles/m (finite variance instead of a random walk). It is linearly interpolated in
between grid points (attenuation < 2 % below 2.83 cycles/m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import ConfigError
from .params import Params

ISO_CLASSES = "ABCDEFGH"
ISO_N0 = 0.1             # cycles/m
ISO_N_MIN = 0.011        # cycles/m: lower end of ISO 8608's range
ISO_N_MAX = 2.83         # cycles/m: upper end
KINDS = ("bump", "iso8608", "step", "sweep")


def iso_gd0(iso_class: str) -> float:
    """Gd(n0) (m^3) of an ISO 8608 class, geometric mean of the class: 16e-6 x 4^k, A = 0."""
    if not isinstance(iso_class, str) or iso_class.upper() not in ISO_CLASSES or len(iso_class) != 1:
        raise ConfigError("--class", iso_class, "allowed one of " + ", ".join(ISO_CLASSES))
    return 16e-6 * 4.0 ** ISO_CLASSES.index(iso_class.upper())


def velocity_psd(iso_class: str, speed_kmh: float) -> float:
    """One-sided PSD (m^2/s^2/Hz) of the road velocity w = dxg/dt of an ISO 8608 class driven at a
    constant speed: (2 pi n0)^2 Gd(n0) V, V = ``speed_kmh`` / 3.6 (m/s). With waviness 2 it is white
    (docs/design-notes.md#road-roughness).

    Parameters
    ----------
    iso_class : "A" ... "H".
    speed_kmh : speed, km/h.
    """
    return (2 * math.pi * ISO_N0) ** 2 * iso_gd0(iso_class) * (speed_kmh / 3.6)


def velocity_intensity(iso_class: str, speed_kmh: float) -> float:
    """Intensity q (m^2/s) of the white road velocity of :func:`velocity_psd`:
    E[w(t) w(s)] = q delta(t - s), i.e. half the one-sided PSD, so that an output of a stable,
    strictly proper linear system G driven by w has the variance q ||G||_2^2 (the H2 designs'
    road, :mod:`codegen.synthesis.h2`).

    Parameters
    ----------
    iso_class : "A" ... "H".
    speed_kmh : speed, km/h.
    """
    return 0.5 * velocity_psd(iso_class, speed_kmh)


def iso_psd(n: np.ndarray, iso_class: str) -> np.ndarray:
    """ISO 8608 one-sided displacement PSD Gd(n) (m^3) at spatial frequencies n (cycles/m)."""
    n = np.asarray(n, float)
    return iso_gd0(iso_class) * (ISO_N0 / n) ** 2


@dataclass(frozen=True)
class Road:
    """A road displacement profile versus time.

    Attributes
    ----------
    name : label ("bump", "iso8608-C", ...).
    duration : s.
    speed : vehicle speed (m/s).
    profile : xg(t), vectorised, t in s -> m.
    info : description for reports and JSON.
    """

    name: str
    duration: float
    speed: float
    profile: Callable[[np.ndarray], np.ndarray]
    info: dict = field(default_factory=dict)

    def displacement(self, t: np.ndarray) -> np.ndarray:
        """Road displacement xg (m) at times t (s), shape of t."""
        return np.asarray(self.profile(np.asarray(t, float)), float)

    def velocity_avg(self, t_edges: np.ndarray) -> np.ndarray:
        """Average road velocity (m/s) over each interval of ``t_edges`` (shape (n+1,)) -> (n,)."""
        t_edges = np.asarray(t_edges, float)
        xg = self.displacement(t_edges)
        return np.diff(xg) / np.diff(t_edges)

    def energy(self, dt: float = 1e-4) -> float:
        """int w^2 dt (m^2/s) at resolution dt: the disturbance energy rho of docs/design-notes.md#energy-to-peak-guarantee."""
        n = max(1, int(round(self.duration / dt)))
        t = np.linspace(0.0, self.duration, n + 1)
        w = self.velocity_avg(t)
        return float(np.sum(w * w) * (t[1] - t[0]))


# the same bounds as the config fields road.duration and road.speed_kmh (codegen.params)
_UPPER = {"s": 3600.0, "km/h": 300.0}


def _check_positive(fieldname: str, value: float, unit: str) -> float:
    hi = _UPPER.get(unit, math.inf)
    if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
            or value <= 0 or value > hi):
        rng = f"(0, {hi:g}] {unit}" if math.isfinite(hi) else f"a positive, finite number in {unit}"
        raise ConfigError(fieldname, value, f"allowed {rng}")
    return float(value)


def bump(params: Params, duration: float | None = None, t_start: float = 0.0) -> Road:
    """The paper's bump xg = (Am/2)(1 - cos(2 pi V t / L)) for 0 <= V (t - t_start) <= L, else 0.

    Parameters
    ----------
    params : ``params.bump`` gives Am (m), L (m) and the speed (km/h).
    duration : s, default 3 s (the car settles within it); must cover the bump.
    t_start : s, when the wheel reaches the bump.
    """
    b = params.bump
    V = params.bump_speed
    t_bump = b.length / V
    duration = 3.0 if duration is None else _check_positive("--duration", duration, "s")
    am, length = b.height, b.length

    def profile(t: np.ndarray) -> np.ndarray:
        s = np.clip(V * (t - t_start), 0.0, length)
        return 0.5 * am * (1.0 - np.cos(2.0 * np.pi * s / length))

    return Road(name="bump", duration=duration, speed=V, profile=profile,
                info={"kind": "bump", "height_m": am, "length_m": length, "speed_kmh": b.speed_kmh,
                      "t_start_s": t_start, "t_bump_s": t_bump, "energy_m2_s": params.rho_bump})


def iso8608(iso_class: str = "C", speed_kmh: float = 30.0, duration: float = 60.0, seed: int = 0,
            dx: float = 0.01) -> Road:
    """ISO 8608 random road of a class, at constant speed, seeded (see module docstring).

    Parameters
    ----------
    iso_class : "A" ... "H".
    speed_kmh : km/h, > 0.
    duration : s, > 0.
    seed : non-negative integer; the same seed gives the same road (numpy default_rng).
    dx : spatial grid (m).
    """
    gd0 = iso_gd0(iso_class)
    iso_class = iso_class.upper()
    speed_kmh = _check_positive("--speed", speed_kmh, "km/h")
    duration = _check_positive("--duration", duration, "s")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError("--seed", seed, "allowed a non-negative integer")
    V = speed_kmh / 3.6
    length = V * duration
    n_pts = 1 << max(10, int(math.ceil(math.log2(length / dx + 2))))
    rng = np.random.default_rng(int(seed))
    nf = n_pts // 2 + 1
    n = np.arange(nf) / (n_pts * dx)                       # cycles/m
    G = np.zeros(nf)
    G[1:] = gd0 * (ISO_N0 / np.maximum(n[1:], ISO_N_MIN)) ** 2
    G[-1] = 0.0                                           # no energy in the Nyquist bin
    dn = 1.0 / (n_pts * dx)
    # irfft: x_k = (1/N) sum X_j e^{2 pi i j k / N}; a bin 0 < j < N/2 contributes 2 |X_j|^2 / N^2 to
    # the variance, which must equal G(n_j) dn: E|X_j|^2 = G dn N^2 / 2, i.e. each of Re, Im has
    # variance G dn N^2 / 4.
    s = np.sqrt(G * dn) * n_pts / 2.0
    X = s * (rng.standard_normal(nf) + 1j * rng.standard_normal(nf))
    xg = np.fft.irfft(X, n_pts)
    xg = xg - xg[0]                                       # start on the level: x(0) = 0
    grid = np.arange(n_pts) * dx

    def profile(t: np.ndarray) -> np.ndarray:
        return np.interp(V * t, grid, xg)

    return Road(name=f"iso8608-{iso_class}", duration=duration, speed=V, profile=profile,
                info={"kind": "iso8608", "class": iso_class, "gd_n0_m3": gd0, "n0": ISO_N0,
                      "speed_kmh": speed_kmh, "seed": int(seed), "dx_m": dx,
                      "velocity_psd_one_sided": velocity_psd(iso_class, speed_kmh)})


def step(height: float = 0.05, speed_kmh: float = 30.0, rise_length: float = 0.05,
         duration: float = 2.0, t_start: float = 0.1) -> Road:
    """A pothole edge: a ramp of ``height`` (m, may be negative) over ``rise_length`` (m).

    The ramp is linear in distance, so w is a rectangular pulse of height V height / rise_length.
    """
    if isinstance(height, bool) or not isinstance(height, (int, float)) or not math.isfinite(height):
        raise ConfigError("height", height, "allowed a finite number in m")
    speed_kmh = _check_positive("--speed", speed_kmh, "km/h")
    rise_length = _check_positive("rise_length", rise_length, "m")
    duration = _check_positive("--duration", duration, "s")
    V = speed_kmh / 3.6

    def profile(t: np.ndarray) -> np.ndarray:
        return height * np.clip(V * (t - t_start) / rise_length, 0.0, 1.0)

    return Road(name="step", duration=duration, speed=V, profile=profile,
                info={"kind": "step", "height_m": height, "rise_length_m": rise_length,
                      "speed_kmh": speed_kmh, "t_start_s": t_start})


def sine_sweep(amplitude: float = 0.005, f_start: float = 0.5, f_end: float = 20.0,
               duration: float = 20.0) -> Road:
    """Exponential sine sweep xg = A sin(phase(t)) from ``f_start`` to ``f_end`` Hz over ``duration``.

    The amplitude fades in and out over the first and last cycle of ``f_start`` / ``f_end`` so the
    road velocity starts and ends at zero.
    """
    amplitude = _check_positive("amplitude", amplitude, "m")
    f_start = _check_positive("f_start", f_start, "Hz")
    f_end = _check_positive("f_end", f_end, "Hz")
    duration = _check_positive("--duration", duration, "s")
    k = math.log(f_end / f_start) / duration

    def profile(t: np.ndarray) -> np.ndarray:
        if abs(k) < 1e-12:
            phase = 2 * np.pi * f_start * t
        else:
            phase = 2 * np.pi * f_start * (np.exp(k * t) - 1.0) / k
        t_in, t_out = 1.0 / f_start, 1.0 / f_end
        env = np.clip(t / t_in, 0, 1) * np.clip((duration - t) / t_out, 0, 1)
        env = env * env * (3 - 2 * env)                 # smoothstep: C1 envelope
        return amplitude * env * np.sin(phase)

    return Road(name="sweep", duration=duration, speed=0.0, profile=profile,
                info={"kind": "sweep", "amplitude_m": amplitude, "f_start_hz": f_start,
                      "f_end_hz": f_end})


def from_params(params: Params, kind: str, *, iso_class: str | None = None,
                speed_kmh: float | None = None, duration: float | None = None,
                seed: int | None = None) -> Road:
    """Road of a kind from the parameters, with optional overrides (CLI entry point).

    ``bump`` takes its height and length from ``params.bump``, speed from ``speed_kmh`` or
    ``params.bump.speed_kmh``; ``iso8608`` takes its defaults from ``params.road``.
    """
    if kind not in KINDS:
        raise ConfigError("--road", kind, "allowed one of " + ", ".join(KINDS))
    if speed_kmh is not None:
        speed_kmh = _check_positive("--speed", speed_kmh, "km/h")
    if duration is not None:
        duration = _check_positive("--duration", duration, "s")
    if kind == "bump":
        if speed_kmh is not None:
            from .params import override
            params = override(params, "bump", speed_kmh=float(speed_kmh))
        return bump(params, duration)
    if kind == "iso8608":
        r = params.road
        return iso8608(iso_class if iso_class is not None else r.iso_class,
                       speed_kmh if speed_kmh is not None else r.speed_kmh,
                       duration if duration is not None else r.duration,
                       seed if seed is not None else r.seed)
    if kind == "step":
        return step(speed_kmh=speed_kmh or params.bump.speed_kmh, duration=duration or 2.0)
    return sine_sweep(duration=duration or 20.0)
