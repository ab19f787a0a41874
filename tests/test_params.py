"""Parameters: defaults from the paper, TOML overrides, one-line validation errors."""

from __future__ import annotations

import math

import pytest

from codegen import params as P
from codegen.errors import ConfigError


def test_defaults_are_the_papers_tables():
    p = P.load(None)
    assert (p.vehicle.ms, p.vehicle.mu, p.vehicle.ku, p.vehicle.ks, p.vehicle.cs) == (320, 40, 200000, 18000, 1000)
    assert (p.limits.hmax, p.limits.umax) == (0.08, 1000)
    assert (p.motor.supply_voltage, p.motor.resistance, p.motor.inductance, p.motor.phi) == (48, 0.92, 0.3, 90)
    # (320 + 40) x 9.8 in floats: 1 ulp; approx's default rel 1e-6 is slack only
    assert p.tyre_static_load == pytest.approx((320 + 40) * 9.8)
    # bump energy Am^2 pi^2 V / (2 L) (docs/design-notes.md#energy-to-peak-guarantee): 0.0822 m^2/s
    assert p.rho_bump == pytest.approx(0.1**2 * math.pi**2 * (30 / 3.6) / 10, rel=1e-12)
    # the design notes quote 0.0822 (3 significant digits: +-5e-5); abs 1e-4
    assert p.rho_bump == pytest.approx(0.0822, abs=1e-4)


def test_toml_overrides_a_subset(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[vehicle]\nms = 350\n[design.pole_region]\ndisk_radius = 900.0\n")
    p = P.load(f)
    assert p.vehicle.ms == 350.0 and p.vehicle.mu == 40.0
    assert p.design.pole_region.disk_radius == 900.0
    assert p.digest() != P.load(None).digest()


@pytest.mark.parametrize("text, field", [
    ("[vehicle]\nms = -320\n", "vehicle.ms"),
    ("[vehicle]\nms = nan\n", "vehicle.ms"),
    ("[vehicle]\nmass = 320\n", "vehicle.mass"),
    ("[limits]\nhmax = 80\n", "limits.hmax"),
    ("[vehicle]\nks = \"stiff\"\n", "vehicle.ks"),
    ("[chassis]\nms = 1\n", "chassis"),
    ("[design]\nmode = \"best\"\n", "design.mode"),
    ("[motor]\nresistance = 0\n", "motor.resistance"),
    ("[motor]\ninductance = inf\n", "motor.inductance"),
    ("[sampling]\nrate_upper = 1000\nrate_lower = 1500\n", "sampling.rate_lower"),
    ("[design.pole_region]\nmax_angle_deg = 95\n", "design.pole_region.max_angle_deg"),
    ("[road]\niso_class = \"Z\"\n", "road.iso_class"),
    ("[road]\nseed = 1.5\n", "road.seed"),
    ("[sampling]\ndelay = 1\n", "sampling.delay"),
    ("vehicle = 3\n", "vehicle"),
    ("[sensors]\nbody_velocity_range = -1\n", "sensors.body_velocity_range"),
    ("[sensors]\nstroke_range = 0\n", "sensors.stroke_range"),
    ("[sensors]\ncurrent_range = \"big\"\n", "sensors.current_range"),
])
def test_bad_field_is_named_with_value_and_range(tmp_path, text, field):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as ei:
        P.load(f)
    msg = str(ei.value)
    assert "\n" not in msg
    assert msg.startswith(field + " = ")
    assert "allowed" in msg or "must be" in msg


def test_invalid_toml_and_missing_file(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("[vehicle\nms=1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        P.load(f)
    with pytest.raises(ConfigError, match="cannot be read"):
        P.load(tmp_path / "nope.toml")
    f.write_bytes(b"\xff\xfe[vehicle]")
    with pytest.raises(ConfigError, match="not UTF-8"):
        P.load(f)


def test_override_validates():
    p = P.load(None)
    assert P.override(p, "design.pole_region", disk_radius=0.0).design.pole_region.disk_radius == 0.0
    with pytest.raises(ConfigError, match="limits.hmax"):
        P.override(p, "limits", hmax=80.0)


def test_shipped_example_config_loads():
    from pathlib import Path
    p = P.load(Path(__file__).resolve().parent.parent / "examples" / "heavier_car.toml")
    assert p.vehicle.ms == 420.0 and p.sampling.rate_upper == 2000.0 and p.vehicle.mu == 40.0


def test_shipped_500hz_config_gives_a_valid_emission():
    from pathlib import Path

    from codegen.emit import build
    p = P.load(Path(__file__).resolve().parent.parent / "examples" / "realtime_500hz.toml")
    assert (p.sampling.rate_upper, p.sampling.rate_lower) == (500.0, 5000.0)
    em = build(p, "S1")                 # the sampled design passes its verification at 500 Hz
    assert em.discrete.verification.stable and em.manifest["ts_upper"] == 0.002


def test_sensor_plausibility_ranges_reach_the_c_and_the_dbc(tmp_path):
    """params.sensors: defaults (2 hmax, 5 m/s, 2 x peak motor current) and an override that
    changes the emitted range constants and the DBC's signal ranges."""
    import cantools

    from codegen.canbus import dbc
    from codegen.discretize import InputRanges
    from codegen.emit import build

    d = P.load(None)
    r = InputRanges.for_params(d)
    m = d.motor
    assert (r.stroke, r.body_velocity) == (2 * d.limits.hmax, 5.0)
    # products of decimal parameters: a few ulps; approx's default rel 1e-6 is slack only
    assert r.current == pytest.approx(2 * m.rated_current * m.max_torque / m.rated_torque)
    f = tmp_path / "s.toml"
    f.write_text("[sensors]\nstroke_range = 0.12\nbody_velocity_range = 1.5\ncurrent_range = 300\n")
    q = P.load(f)
    assert q.digest() != d.digest()
    em = build(q, "S1")
    man = em.manifest["limits"]
    assert (man["stroke_range_m"], man["body_velocity_range_m_s"], man["current_range_A"]) == (0.12, 1.5, 300.0)
    upper = em.files["regen_s1_upper.c"].decode()
    import re
    import struct
    # the limits are emitted as the IEEE-754 bits of the float (integer input checks)
    lit = lambda name: struct.unpack("<f", struct.pack("<I", int(re.search(  # noqa: E731
        rf"#define {name}_BITS +0x([0-9A-F]+)u", upper).group(1), 16)))[0]
    assert lit("VEL_RANGE") == 1.5 and abs(lit("STROKE_RANGE") - 0.12) < 1e-8
    db = cantools.database.load_string(dbc.dbc_text(dbc.network(q)), database_format="dbc")
    sig = db.get_message_by_name("SuspSensor").get_signal_by_name("BodyVelocity")
    assert sig.maximum >= 1.5 and sig.minimum <= -1.5 and sig.scale * 32767 < 5.0   # finer than the default


# ---- hostile files (issue 12, defects 1-3, 13, 16, 17) ----------------------------------------

def test_utf8_bom_is_skipped(tmp_path):
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf[vehicle]\nms = 330.0\n")
    assert P.load(f).vehicle.ms == 330.0


@pytest.mark.parametrize("data, needle", [
    (b"[vehicle]\nms = " + b"9" * 400 + b"\n", "vehicle.ms"),
    (b"[vehicle]\nms = " + b"9" * 5000 + b"\n", "4300 digits"),
    (b"x = " + b"[" * 50_000 + b"]" * 50_000 + b"\n", "nested too deeply"),
    (b"a" + b".a" * 50_000 + b" = 1\n", "nested more than 32"),
    (b"[vehicle]\nms = 1.0 # \xff\n", "not UTF-8"),
    (b"[vehicle]\nms = 1\n" + b"#" * (P.MAX_CONFIG_BYTES + 1), "larger than 1 MiB"),
    (b'[design]\nmode = "' + b"m" * 100_000 + b'"\n', "design.mode"),
])
def test_hostile_file_is_one_short_line(tmp_path, data, needle):
    f = tmp_path / "c.toml"
    f.write_bytes(data)
    with pytest.raises(ConfigError) as ei:
        P.load(f)
    msg = str(ei.value)
    assert needle in msg and "\n" not in msg and len(msg) < 400


def test_special_files_refused_without_reading(tmp_path):
    import os
    os.mkfifo(tmp_path / "fifo")
    for path, needle in (("/dev/zero", "device"), (tmp_path / "fifo", "FIFO"), (tmp_path, "directory"),
                         ("", "must name")):
        with pytest.raises(ConfigError, match=needle) as ei:
            P.load(path)
        assert str(ei.value).startswith(f"--config = {str(path)!r}")


def test_sensor_ranges_bounded_by_the_limits():
    prm = P.load(None)
    with pytest.raises(ConfigError, match="limits.hmax"):
        P.override(prm, "sensors", stroke_range=prm.limits.hmax / 2)
    with pytest.raises(ConfigError, match="umax / motor.phi"):
        P.override(prm, "sensors", current_range=prm.i_max * 0.9)
    assert P.override(prm, "sensors", stroke_range=prm.limits.hmax).sensors.stroke_range == prm.limits.hmax


def test_road_shorter_than_one_upper_sample_refused():
    prm = P.override(P.load(None), "sampling", rate_upper=10.0, rate_lower=100.0)
    with pytest.raises(ConfigError, match="road.duration"):
        P.override(prm, "road", duration=0.05)
