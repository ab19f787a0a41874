"""Supply-aware design (docs/design-notes.md#supply-aware-design): the voltage covariance against an
independent computation, the LMI bound, the integrator realization, predicted vs measured voltage,
and the acceptance figures of issue 11 (saturation fractions measured by the two-layer simulation)."""

from __future__ import annotations

import json
import math
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
from scipy import stats

from codegen import params as P
from codegen import road as R
from codegen.simulate import run as sim_run
from codegen.synthesis import synthesize_cached
from codegen.synthesis.supply import (gaussian_quantile, realize_with_integrator, road_intensity,
                                      saturation_fraction, target)
from codegen.synthesis.recover import StateSpace

ROOT = Path(__file__).resolve().parents[1]


def supply_params(**kw):
    prm = P.load(None)
    return P.override(prm, "design", supply=replace(prm.design.supply, enabled=True, **kw))


def _independent_voltage_variance(prm, scheme, k, iso_class, speed_kmh) -> float:
    """var(U) built from the quarter-car equations written here (not codegen.plant's matrices):
    U = R I + L dI/dt + phi (dxs - dxu), I = u / phi, road velocity white of intensity q."""
    v, m = prm.vehicle, prm.motor
    A = np.array([[0, 1, 0, -1], [-v.ks / v.ms, -v.cs / v.ms, 0, v.cs / v.ms], [0, 0, 0, 1],
                  [v.ks / v.mu, v.cs / v.mu, -v.ku / v.mu, -v.cs / v.mu]], float)
    Bw = np.array([[0], [0], [-1], [0]], float)
    Bu = np.array([[0], [1 / v.ms], [0], [-1 / v.mu]])
    Cy = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], float)
    Acl = np.block([[A + Bu @ k.D @ Cy, Bu @ k.C], [k.B @ Cy, k.A]])
    Bcl = np.vstack([Bw, np.zeros((k.A.shape[0], 1))])
    cu = np.hstack([k.D @ Cy, k.C])                    # u = cu x_cl
    cdu = cu @ Acl                                      # du/dt (no road feedthrough: cu Bcl = 0)
    assert abs((cu @ Bcl).item()) < 1e-12
    cv = np.hstack([[[0, m.phi, 0, -m.phi]], np.zeros((1, k.A.shape[0]))])
    c = cv + (m.resistance / m.phi) * cu + (m.inductance / m.phi) * cdu
    W = sla.solve_continuous_lyapunov(Acl, -Bcl @ Bcl.T)
    gd0 = 256e-6 * 4.0 ** ("ABCDEFGH".index(iso_class) - 2)       # ISO 8608: class C 256e-6 m^3
    q = 0.5 * (2 * math.pi * 0.1) ** 2 * gd0 * speed_kmh / 3.6   # two-sided intensity, m^2/s
    return q * (c @ W @ c.T).item()


def test_gaussian_quantile_and_fraction():
    for f in (0.02, 0.1, 0.25):
        k = gaussian_quantile(f)
        # the quantile inverted by scipy and the fraction recomputed: round-off of the special functions (1e-9 slack)
        assert 2 * stats.norm.sf(k) == pytest.approx(f, rel=1e-9)
        assert saturation_fraction(k * 7.0, 7.0) == pytest.approx(f, rel=1e-9)


def test_road_intensity_against_spectrum():
    # one-sided velocity PSD (2 pi n0)^2 Gd(n0) V; q is half of it (E[w w] = q delta)
    assert road_intensity("C", 30.0) == pytest.approx(0.5 * (2 * math.pi * 0.1) ** 2 * 256e-6 * 30 / 3.6)


def test_realization_with_integrator_transfer_function():
    """u = (1/s) du/dt with du/dt = Ka [y; u]: the final controller equals
    (s - Ka_u(s))^-1 Ka_y(s) at every frequency."""
    rng = np.random.default_rng(1)
    ka = StateSpace(A=rng.normal(size=(5, 5)) - 6 * np.eye(5), B=rng.normal(size=(5, 3)),
                    C=rng.normal(size=(1, 5)), D=rng.normal(size=(1, 3)))
    k = realize_with_integrator(ka)
    assert k.A.shape == (6, 6) and np.all(k.D == 0)
    for w in (0.3, 2.0, 40.0):
        s = 1j * w
        Ga = ka.C @ np.linalg.solve(s * np.eye(5) - ka.A, ka.B) + ka.D
        expected = Ga[:, :2] / (s - Ga[0, 2])
        G = k.C @ np.linalg.solve(s * np.eye(6) - k.A, k.B) + k.D
        # two evaluations of the same transfer function: round-off x the conditioning of s I - A
        assert np.allclose(G, expected, rtol=1e-10, atol=1e-12)


def test_design_json_covariance_independent_and_within_the_lmi_bound():
    prm = supply_params()
    d = synthesize_cached(prm, "S1", "paper")
    j = d.to_json()
    assert j["supply_aware"] is True and j["controller_order"] == 6
    var = _independent_voltage_variance(prm, "S1", d.controller, "E", 60.0)
    sr = j["supply_road"]
    assert (sr["iso_class"], sr["speed_kmh"]) == ("E", 60.0)
    # Lyapunov covariance here (scipy) vs the code's: round-off x the closed loop's conditioning (1e-6 slack)
    assert sr["rms_voltage_predicted_v"] == pytest.approx(math.sqrt(var), rel=1e-6)
    assert sr["voltage_saturation_fraction_predicted"] == pytest.approx(
        2 * stats.norm.sf(prm.motor.supply_voltage / math.sqrt(var)), rel=1e-6)
    # outside comfort mode the design road is the supply road: the top-level figures are the same
    assert j["design_road"] == {"iso_class": "E", "speed_kmh": 60.0}
    for key in ("rms_voltage_predicted_v", "voltage_saturation_fraction_predicted"):
        assert j[key] == sr[key]
    tg = target(prm)
    assert math.sqrt(var) <= tg.sigma_max * (1 + 1e-3)          # what the LMI promised
    # the default (unconstrained) paper design on the same road needs far more voltage
    base = synthesize_cached(P.load(None), "S1", "paper").to_json()
    assert base["controller_order"] == 4 and base["supply_aware"] is False
    assert base["supply_road"]["rms_voltage_predicted_v"] > 3 * sr["rms_voltage_predicted_v"]


def test_verification_refuses_a_controller_beyond_the_bound():
    """A design file's controller is verified again; a tighter supply target than it was made for
    must be refused (the covariance is recomputed, not read from the file)."""
    from codegen.errors import VerificationError
    from codegen.synthesis import from_controller
    d = synthesize_cached(supply_params(), "S1", "paper")
    tight = supply_params(target_saturation=0.001)
    with pytest.raises(VerificationError, match="RMS voltage"):
        from_controller(tight, "S1", "paper", d.controller, d.gamma, "test")


def test_predicted_vs_measured_rms_voltage_linear_regime():
    """Class C at 30 km/h: nothing saturates (voltage, i_ref), so the simulation is linear and the
    measured RMS voltage follows the Lyapunov prediction. Tolerance 40 %: the prediction assumes an
    ideal current loop and a continuous controller; the 150 Hz current loop tracking a 1 kHz
    staircase i_ref adds L dI/dt at the sampling steps (measured +31 % for S1), which is what the
    margin covers; a wrong covariance (e.g. no inductive term, 3-4x lower) falls outside it."""
    prm = supply_params()
    d = synthesize_cached(prm, "S1", "paper")
    from codegen.synthesis.supply import voltage_statistics
    pred = voltage_statistics(prm, d.plant, d.controller, "C", 30.0).rms_V
    res = sim_run(prm, "S1", R.iso8608("C", 30.0, 60.0, 0), "paper", design=d)
    U = res.voltage[:-1]
    assert np.mean(np.abs(U) >= prm.motor.supply_voltage * (1 - 1e-9)) == 0.0
    meas = float(np.sqrt(np.mean(U ** 2)))
    assert pred * 0.9 < meas < pred * 1.4


def _simulate_json(args, capsys):
    """`gen-controller simulate ... --json` in this process (the synthesis cache is shared between
    the calls, so each design is solved once)."""
    from codegen.cli import main
    capsys.readouterr()
    assert main(["simulate", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["paper", "rigorous"])
@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_acceptance_saturation_fractions(scheme, mode, capsys):
    """Issue 11: with --supply-aware, voltage saturation <= 2 % on class C at 30 km/h and <= 25 % on
    class E at 60 km/h (60 s, seed 0), measured by `simulate` (two-layer, lower loop saturating);
    rigorous designed at its (supply-aware) envelope. The unconstrained paper design is checked
    to be far beyond it on class E (what the constraint changes)."""
    extra = ["--mode", mode] + (["--design-envelope"] if mode == "rigorous" else [])
    road = ["--road", "iso8608", "--duration", "60", "--seed", "0"]
    c = _simulate_json(["--scheme", scheme, "--supply-aware", *extra, *road, "--class", "C", "--speed", "30"], capsys)
    e = _simulate_json(["--scheme", scheme, "--supply-aware", *extra, *road, "--class", "E", "--speed", "60"], capsys)
    assert c["supply_aware"] and e["supply_aware"]
    assert c["voltage_saturation_fraction"] <= 0.02
    assert e["voltage_saturation_fraction"] <= 0.25
    # the Gaussian linear prediction is optimistic on class E: there the i_ref clamp acts ~10 % of
    # the time (the force row's prediction) and the saturated episodes last longer than a linear
    # loop's (docs/design-notes.md#supply-aware-design); measured 4.5-6x the prediction
    assert e["voltage_saturation_fraction_predicted"] < e["voltage_saturation_fraction"] \
        < 8 * e["voltage_saturation_fraction_predicted"]
    if mode == "paper":
        base = _simulate_json(["--scheme", scheme, *road, "--class", "E", "--speed", "60"], capsys)
        assert not base["supply_aware"] and base["voltage_saturation_fraction"] > 0.8


@pytest.mark.slow
def test_emitted_supply_aware_c_compiles_runs_in_sil_and_fixed32_verifies(tmp_path):
    """The order-6 supply-aware controller through the whole chain: float C compiled with gcc under
    the strict flags, closed loop in SIL (C controllers in the simulator) equal to the Python
    reference of the emitted matrices to 1e-3 relative (float round-off, as sil_tests), and the
    fixed32 emission meets its guaranteed i_ref error bound (1 % of I_MAX) and compiles."""
    from codegen import sil
    from codegen.discretize import DiscreteStateSpace
    from codegen.emit import build
    from codegen.energy import metrics
    from codegen.simulate import DiscreteLower, DiscreteUpper, simulate

    prm = supply_params()
    d = synthesize_cached(prm, "S1", "paper")
    em = build(prm, "S1", design=d, precision="float")
    dd = em.discrete
    assert dd.nk == 6
    L = sil.load(em, "gcc")
    rd = R.iso8608("C", 30.0, 10.0, 0)
    res_sil = simulate(prm, rd, L.upper(), L.lower(), label="S1")
    up = DiscreteUpper(DiscreteStateSpace(dd.Ad, dd.Bd, dd.Cd, dd.Dd, dd.ts_upper), prm)
    up.i_max = dd.i_max
    res_ref = simulate(prm, rd, up, DiscreteLower(dd.current_loop), label="S1")
    m_sil, m_ref = metrics(res_sil), metrics(res_ref)
    for k in ("rms_body_acc", "rms_current_a", "voltage_saturation_fraction", "peak_stroke_ratio"):
        # SIL of the float C vs the float64 reference: float32 rounding of the controller (1e-3 relative, 1e-9 absolute for metrics near 0)
        assert m_sil[k] == pytest.approx(m_ref[k], rel=1e-3, abs=1e-9), k
    fx = build(prm, "S1", design=d, precision="fixed32")
    checks = fx.manifest["fixedpoint"]["checks"]
    assert checks["i_ref_error_bound_met"] and checks["i_ref_error_bound_A"] <= checks["i_ref_error_bound_target_A"]
    from codegen.cflags import STRICT
    for name, data in fx.files.items():
        (tmp_path / name).write_bytes(data)
    for c in sorted(n for n in fx.files if n.endswith(".c")):   # warning-free under the strict flags
        r = subprocess.run(["gcc", *STRICT, "-Werror", "-c", c, "-o", c + ".o"], cwd=tmp_path,
                           capture_output=True, text=True)
        assert r.returncode == 0 and not r.stderr, r.stderr


def test_synth_json_save_and_design_file_round_trip(tmp_path, capsys):
    """`synth --supply-aware --json --save` reports the predicted voltage and the order; the file
    loads again only with the supply-aware configuration (the enabled section is a synthesis input)
    and its covariance is verified again on load."""
    from codegen.cli import main
    from codegen.designs import DesignFileError, load_design
    f = tmp_path / "s1.json"
    assert main(["synth", "--scheme", "S1", "--supply-aware", "--json", "--save", str(f)]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["controller_order"] == 6 and j["supply_aware"] is True
    sr = j["supply_road"]
    assert (sr["iso_class"], sr["speed_kmh"]) == ("E", 60.0)
    assert 0 < sr["voltage_saturation_fraction_predicted"] <= 0.1 + 1e-9      # the default target
    # the LMI bound with the design check's 1e-3 relative slack
    assert sr["rms_voltage_predicted_v"] <= sr["rms_voltage_bound_v"] * (1 + 1e-3)
    assert sr["rms_force_predicted_n"] <= sr["rms_force_bound_n"] * (1 + 1e-3)
    assert j["design_road"] == {"iso_class": "E", "speed_kmh": 60.0}
    d = load_design(f, supply_params())
    # the same design's figure recomputed after the file round trip (controller to 10 digits): 1e-9
    assert d.supply["rms_voltage_predicted_v"] == pytest.approx(sr["rms_voltage_predicted_v"], rel=1e-9)
    assert d.to_json()["supply_road"].keys() == sr.keys()
    with pytest.raises(DesignFileError, match="design.supply"):
        load_design(f, P.load(None))


def test_report_supply_section_predicted_and_measured():
    """report.md's supply-aware table: its measured design-road fraction is the simulated one, its
    predicted ones the closed-loop covariance, and it says whether comfort is worse than passive."""
    from codegen import report as REP
    from codegen.energy import metrics
    from codegen.synthesis.supply import voltage_statistics
    prm = P.override(supply_params(), "road", duration=5.0)
    d = synthesize_cached(supply_params(), "S1", "paper")
    road = R.iso8608("C", 30.0, 5.0, 0)
    res = {"designs": {"S1": d}, "road_obj": road, "road": [], "bump": []}
    for lab, scheme, dd in (("passive", "passive", None), ("S1", "S1", d)):
        for key, rd in (("road", road), ("bump", R.bump(prm))):
            m = metrics(sim_run(prm, scheme, rd, "paper", design=dd), prm)
            res[key].append(REP.Run(lab, scheme, "paper", rd.name, m, {}))
    rows = REP._supply_runs(prm, res)
    assert [r["label"] for r in rows] == ["S1"]
    r = rows[0]
    e = metrics(sim_run(prm, "S1", R.iso8608("E", 60.0, 5.0, 0), "paper", design=d), prm)
    sr, rp = r["supply_road"], r["report_road"]
    assert (sr["iso_class"], sr["speed_kmh"], rp["iso_class"], rp["speed_kmh"]) == ("E", 60.0, "C", 30.0)
    assert sr["voltage_saturation_fraction"] == e["voltage_saturation_fraction"]
    assert sr["rms_body_acc_wk"] == e["rms_body_acc_wk"]
    assert rp["voltage_saturation_fraction"] == res["road"][1].metrics["voltage_saturation_fraction"]
    # the report quotes the same number the JSON carries: round-off only
    assert sr["voltage_saturation_fraction_predicted"] == pytest.approx(
        voltage_statistics(prm, d.plant, d.controller, "E", 60.0).saturation_fraction, rel=1e-12)
    # the report road's prediction recomputed independently (Lyapunov written here): 1e-6 as above
    assert rp["rms_voltage_predicted_v"] == pytest.approx(
        math.sqrt(_independent_voltage_variance(prm, "S1", d.controller, "C", 30.0)), rel=1e-6)
    res["supply"] = rows
    text = "\n".join(REP._supply_lines(prm, res))
    assert (f"| S1 | 6 | {100 * sr['voltage_saturation_fraction_predicted']:.1f} % | "
            f"{100 * sr['voltage_saturation_fraction']:.1f} % |") in text
    passive_wk = res["road"][0].metrics["rms_body_acc_wk"]
    assert ("worse than passive with the constraint: S1" in text) == (rp["rms_body_acc_wk"] > passive_wk)
