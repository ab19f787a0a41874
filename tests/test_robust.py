"""Robustness over the [robust] box: the worst-case table of the default S1 design, the --robust S1
design checked at every vertex by an independent closed loop (python-control), bad boxes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import control
import numpy as np
import pytest

from codegen import params as P
from codegen import robust as R
from codegen.designs import design_for

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True,
                          env=env, timeout=300)


def _small_box(tmp_path, extra=""):
    cfg = tmp_path / "box.toml"
    cfg.write_text("[robust]\nku = 0.0\nks = 0.0\nresistance = 0.0\n" + extra)
    return cfg


def test_box_and_vertices_of_the_default():
    prm = P.load(None)
    b = R.box(prm)
    assert b["ms"][1:] == (320.0, 450.0)
    # box corners = nominal x (1 +- fraction), decimals through one product: 1 ulp; approx's default rel 1e-6
    # is slack only
    assert b["ks"][1:] == pytest.approx((16200.0, 19800.0))
    assert b["cs"][1:] == pytest.approx((800.0, 1200.0))
    assert b["ku"][1:] == pytest.approx((170000.0, 230000.0))
    # (the same: nominal x (1 +- fraction), one rounding each)
    assert b["resistance"][1:] == pytest.approx((0.736, 1.104))
    assert b["phi"][1:] == pytest.approx((85.5, 94.5))
    vs = R.vertices(prm)
    assert len(vs) == 64 and len({tuple(v.values()) for v in vs}) == 64
    assert len(R.grid(prm, 3)) == 729


def _quarter_car_ss(prm, phi_ratio):
    """Quarter car from Newton's law, written here: inputs [road velocity, force command], outputs
    [stroke, body velocity, body acc, tyre deflection]."""
    v = prm.vehicle
    ms, mu, ks, cs, ku = v.ms, v.mu, v.ks, v.cs, v.ku
    # x = [xs - xu, dxs, xu - xg, dxu]
    A = [[0, 1, 0, -1], [-ks / ms, -cs / ms, 0, cs / ms], [0, 0, 0, 1], [ks / mu, cs / mu, -ku / mu, -cs / mu]]
    B = [[0, 0], [0, phi_ratio / ms], [-1, 0], [0, -phi_ratio / mu]]
    C = [[1, 0, 0, 0], [0, 1, 0, 0], [-ks / ms, -cs / ms, 0, cs / ms], [0, 0, 1, 0]]
    D = [[0, 0], [0, 0], [0, phi_ratio / ms], [0, 0]]
    return control.ss(A, B, C, D)


def _vertex_check(design, prm, v):
    """Closed loop at vertex v with python-control: (max Re pole, bump peak ratios)."""
    pv = R.at_point(prm, v)
    k = pv.motor.phi / prm.motor.phi
    G = _quarter_car_ss(pv, k)
    c = design.controller
    K = control.ss(c.A, c.B, c.C, c.D)
    # u = K y with y = (stroke, body velocity): connected by signal names
    sysG = control.ss(G.A, G.B, G.C, G.D, inputs=["w", "u"], outputs=["stroke", "vel", "acc", "tyre"])
    sysK = control.ss(K.A, K.B, K.C, K.D, inputs=["stroke", "vel"], outputs=["u"])
    cl = control.interconnect([sysG, sysK], inplist=["w"], outlist=["stroke", "acc", "tyre", "u"])
    poles = control.poles(cl)
    # bump: w = road velocity of (Am/2)(1 - cos(2 pi V t / L)) over L / V
    b, V = pv.bump, pv.bump_speed
    t = np.linspace(0.0, 3.0, 6001)
    w = np.where(t <= b.length / V, 0.5 * b.height * 2 * np.pi * V / b.length * np.sin(2 * np.pi * V * t / b.length), 0.0)
    resp = control.forced_response(cl, T=t, U=w)
    y = resp.outputs
    static = (pv.vehicle.ms + pv.vehicle.mu) * 9.8
    ratios = (np.max(np.abs(y[0])) / pv.limits.hmax, np.max(np.abs(pv.vehicle.ku * y[2])) / static,
              np.max(np.abs(k * y[3])) / pv.limits.umax)
    return float(np.max(poles.real)), ratios


@pytest.fixture(scope="module")
def robust_s1():
    from codegen.synthesis.multimodel import synthesize_robust
    return synthesize_robust(P.load(None), "S1", "paper")


@pytest.mark.slow  # the multi-model synthesis: ~30 s
def test_robust_s1_is_stable_and_within_the_bump_constraints_at_every_vertex(robust_s1):
    prm = P.load(None)
    cert = robust_s1.solver["robust_certificate"]
    assert cert["box_vertices"] == 64 and cert["vertices"] == 32  # R enters only the current loop
    worst_re, worst_ratio = -np.inf, 0.0
    for v in R.vertices(prm):
        re, ratios = _vertex_check(robust_s1, prm, v)
        worst_re, worst_ratio = max(worst_re, re), max(worst_ratio, *ratios)
    assert worst_re < 0, worst_re
    assert worst_ratio <= 1.0, worst_ratio           # continuous loop, ideal force, the 10 cm bump
    # the loop as emitted (1 kHz controller, i_ref clamp, current loop with the vertex's R and phi):
    # every constraint holds on the bump up to 9.5 cm (rho = 0.0742 m^2/s, the energy the design
    # notes state); at 9.8-10 cm the current loop's overshoot above the clamp reaches 1.0003 umax
    fd = R.fixed_design(robust_s1, prm)
    nom = P.override(prm, "bump", height=0.095)
    # the README quotes 0.0742 m^2/s (3 significant digits: +-0.07 %); rel 1e-3
    assert nom.rho_bump == pytest.approx(0.0742, rel=1e-3)
    for v in R.vertices(prm):
        r = R.evaluate_point(fd, nom, v, road_duration=0.05)
        assert r["stable"] and r["bump_constraints_ok"], (v, r)
    # the common-Lyapunov certificate holds at a road energy the text states
    assert cert["quadratically_stable"] and cert["rho_max"] > 0


@pytest.mark.slow
def test_evaluate_agrees_with_python_control_at_a_vertex(robust_s1):
    prm = P.load(None)
    v = R.vertices(prm)[5]
    fd = R.fixed_design(robust_s1, prm)
    got = R.evaluate_point(fd, prm, v, road_duration=0.5)
    re, ratios = _vertex_check(robust_s1, prm, v)
    # eigenvalues of the same vertex loop formed twice (cond of the slowest pole ~1e3): ~1e-13; 1e-6 is the
    # table's digits
    assert got["max_real_pole"] == pytest.approx(re, rel=1e-6)
    # the sampled-data loop with the current loop (evaluate_point) against the continuous loop with
    # an ideal force (python-control): the stroke within 5 %; the tyre load, which the current
    # loop's lag and the 1 kHz sampling move most (wheel-hop band), within 20 %
    assert got["bump_peak_stroke_ratio"] == pytest.approx(ratios[0], rel=0.05)
    assert got["bump_peak_tyre_load_ratio"] == pytest.approx(ratios[1], rel=0.20)


def test_cli_worst_case_table_of_the_default_s1(tmp_path):
    cfg = _small_box(tmp_path)
    r = _cli("robust", "--scheme", "S1", "--config", str(cfg), "--road-duration", "0.5", "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert len(obj["vertices"]) == 8                       # ms, cs, phi
    for w in obj["worst"]:                                 # worst = max over the evaluated points
        assert w["worst"] == max(p[w["metric"]] for p in obj["vertices"])
    prm = P.load(cfg)
    # the road of the W_k figures is in the JSON beside them (docs/design-notes.md#json-roads)
    assert obj["road"] == {"iso_class": "C", "speed_kmh": prm.road.speed_kmh, "duration_s": 0.5, "seed": 0}
    d = design_for(prm, "S1", "paper")
    # H-infinity at the worst point again, from verify's closed loop with the phi-scaled plant
    from codegen.synthesis.verify import closed_loop
    w = next(w for w in obj["worst"] if w["metric"] == "hinf_norm")
    cl = closed_loop(R.plant_at(prm, R.at_point(prm, w["point"]), "S1"), d.controller)
    G = control.ss(cl.A, cl.B, cl.Cz, cl.Dz)
    om = np.logspace(-1, 4, 4000)
    peak = np.max(np.abs(G(1j * om)))
    # a 4000-point grid is a lower bound of the norm (1e-6: rounding) and lands within 1 % of the peak at this
    # density
    assert peak <= w["worst"] * (1 + 1e-6) and peak >= w["worst"] * 0.99
    h = _cli("robust", "--scheme", "S1", "--config", str(cfg), "--road-duration", "0.5")
    assert h.returncode == 0 and "H-infinity" in h.stdout and "worst at" in h.stdout


@pytest.mark.parametrize("box,field", [
    ("foo = 0.1\n", "robust.foo"),
    ("ms = [500.0, 400.0]\n", "robust.ms"),
    ("ms = [-10.0, 400.0]\n", "robust.ms"),
    ("cs = 1.5\n", "robust.cs"),
])
def test_bad_box_one_line_exit_2(tmp_path, box, field):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[robust]\n" + box)
    r = _cli("robust", "--scheme", "S1", "--config", str(cfg))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and field in r.stderr, r.stderr
