"""Energy bookkeeping, power sign conventions, W_k weighting and constraint timing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from codegen import road as R
from codegen.energy import time_beyond, wk_filter, wk_gain
from codegen.simulate import metrics, run


@pytest.mark.parametrize("scheme", ["S1", "S3", "passive-short"])
@pytest.mark.parametrize("road_kind", ["bump", "iso8608"])
def test_energy_balance(default_params, scheme, road_kind):
    """Mechanical work in = terminal energy out + copper loss + magnetic energy change (1e-6)."""
    p = default_params
    road = R.from_params(p, road_kind, duration=10.0 if road_kind == "iso8608" else None)
    res = run(p, scheme, road)
    e = res.energy_totals
    lhs = e["mech_in"]
    rhs = e["terminal"] + e["copper"] + e["magnetic_change"]
    assert abs(lhs) > 1.0                      # there is energy to account for
    assert abs(lhs - rhs) <= 1e-6 * abs(lhs)
    assert metrics(res)["energy_balance_rel_error"] < 1e-6


def test_exact_energies_agree_with_fine_trapezoid(default_params):
    """The Van Loan quadrature against plain trapezoids of the sampled powers on a fine step."""
    p = default_params
    res = run(p, "S1", R.bump(p, duration=1.5), substeps=8)
    pw = res.powers
    for name in ("mech_in", "copper", "terminal"):
        if name == "terminal":   # U is piecewise constant: U of each step times its mean current
            I_mid = 0.5 * (res.current[:-1] + res.current[1:])
            trap = np.sum(-res.voltage[:-1] * I_mid) * res.h
        else:
            trap = np.trapezoid(pw[name], res.t)
        # trapezoid vs the exact per-step quadrature at h = 12.5 us: O((w h)^2), < 1e-5 for content below 100
        # Hz; 2e-4
        assert res.energy_totals[name] == pytest.approx(trap, rel=2e-4), name


def test_power_signs(default_params):
    """A short-circuited motor only dissipates: nothing reaches the terminals (U = 0), the car gives
    mechanical power, and the physical regen power is ~0, while eq. (25) as printed reports a large
    negative value (docs/design-notes.md#recovered-power-sign)."""
    p = default_params
    m = metrics(run(p, "passive-short", R.iso8608("C", 30, 10, 1)))
    assert m["avg_power_terminal_w"] == 0.0
    assert m["avg_power_mech_in_w"] > 1.0
    # short circuit: mech_in - copper is only the stored L I^2 / 2 change over 10 s (the current ends near 0);
    # 1 %
    assert m["avg_power_mech_in_w"] == pytest.approx(m["avg_power_copper_w"], rel=0.01)
    assert abs(m["avg_power_regen_w"]) < 0.01 * m["avg_power_mech_in_w"]
    assert m["avg_power_eq25_w"] == pytest.approx(-2 * m["avg_power_mech_in_w"], rel=0.01)
    mo = metrics(run(p, "passive", R.iso8608("C", 30, 2, 1)))
    assert mo["avg_power_mech_in_w"] == 0.0 and mo["peak_force_ratio"] == 0.0


def test_wk_weighting_against_iso_2631_table():
    # ISO 2631-1:1997 Table 3, W_k x 1000 at 1, 2, 4, 8, 16, 31.5 Hz
    f = np.array([1.0, 2.0, 4.0, 8.0, 16.0, 31.5])
    table = np.array([482, 531, 967, 1036, 768, 405]) / 1000
    # ISO 2631-1 Table 3 lists W_k at the nominal 1/3-octave centres to 3 digits (+-0.05 %); exact vs nominal
    # frequency moves it up to 1.4 %
    np.testing.assert_allclose(wk_gain(f), table, rtol=0.015)


def test_wk_digital_filter_gain():
    fs = 10000.0
    t = np.arange(int(20 * fs)) / fs
    for f in (1.0, 6.3):
        y = wk_filter(np.sin(2 * math.pi * f * t), fs)
        rms = np.sqrt(np.mean(y[len(y) // 2:] ** 2))
        # 20 s of a 1 or 6.3 Hz sine at 10 kHz: the W_k filter's transient is gone in the kept half; bilinear
        # warping < 1e-5; 2e-3
        assert rms * math.sqrt(2) == pytest.approx(float(wk_gain(f)[0]), rel=2e-3)


def test_time_beyond():
    t = np.linspace(0, 1, 20001)
    # |2 sin(2 pi t)| > 1 for 2/3 of a period
    assert time_beyond(t, 2 * np.sin(2 * np.pi * t)) == pytest.approx(2 / 3, rel=1e-6)
    assert time_beyond(t, 0.5 * np.ones_like(t)) == 0.0
