"""Road inputs: ISO 8608 spectra, the paper's bump, step and sweep, input validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig

from codegen import road as R
from codegen.errors import ConfigError


def _band_power_iso(n1: float, n2: float, gd0: float) -> float:
    # int_n1^n2 Gd0 (n0/n)^2 dn, independent of the generator's code
    return gd0 * 0.1**2 * (1.0 / n1 - 1.0 / n2)


def test_iso_class_values():
    # ISO 8608 Table 1 value, stored as the same decimal: exact; approx's default rel 1e-6 is slack only
    assert R.iso_gd0("A") == pytest.approx(16e-6)
    assert R.iso_gd0("C") == pytest.approx(256e-6)   # docs/design-notes.md#road-roughness: not the printed 2.56e-6
    assert R.iso_gd0("H") == pytest.approx(16e-6 * 4**7)


def test_iso_psd_matches_octave_bands():
    """Displacement PSD, seen along the time axis as the plant sees it, in each octave band of
    0.05-2 cycles/m within 10 % of ISO 8608 (average of 6 seeds)."""
    V_kmh, T, fs = 30.0, 200.0, 400.0
    V = V_kmh / 3.6
    edges = [(0.05, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, 0.8), (0.8, 1.6), (1.6, 2.0)]  # last one clipped at 2
    acc = np.zeros(len(edges))
    seeds = range(6)
    for seed in seeds:
        road = R.iso8608("C", V_kmh, T, seed)
        t = np.arange(int(T * fs) + 1) / fs
        w = road.velocity_avg(t)                      # what drives the plant
        xg = np.concatenate([[0.0], np.cumsum(w / fs)])
        f, Gt = sig.welch(xg, fs=fs, nperseg=2**15)   # one-sided, m^2/Hz
        n, Gn = f / V, Gt * V                         # spatial: cycles/m, m^3
        for i, (n1, n2) in enumerate(edges):
            sel = (n >= n1) & (n <= n2)
            acc[i] += np.trapezoid(Gn[sel], n[sel]) / _band_power_iso(n[sel][0], n[sel][-1], 256e-6)
    ratio = acc / len(seeds)
    # per-seed spread of the band estimate measured over seeds 0-5: std <= 0.15 (lowest band), so the 6-seed
    # mean's sigma ~0.06; 10 %
    assert np.all(np.abs(ratio - 1) < 0.10), ratio


def test_road_velocity_is_white_at_the_iso_level():
    """w = dxg/dt is white with one-sided PSD (2 pi n0)^2 Gd(n0) V (docs/design-notes.md#road-roughness: one-sided)."""
    V_kmh, fs = 54.0, 2000.0
    V = V_kmh / 3.6
    levels = []
    for seed in range(4):
        road = R.iso8608("D", V_kmh, 60.0, seed)
        w = road.velocity_avg(np.arange(int(60 * fs) + 1) / fs)
        f, S = sig.welch(w, fs=fs, nperseg=4096)
        levels.append(np.mean(S[(f > 2) & (f < 20)]))
    expected = (2 * math.pi * 0.1) ** 2 * 1024e-6 * V
    # 4 seeds x 57 Welch segments over 37 bins: per-seed spread measured 3.5 % (seeds 0-3), so the mean's
    # sigma ~1.7 %; 5 % ~ 3 sigma
    assert np.mean(levels) == pytest.approx(expected, rel=0.05)


def test_iso_reproducible_and_class_scaling():
    t = np.linspace(0, 5, 5001)
    a = R.iso8608("C", 30, 5, 7).displacement(t)
    b = R.iso8608("C", 30, 5, 7).displacement(t)
    c = R.iso8608("C", 30, 5, 8).displacement(t)
    d = R.iso8608("D", 30, 5, 7).displacement(t)
    np.testing.assert_array_equal(a, b)
    # two seeds of a class-C road (displacement rms of the order of 1 cm) differ by about that; 1 mm is
    # far below it
    assert np.max(np.abs(a - c)) > 1e-3
    np.testing.assert_allclose(d, 2 * a, rtol=1e-12, atol=1e-15)   # 4x PSD -> 2x amplitude
    assert a[0] == 0.0


def test_bump_shape_and_energy(default_params):
    p = default_params
    road = R.bump(p)
    V = 30 / 3.6
    t_half = 2.5 / V
    # cos(pi) at the bump's crest: a few ulps
    assert road.displacement(np.array([t_half]))[0] == pytest.approx(0.1, rel=1e-12)
    # outside the bump the displacement is exactly 0; approx is only for the list comparison
    assert road.displacement(np.array([0.0, 5 / V + 0.1])).tolist() == pytest.approx([0.0, 0.0])
    # rho = Am^2 pi^2 V / (2 L) (docs/design-notes.md#energy-to-peak-guarantee) = 0.0822 m^2/s
    assert road.energy(1e-5) == pytest.approx(0.1**2 * math.pi**2 * V / 10, rel=1e-6)
    # the design notes quote 0.0822 m^2/s (3 significant digits: +-5e-5); abs 1e-4
    assert road.energy(1e-5) == pytest.approx(0.0822, abs=1e-4)


def test_step_and_sweep():
    st = R.step(height=0.04, speed_kmh=36, rise_length=0.05, duration=1.0, t_start=0.1)
    x = st.displacement(np.array([0.0, 0.1, 0.1025, 0.2, 0.9]))
    # the ramp evaluated at its breakpoints: a few ulps of 0.04 m (~1e-17); atol 1e-12 m
    np.testing.assert_allclose(x, [0, 0, 0.02, 0.04, 0.04], atol=1e-12)
    w = st.velocity_avg(np.linspace(0, 1, 10001))
    assert w.max() == pytest.approx(10 * 0.04 / 0.05, rel=1e-9)   # V h / rise_length
    sw = R.sine_sweep(amplitude=0.01, f_start=1, f_end=10, duration=5)
    xs = sw.displacement(np.linspace(0, 5, 50001))
    # the envelope is 0 at both ends (|xs[-1]| only the round-off of the phase, ~1e-16 m); between the
    # fades the sampled peak of a <= 10 Hz sine at 0.1 ms is within 1 - cos(pi 10 Hz 0.1 ms) ~ 5e-6 of A
    A = 0.01
    assert xs[0] == 0 and abs(xs[-1]) < 1e-12 and A * (1 - 1e-4) < np.max(np.abs(xs)) <= A


@pytest.mark.parametrize("kw, field", [({"iso_class": "Z"}, "--class"), ({"speed_kmh": -5}, "--speed"),
                                        ({"duration": 0}, "--duration"), ({"seed": -1}, "--seed")])
def test_bad_iso_inputs(kw, field):
    args = {"iso_class": "C", "speed_kmh": 30, "duration": 10, "seed": 0} | kw
    with pytest.raises(ConfigError) as ei:
        R.iso8608(**args)
    assert ei.value.field == field and "\n" not in str(ei.value)


def test_from_params(default_params):
    r = R.from_params(default_params, "iso8608", iso_class="B", duration=2.0)
    # a division of decimals: 1 ulp; approx's default rel 1e-6 is slack only
    assert r.name == "iso8608-B" and r.duration == 2.0 and r.speed == pytest.approx(30 / 3.6)
    b = R.from_params(default_params, "bump", speed_kmh=60)
    # a division of decimals: 1 ulp; approx's default rel 1e-6 is slack only
    assert b.speed == pytest.approx(60 / 3.6)
    with pytest.raises(ConfigError):
        R.from_params(default_params, "gravel")
