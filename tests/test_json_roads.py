"""Every road-dependent number of ``synth --json`` / ``simulate --json`` sits beside the road it is
for (docs/design-notes.md#json-roads), and the numbers are those of the road they are labelled with:
recomputed here from the controller printed in the JSON by a Lyapunov equation written in this file
(tests/test_supply.py's quarter car, not codegen's matrices)."""

from __future__ import annotations

import json
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats
from test_supply import _independent_voltage_variance

from codegen import params as P
from codegen.cli import main

# keys whose value depends on the ISO 8608 road (statistics on a random road, its intensity, its
# power input): the rest (H-infinity norm, peak bounds at the bump energy rho, poles, orders,
# weights, budgets) does not
ROAD_DEPENDENT = re.compile(r"rms_|avg_power|saturation|intensity|power_input|lmi_bounds|_predicted")
# a unit suffix in upper case (the project writes _v, _n, _w, _a, _j, _m, _s)
UPPER_UNIT = re.compile(r"_[A-Z]$")


def _json(capsys, *args) -> dict:
    capsys.readouterr()
    assert main([*args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _road_of(d: dict, inherited):
    """The road a dict's numbers are for: the dict itself when it describes a road (iso_class and
    speed_kmh in it), else its design_road, else its parent's."""
    if "iso_class" in d and "speed_kmh" in d:
        assert "design_road" not in d, "a dict that is a road and also names another one"
        return d["iso_class"], d["speed_kmh"]
    if "design_road" in d:
        r = d["design_road"]
        return r["iso_class"], r["speed_kmh"]
    return inherited


def _road_dependent_leaves(d: dict, road=None, path=()):
    """(path, value, road) of every road-dependent number below ``d``."""
    road = _road_of(d, road)
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _road_dependent_leaves(v, road, (*path, k))
        elif isinstance(v, (int, float)) and not isinstance(v, bool) and (
                ROAD_DEPENDENT.search(k) or any(ROAD_DEPENDENT.search(p) for p in path)):
            yield (*path, k), v, road


def _keys(d: dict, path=()):
    for k, v in d.items():
        yield (*path, k)
        if isinstance(v, dict):
            yield from _keys(v, (*path, k))


def _controller(j: dict):
    k = {n: np.array(j["controller"][n], float) for n in "ABCD"}
    return SimpleNamespace(**k)


@pytest.fixture(scope="module")
def comfort_json():
    """``synth --scheme S1 --mode comfort --json`` with the built-in parameters (class C at 30 km/h
    design road, class E at 60 km/h supply road)."""
    import contextlib
    import io
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["synth", "--scheme", "S1", "--mode", "comfort", "--json"]) == 0
    return json.loads(out.getvalue())


def test_comfort_json_every_road_dependent_number_is_labelled_with_its_road(comfort_json):
    j = comfort_json
    prm = P.load(None)
    design = (prm.road.iso_class, prm.road.speed_kmh)
    supply = (prm.design.supply.iso_class, prm.design.supply.speed_kmh)
    assert design == ("C", 30.0) and supply == ("E", 60.0)  # the two roads differ: labels matter
    leaves = list(_road_dependent_leaves(j))
    assert len(leaves) >= 20
    for path, _, road in leaves:
        assert road is not None, f"{'.'.join(path)} has no road beside it"
        assert road == (supply if path[0] == "supply_road" else design), (path, road)
    # the figures issue 10 and the supply-aware design ask for, each on its road
    for key in ("rms_body_acc_wk_predicted", "avg_power_regen_w_predicted", "rms_voltage_predicted_v",
                "voltage_saturation_fraction_predicted"):
        assert isinstance(j[key], float), key
    assert j["design_model"] == "current_loop"
    for key in ("rms_voltage_predicted_v", "voltage_saturation_fraction_predicted", "supply_voltage_v"):
        assert isinstance(j["supply_road"][key], float), key
    assert j["supply_road"]["prediction_model"] == "ideal_loop"
    # one spelling: lower-case unit suffixes, one key for the ISO class
    keys = list(_keys(j))
    assert not [p for p in keys if UPPER_UNIT.search(p[-1])], [p for p in keys if UPPER_UNIT.search(p[-1])]
    assert not [p for p in keys if p[-1] == "class"]
    assert [p for p in keys if p[-1] == "iso_class"] == [("design_road", "iso_class"), ("supply_road", "iso_class")]


def test_comfort_json_has_the_keys_of_the_other_modes(comfort_json, capsys):
    """Issue 10: the keys of the other modes plus rms_body_acc_wk_predicted and avg_power_regen_w_predicted."""
    paper = _json(capsys, "synth", "--scheme", "S1")
    missing = set(paper) - set(comfort_json)
    assert not missing, missing
    assert set(paper["supply_road"]) <= set(comfort_json["supply_road"])
    assert set(paper["design_road"]) <= set(comfort_json["design_road"])
    # outside comfort mode the design road is the supply road, and the top-level figures are its
    assert paper["design_road"] == {"iso_class": "E", "speed_kmh": 60.0}
    for key in ("rms_voltage_predicted_v", "voltage_saturation_fraction_predicted"):
        assert paper[key] == paper["supply_road"][key]


def test_comfort_json_numbers_recomputed_for_the_road_they_are_labelled_with(comfort_json):
    """The supply road's figures from the JSON's controller on the supply road's class and speed,
    and the design road's ideal-loop voltage, intensity and power input on the design road's: an
    independent Lyapunov equation (ideal current loop, white road velocity of the ISO 8608
    intensity). The two roads' voltages differ by 5x, so a figure under the wrong label fails."""
    j = comfort_json
    prm = P.load(None)
    k = _controller(j)
    sr, dr = j["supply_road"], j["design_road"]
    sigma_s = math.sqrt(_independent_voltage_variance(prm, "S1", k, sr["iso_class"], sr["speed_kmh"]))
    sigma_d = math.sqrt(_independent_voltage_variance(prm, "S1", k, dr["iso_class"], dr["speed_kmh"]))
    assert sigma_s > 3 * sigma_d
    # Lyapunov covariance here (scipy) vs the code's: round-off x the closed loop's conditioning
    # (the comfort loop is stiffer than the paper one's: 1e-6 relative, as tests/test_supply.py)
    assert sr["rms_voltage_predicted_v"] == pytest.approx(sigma_s, rel=1e-6)
    assert sr["voltage_saturation_fraction_predicted"] == pytest.approx(
        2 * stats.norm.sf(sr["supply_voltage_v"] / sigma_s), rel=1e-6)  # same round-off, through erfc
    assert sr["supply_voltage_v"] == prm.motor.supply_voltage == j["supply_voltage_v"]
    assert j["rms_voltage_predicted_ideal_loop_v"] == pytest.approx(sigma_d, rel=1e-6)  # as above
    v = prm.vehicle
    gd0 = 256e-6 * 4.0 ** ("ABCDEFGH".index(dr["iso_class"]) - 2)       # ISO 8608 class C: 256e-6 m^3
    q = 0.5 * (2 * math.pi * 0.1) ** 2 * gd0 * dr["speed_kmh"] / 3.6
    # closed forms evaluated twice: floating-point round-off only
    assert dr["intensity_m2_s"] == pytest.approx(q, rel=1e-12)
    assert dr["power_input_w"] == pytest.approx(v.ku * q / 2, rel=1e-12)  # same round-off
    # the design road's saturation is that of its own (design model) RMS voltage: Gaussian, same round-off
    assert j["voltage_saturation_fraction_predicted"] == pytest.approx(
        2 * stats.norm.sf(prm.motor.supply_voltage / j["rms_voltage_predicted_v"]), rel=1e-9)


def test_synth_summary_names_the_road_of_each_figure(comfort_json, capsys):
    capsys.readouterr()
    assert main(["synth", "--scheme", "S1", "--mode", "comfort"]) == 0
    out = capsys.readouterr().out
    design = [ln for ln in out.splitlines() if ln.strip().startswith("design road")]
    supply = [ln for ln in out.splitlines() if ln.strip().startswith("supply road")]
    assert len(design) == len(supply) == 1
    j = comfort_json
    assert "class C at 30 km/h" in design[0] and f"RMS voltage {j['rms_voltage_predicted_v']:.3g} V" in design[0]
    assert f"W_k RMS {j['rms_body_acc_wk_predicted']:.4g} m/s^2" in design[0]
    assert "class E at 60 km/h" in supply[0]
    assert f"RMS voltage {j['supply_road']['rms_voltage_predicted_v']:.3g} V" in supply[0]


def test_comfort_design_file_loaded_again_reports_both_roads(comfort_json, tmp_path, capsys):
    """A comfort design from a file carries no design-model predictions: its JSON still has the
    design road (ideal current loop, said in design_model) and the supply road."""
    from codegen.designs import load_design
    f = tmp_path / "c.json"
    assert main(["synth", "--scheme", "S1", "--mode", "comfort", "--save", str(f)]) == 0
    capsys.readouterr()
    prm = P.load(None)
    j = load_design(f, prm).to_json()
    assert j["mode"] == "comfort"
    assert j["design_road"] == {"iso_class": "C", "speed_kmh": 30.0} and j["design_model"] == "ideal_loop"
    k = SimpleNamespace(**{n: np.asarray(j["controller"][n], float) for n in "ABCD"})
    sigma = math.sqrt(_independent_voltage_variance(prm, "S1", k, "C", 30.0))
    assert j["rms_voltage_predicted_v"] == pytest.approx(sigma, rel=1e-6)  # as above: Lyapunov round-off
    sr, sr0 = j["supply_road"], comfort_json["supply_road"]
    assert sr.keys() == sr0.keys()
    for key, v in sr0.items():  # the file round trip keeps the controller to 10 digits: 1e-9 as test_supply
        assert sr[key] == (pytest.approx(v, rel=1e-9) if isinstance(v, float) else v), key


def test_simulate_json_prediction_beside_the_simulated_road(capsys):
    """simulate --json: every figure is on ``simulated_road``; the prediction recomputed on it."""
    from codegen.designs import design_for
    j = _json(capsys, "simulate", "--scheme", "S1", "--road", "iso8608", "--class", "D", "--speed", "40",
              "--duration", "0.5", "--seed", "3")
    assert j["simulated_road"] == {"iso_class": "D", "speed_kmh": 40.0, "seed": 3}
    prm = P.load(None)
    k = design_for(prm, "S1", "paper").controller
    sigma = math.sqrt(_independent_voltage_variance(prm, "S1", k, "D", 40.0))
    assert j["rms_voltage_predicted_v"] == pytest.approx(sigma, rel=1e-6)  # Lyapunov round-off, as above
    assert j["prediction_model"] == "ideal_loop"
    assert not [k for k in j if UPPER_UNIT.search(k)]
