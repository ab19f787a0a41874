"""Promises of the README, the manifests and the generated headers, each checked against something
computed here independently of the code under test (closed forms, python-control, a hand
derivation, the plan's Q formats applied by hand), never against the committed generated/.

Each test names the mutant of ``scripts/mutation.py`` it exists to kill; every tolerance says where
its size comes from.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import shutil
import subprocess
import sys
import time
from dataclasses import replace

import control
import numpy as np
import pytest

from codegen import designs, energy, fixedpoint as fp, fsutil, road, simulate
from codegen import params as P
from codegen.current_loop import CurrentLoopState, current_loop_step, design_current_loop
from codegen.errors import VerificationError
from codegen.plant import plant
from codegen.synthesis.design import from_controller


@pytest.fixture(scope="module")
def prm():
    return P.load(None)


@pytest.fixture(scope="module")
def s1(prm):
    return designs.load_design(designs.packaged_design_path("S1"), prm)


def _hinf_sweep(prm, scheme, k) -> float:
    """w -> z H-infinity norm of the closed loop formed by python-control's LFT (not the package's
    closed loop) on a dense log grid refined around the peak by golden-section search."""
    p = plant(prm, scheme)
    C = np.vstack([p.C1, p.Cy])
    D = np.block([[p.D11, p.D12], [p.Dy, np.zeros((2, 1))]])
    G = control.ss(p.A, np.hstack([p.B1, p.B2]), C, D)
    cl = G.lft(control.ss(k.A, k.B, k.C, k.D), nu=1, ny=2)
    nz = p.C1.shape[0]
    A, B, Cz, Dz = (np.asarray(m) for m in (cl.A, cl.B, cl.C[:nz], cl.D[:nz]))
    n = A.shape[0]
    sv = lambda w: np.linalg.svd(Cz @ np.linalg.solve(1j * w * np.eye(n) - A, B) + Dz, compute_uv=False)[0]  # noqa: E731
    ws = np.logspace(-2, 5, 3000)
    vals = np.array([sv(w) for w in ws])
    i = int(np.argmax(vals))
    lo, hi = ws[max(i - 1, 0)], ws[min(i + 1, len(ws) - 1)]
    from scipy.optimize import minimize_scalar
    r = minimize_scalar(lambda w: -sv(w), bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
    return float(max(vals[i], -r.fun))


# ---- refusals --------------------------------------------------------------------------------------

def test_controller_whose_norm_exceeds_a_lowered_gamma_is_refused(prm, s1):
    """Mutant: the "verified norm exceeds gamma" refusal removed (synthesis/design.py).

    The packaged S1 controller's norm is measured here by a frequency sweep of python-control's LFT;
    claiming a gamma 2 % below it must raise VerificationError (2 % is 20 x design.hinf_tolerance =
    1e-3, and 2e4 x the sweep's relative accuracy ~1e-6 shown in test_synthesis.py), while 0.1 % above
    it must pass."""
    h = _hinf_sweep(prm, "S1", s1.controller)
    # the 2 % step must be well outside the refusal tolerance (see the docstring)
    assert prm.design.hinf_tolerance < 0.02 / 2
    with pytest.raises(VerificationError, match="exceeds"):
        from_controller(prm, "S1", "paper", s1.controller, 0.98 * h, "test: gamma lowered by 2 %")
    ok = from_controller(prm, "S1", "paper", s1.controller, 1.001 * h, "test: gamma just above")
    assert ok.verification.hinf_norm == pytest.approx(h, rel=1e-5)   # sweep refined to xatol 1e-10 rad/s


@pytest.mark.slow
def test_check_exits_1_when_the_packaged_gamma_is_wrong(tmp_path, monkeypatch, capsys, prm):
    """Mutant: the synthesis half of `gen-controller check` disabled (tolerances 1e9).

    A copy of the packaged S1 design with gamma raised by 1 % (still verifies: the norm stays below
    it) renders a folder written here from that same copy, so the render half sees no difference;
    only the fresh synthesis can tell (1 % is 1000 x GAMMA_RTOL = 1e-5). The unmodified designs
    must then pass (exit 0)."""
    from codegen.cli import main
    from codegen.emit import default_emissions, tree_files
    doc = json.loads(designs.packaged_design_path("S1").read_text())
    true_gamma = doc["gamma"]
    doc["gamma"] = true_gamma * 1.01
    wrong = tmp_path / "S1.json"
    wrong.write_text(json.dumps(doc))
    orig = designs.packaged_design_path
    monkeypatch.setattr(designs, "packaged_design_path", lambda s: wrong if s == "S1" else orig(s))
    designs._packaged_document.cache_clear()
    try:
        out = tmp_path / "gen"
        for rel, data in tree_files(default_emissions(prm)).items():
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            (out / rel).write_bytes(data)
        rc = main(["check", "--dir", str(out), "--json"])
        res = json.loads(capsys.readouterr().out)
        assert rc == 1 and res["status"] == "stale"
        assert res["stale_files"] == []                       # the render half agreed: synthesis caught it
        assert res["synthesis"]["S1"]["gamma_rel_diff"] == pytest.approx(0.01 / 1.01, rel=1e-3)
    finally:
        designs._packaged_document.cache_clear()


# ---- fixed point: the guaranteed bound and the reported deviation are tight ----------------------

@pytest.fixture(scope="module")
def dd():
    from codegen.emit import discrete_design
    return discrete_design(P.load(None), "S1")


# bound / measured on 8000 random and sign-alternating in-range inputs (tests/test_fixedpoint.py's
# sequences): the l1 bound assumes every rounding error takes its worst sign at once, which random
# inputs do not do, so measured is below it; the factor observed is FACTOR_SEEN and the test allows
# 4 x that (a 100 x looser bound fails it).
FACTOR_SEEN = 5.1   # S1, default rates: 0.277 A / 0.0539 A (fixed16), 6.44e-6 A / 1.27e-6 A (fixed32)
I_REF_BOUND_FACTOR = 4 * FACTOR_SEEN


@pytest.mark.parametrize("precision", ["fixed16", "fixed32"])
def test_i_ref_error_bound_is_tight(dd, precision):
    """Mutant: the guaranteed i_ref error bound x100 (fixedpoint/plan.py). Two-sided: measured <=
    bound <= factor x measured, measured = |bit-true i_ref - float i_ref| computed here from the float
    matrices with numpy."""
    p = fp.plan_fixed(dd, precision)
    bound = p.checks["i_ref_error_bound_A"]
    A, B, C, D = fp._upper_matrices(dd)
    i_max = dd.current_loop.i_max
    rng = np.random.default_rng(5)
    R = np.array([p.ranges.stroke, p.ranges.body_velocity])
    worst = 0.0
    for ys in (rng.uniform(-1, 1, (4000, 2)) * R, np.sign(rng.standard_normal((4000, 2))) * R * 0.999):
        m = fp.FixedUpper(p)
        x = np.zeros(p.nk)
        for y in ys:
            i_f = min(max(float(C[0] @ x + D[0] @ y), -i_max), i_max)
            x = A @ x + B @ y
            worst = max(worst, abs(m.step(y) - i_f))
    assert 0 < worst <= bound
    assert bound <= I_REF_BOUND_FACTOR * worst, (bound, worst)


@pytest.mark.slow
def test_fixed16_deviation_bound_covers_a_longer_road_and_is_not_loose(dd):
    """Mutant: DEVIATION_MARGIN x100 (fixedpoint/bittrue.py). The reported bound_rel (from 5 s of
    road) must cover the deviation measured on 15 s of the same road class (one-sided promise of the
    plan), and be within 10 x of it (the README states a margin of 3 over the 5 s measurement; 10
    leaves 3x for a longer road deviating less; a 100 x margin fails)."""
    p = fp.plan_fixed(dd, "fixed16")
    rep = fp.closed_loop_deviation(dd, p)
    long = fp.closed_loop_deviation(dd, p, road_s=15.0)
    measured = long["max_rel"]
    assert measured <= rep["bound_rel"]
    assert rep["bound_rel"] <= 10 * max(measured, fp.bittrue.DEVIATION_FLOOR), (rep["bound_rel"], measured)


def test_i_ref_error_bound_flag_follows_the_current_limit(dd):
    """Mutant: i_ref_error_bound_meaningful forced True. With the current limit set below the
    guaranteed error (a synthetic, deliberately coarse case: i_max = bound / 2), the flag must be
    False and the warning the README promises must name fixed32; with the real i_max (far above the
    S1 bound) it is True and there is no warning. The comparison bound < i_max is written here."""
    p = fp.plan_fixed(dd, "fixed16")
    bound = p.checks["i_ref_error_bound_A"]
    i_max = dd.current_loop.i_max
    assert p.checks["i_ref_error_bound_meaningful"] is (bound < i_max) is True
    assert "warning" not in p.checks
    coarse = replace(dd, current_loop=replace(dd.current_loop, i_max=bound / 2))
    chk = fp.check_quantized(coarse, p)
    assert chk["i_ref_error_bound_meaningful"] is False
    assert "exceeds i_max" in chk["warning"] and "fixed32" in chk["warning"]


# ---- recovered power ------------------------------------------------------------------------------

def test_recovered_power_recomputed_from_the_series_and_pinned_for_s1(prm):
    """Mutant: avg_power_regen_w x1.1 (energy.py).

    docs/design-notes.md#recovered-power-sign: P_regen = -u v - u^2 R / phi^2 with u = phi I and
    v = body velocity - wheel velocity. Recomputed here from the simulated series by the trapezoid
    rule (its error is estimated by Richardson: |trap(h) - trap(2h)| x 4/3, and the tolerance is 3 x
    that plus 1e-9 relative), and a second time electrically: mean(-U I) plus the magnetic-energy
    change L (I_end^2 - I_0^2) / 2 / T (the power balance of the same note; U is held over each step,
    so the rectangle rule on U I is exact only to the current's variation: tolerance 1 %,
    Richardson-estimated too). The design note pins S1 on 20 s of class-C road at 30 km/h, seed 0:
    +11.3 W (3 significant digits: +/- 0.05 W; 11.2 W before the minimum damping ratio 0.05)."""
    r = simulate.run(prm, "S1", road.iso8608("C", 30.0, 20.0, 0))
    m = energy.metrics(r, prm)
    phi, R, L = prm.motor.phi, prm.motor.resistance, prm.motor.inductance
    t, I = r.t, r.current
    v = r.states[:, 1] - r.states[:, 3]
    p = -phi * I * v - R * I * I
    T = t[-1] - t[0]

    def trap(k):
        return float(np.trapezoid(p[::k], t[::k])) / T

    est, coarse = trap(1), trap(2)
    tol = 3 * abs(est - coarse) * 4 / 3 + 1e-9 * abs(est)
    assert m["avg_power_regen_w"] == pytest.approx(est, abs=tol)
    assert tol < 0.02 * abs(est)                    # the check is sharp enough to see a 10 % error
    U = r.voltage
    term = float(np.sum((-U[:-1] * I[:-1] + -U[:-1] * I[1:]) / 2 * np.diff(t))) / T
    mag = L * (I[-1] ** 2 - I[0] ** 2) / 2 / T
    # the terminal power from the trapezoid of U I (U piecewise constant) vs the exact per-step quadrature:
    # O((w h)^2); 1 %
    assert m["avg_power_regen_w"] == pytest.approx(term + mag, rel=0.01)
    assert round(m["avg_power_regen_w"], 1) == 11.3   # the packaged S1 (minimum damping 0.05, docs/design-notes.md#min-damping)


# ---- atomic writes ----------------------------------------------------------------------------------

def test_failed_replace_leaves_the_old_file_intact(tmp_path, monkeypatch):
    """Mutant: atomic_write_bytes replaced by a plain write (fsutil.py). A crash just before the
    rename (os.replace raising) must leave the previous content, and no temporary file."""
    f = tmp_path / "manifest.json"
    f.write_bytes(b"old content")

    def boom(*a, **k):
        raise OSError("simulated crash before the rename")
    monkeypatch.setattr(fsutil.os, "replace", boom)
    with pytest.raises(OSError, match="simulated crash"):
        fsutil.atomic_write_bytes(f, b"new content that must not appear")
    assert f.read_bytes() == b"old content"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["manifest.json"]


def test_killed_writer_never_leaves_a_partial_file(tmp_path):
    """A writer killed (SIGKILL) while writing 64 MB leaves either the old or the new content, never
    a prefix of it (a plain write would leave a truncated file)."""
    f = tmp_path / "big.bin"
    f.write_bytes(b"old")
    code = ("import sys; from codegen.fsutil import atomic_write_bytes; print('go', flush=True);"
            f"atomic_write_bytes({str(f)!r}, b'x' * (64 << 20))")
    env = dict(os.environ, PYTHONPATH=os.environ.get("PYTHONPATH", os.getcwd()))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env)
    assert proc.stdout.readline().strip() == b"go"
    # wait until the writer has started filling its temporary file, then kill it mid-write
    for _ in range(2000):
        if any(x.name.startswith(".big.bin.") for x in tmp_path.iterdir()) or proc.poll() is not None:
            break
        time.sleep(0.001)
    proc.kill()
    proc.wait()
    data = f.read_bytes()
    assert data in (b"old", b"x" * (64 << 20)), len(data)


# ---- generated C: SI conversions and the plausibility range ---------------------------------------

def _round_half_away(v: float) -> int:
    return int(math.floor(abs(v) + 0.5)) * (1 if v >= 0 else -1)


@pytest.mark.parametrize("precision, bits", [("fixed16", 16), ("fixed32", 32)])
def test_si_conversions_follow_the_plan_q_formats(tmp_path, prm, precision, bits):
    """Mutants: the voltage scale doubled in _si.c, truncation instead of rounding.

    The generated <prefix>_si.c is compiled here and called through ctypes on a grid; the expected
    integers are round-half-away(value x 2^frac) with saturation, computed here from the Q formats of
    <prefix>_plan.json (frac_bits per signal). Exact equality: multiplying by a power of two is exact
    in double, so C and Python round the same number."""
    from codegen.emit import build
    cc = shutil.which("gcc")
    assert cc, "gcc is missing: apt-get install gcc (scripts/setup.sh)"
    em = build(prm, "S1", precision=precision)
    pfx = em.prefix
    for name, data in em.files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(data)
    subprocess.run([cc, "-std=c99", "-O1", "-shared", "-fPIC", "-I", str(tmp_path), "-o",
                    str(tmp_path / "libsi.so"), str(tmp_path / f"{pfx}_si.c")], check=True)
    lib = ctypes.CDLL(str(tmp_path / "libsi.so"))
    wt = ctypes.c_int16 if bits == 16 else ctypes.c_int32
    plan = json.loads(em.files[f"{pfx}_plan.json"])
    sig = {s["name"]: s for s in plan["signals"]} if isinstance(plan["signals"], list) else plan["signals"]
    frac = {k: int(v["frac_bits"]) for k, v in sig.items()}
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    for fn, name, span in (("stroke_from_si", "stroke", 0.2), ("body_velocity_from_si", "body_velocity", 6.0),
                           ("i_ref_from_si", "i_ref", 40.0), ("i_meas_from_si", "i_meas", 40.0)):
        f = getattr(lib, f"{pfx}_{fn}")
        f.argtypes, f.restype = [ctypes.c_double], wt
        scale = 2.0 ** frac[name]
        # a grid plus values 0.3 and 0.7 LSB off it (truncation and rounding differ there)
        for q in np.linspace(-1.2 * span, 1.2 * span, 301):
            for off in (0.0, 0.3, 0.7, -0.3, -0.7):
                val = float(q) + off / scale
                exp = min(max(_round_half_away(val * scale), lo), hi)
                assert f(val) == exp, (fn, val, f(val), exp)
    for fn, name in (("i_ref_to_si", "i_ref"), ("voltage_to_si", "u")):
        f = getattr(lib, f"{pfx}_{fn}")
        f.argtypes, f.restype = [wt], ctypes.c_double
        for q in (lo, -12345 if bits == 16 else -123456789, -1, 0, 1, 777, hi):
            assert f(q) == q * 2.0 ** -frac[name], (fn, q)


def test_float_step_accepts_exactly_the_range_and_rejects_the_next_value(prm):
    """Mutant: the range check at exactly +/-range made exclusive (upper.c.j2). The generated header
    documents the plausibility range as inclusive (values beyond it give RANGE); fed exactly the
    manifest's stroke_range_m / body_velocity_range_m_s (as float, the step's type) the compiled C
    must not answer RANGE (a real command; SATURATED may be set), and the next float beyond it status RANGE (2, the header's value)."""
    from codegen import sil
    from codegen.emit import build
    em = build(prm, "S1", precision="float")
    man = em.manifest
    lim = {"stroke": man["limits"]["stroke_range_m"], "velocity": man["limits"]["body_velocity_range_m_s"]}
    L = sil.load(em)
    RANGE = 2
    for sign in (1.0, -1.0):
        for idx, key in ((0, "stroke"), (1, "velocity")):
            edge = np.float32(sign * lim[key])
            beyond = np.nextafter(edge, np.float32(sign * np.inf))
            u = L.upper()
            y = [0.0, 0.0]
            y[idx] = float(edge)
            assert u.step(y) != 0.0 and not u.status & RANGE, (key, float(edge))   # SATURATED allowed
            y[idx] = float(beyond)
            assert u.step(y) == 0.0 and u.status == RANGE, (key, float(beyond))


# ---- anti-windup equilibrium ------------------------------------------------------------------------

def test_back_calculation_equilibrium_from_the_tracking_time(prm):
    """Mutant: kaw halved (current_loop.py).

    Hand derivation: a saturated loop with an unreachable reference settles where the integrator
    stops, sigma+ = sigma + ts (e + kaw (U_unsat - U)) = sigma, so U_unsat - U_max = -e / kaw with
    the back-calculation gain kaw = 1 / (k2 Tt), Tt = 1 / (tracking_gain wn), wn = 2 pi bandwidth_hz (Astrom & Hagglund,
    "Advanced PID control", 2006, sect. 3.5). k2 is taken from the pole placement, Tt from the
    parameters, U_unsat from the state; the plant is the exact ZOH motor I+ = ad I + bd U written
    here from R, L. Tolerance 1e-6 relative: the iteration converges geometrically (1.2e5 steps: the
    current settles with ad = exp(-R ts / L) ~ 0.99969 per step, e^-37 after 1.2e5, and sigma's
    error contracts by 1 - ts / Tt ~ 0.91 per step), so it is limited by rounding."""
    prm = P.override(prm, "current_loop", anti_windup="back-calculation")
    d = design_current_loop(prm)
    R, L = prm.motor.resistance, prm.motor.inductance
    ts = 1.0 / prm.sampling.rate_lower
    ad = math.exp(-R / L * ts)
    bd = (1 - ad) / R
    k1, k2 = float(d.Kd[0]), float(d.Kd[1])
    tt = 1.0 / (prm.current_loop.tracking_gain * 2 * math.pi * prm.current_loop.bandwidth_hz)
    kaw = 1.0 / (k2 * tt)
    i_ref = 2.0 * d.u_max / R                 # twice the largest reachable current: saturates
    st, i = CurrentLoopState(), 0.0
    for _ in range(120_000):
        u, sat = current_loop_step(d, st, i_ref, i)
        i = ad * i + bd * u
    assert sat and u == d.u_max
    e = i - i_ref
    u_unsat = -k1 * i - k2 * st.sigma
    # at the fixed point of the clamped loop: sigma's error contracts by 1 - ts/Tt per sample, after the run
    # only round-off of ~1e-12 remains; 1e-6
    assert (u_unsat - d.u_max) == pytest.approx(-e / kaw, rel=1e-6)


def test_clamping_freezes_the_integrator_while_saturated_and_pushing(prm):
    """Mutant: clamping anti-windup that never freezes. The clamping law (Astrom & Hagglund, sect.
    3.5, "conditional integration"): while U is limited and the error would drive U_unsat further
    beyond the limit, sigma is held. With an unreachable reference, sigma must therefore stop
    changing once saturated (exactly: no increment is added), whereas plain integration would
    change it by ts e every step."""
    prm = P.override(prm, "current_loop", anti_windup="clamping")
    d = design_current_loop(prm)
    R, L = prm.motor.resistance, prm.motor.inductance
    ts = 1.0 / prm.sampling.rate_lower
    ad = math.exp(-R / L * ts)
    bd = (1 - ad) / R
    st, i = CurrentLoopState(), 0.0
    i_ref = 2.0 * d.u_max / R
    for _ in range(5000):
        u, sat = current_loop_step(d, st, i_ref, i)
        i = ad * i + bd * u
    frozen = st.sigma
    for _ in range(100):
        u, sat = current_loop_step(d, st, i_ref, i)
        i = ad * i + bd * u
    assert sat and st.sigma == frozen


def test_default_stroke_range_is_twice_hmax(prm):
    """Mutant: STROKE_RANGE_FACTOR changed. README [sensors]: stroke_range defaults to 2 hmax; the
    manifest's stroke_range_m must be that (computed here from the parameters)."""
    from codegen.emit import build
    man = build(prm, "S1", precision="float").manifest
    assert prm.sensors.stroke_range is None
    # 2 x hmax stored as a repr float: exact; 1e-9 is slack
    assert man["limits"]["stroke_range_m"] == pytest.approx(2 * prm.limits.hmax, rel=1e-9)


def test_python_reference_accepts_exactly_the_range(dd):
    """Mutant: the Python reference of the upper step made exclusive at the range (discretize.py);
    same inclusive rule as the generated C (header: values beyond the range give RANGE)."""
    from codegen.discretize import STATUS_RANGE
    r = dd.ranges
    for y in ([r.stroke, 0.0], [-r.stroke, 0.0], [0.0, r.body_velocity], [0.0, -r.body_velocity]):
        ref = dd.upper_reference()
        ref.step(y)
        assert not ref.status & STATUS_RANGE, y
        beyond = [math.nextafter(v, math.copysign(math.inf, v)) if v else 0.0 for v in y]
        ref.step(beyond)
        assert ref.status == STATUS_RANGE, beyond


FIXED_EDGE = r"""
#include <stdio.h>
#include "{p}.h"
int main(void) {{
    {p}_upper_instance u;
    const long lim[2] = {{ {P}_STROKE_LIMIT, {P}_BODY_VELOCITY_LIMIT }};
    int k, sgn;
    for (k = 0; k < 2; ++k) {{
        for (sgn = -1; sgn <= 1; sgn += 2) {{
            long e = sgn * lim[k], b = sgn * (lim[k] + 1);
            unsigned se, sb;
            {p}_upper_init(&u);
            (void){p}_upper_step(&u, ({wt})(k == 0 ? e : 0), ({wt})(k == 1 ? e : 0));
            se = u.status;
            {p}_upper_init(&u);
            (void){p}_upper_step(&u, ({wt})(k == 0 ? b : 0), ({wt})(k == 1 ? b : 0));
            sb = u.status;
            printf("%ld %u %u\n", e, se, sb);
        }}
    }}
    return 0;
}}
"""


def test_fixed_step_accepts_exactly_the_integer_limit(tmp_path, prm):
    """Mutant: the fixed-point range check made exclusive (fixed.c.j2). At exactly the plan's
    integer limit (limits_q of <prefix>_plan.json, = round(range x 2^frac)) the compiled C must not
    answer RANGE; one LSB beyond it must (RANGE = 2)."""
    from codegen.emit import build
    cc = shutil.which("gcc")
    assert cc, "gcc is missing: apt-get install gcc (scripts/setup.sh)"
    em = build(prm, "S1", precision="fixed16")
    pfx = em.prefix
    for name, data in em.files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(data)
    plan = json.loads(em.files[f"{pfx}_plan.json"])
    src = FIXED_EDGE.format(p=pfx, P=pfx.upper(), wt="int16_t")
    (tmp_path / "edge.c").write_text(src)
    subprocess.run([cc, "-std=c99", "-O1", "-I", str(tmp_path), "-o", str(tmp_path / "edge"),
                    str(tmp_path / "edge.c"), str(tmp_path / f"{pfx}.c")], check=True)
    out = subprocess.run([str(tmp_path / "edge")], capture_output=True, text=True, check=True).stdout.split("\n")
    rows = [tuple(int(x) for x in line.split()) for line in out if line.strip()]
    lq = plan["limits_q"] if "limits_q" in plan else plan["checks"]["limits_q"]
    assert sorted({abs(e) for e, _, _ in rows}) == sorted({lq["stroke"], lq["body_velocity"]})
    for e, se, sb in rows:
        assert not se & 2, (e, se)
        assert sb & 2, (e, sb)


def test_destabilizing_controller_is_refused_as_unstable(prm, s1):
    """Mutant: the closed-loop stability test of the verification disabled (synthesis/verify.py).
    A controller made here to destabilize the loop (the S1 controller with its feedback sign
    reversed and x 50: the closed-loop matrix, formed here with python-control, has an eigenvalue in
    the right half plane) must be refused as unstable, one VerificationError, not a crash."""
    from codegen.synthesis import StateSpace
    k = s1.controller
    bad = StateSpace(A=k.A, B=k.B, C=-50 * k.C, D=-50 * k.D)
    p = plant(prm, "S1")
    G = control.ss(p.A, p.B2, p.Cy, np.zeros((2, 1)))
    cl = control.feedback(G, control.ss(bad.A, bad.B, bad.C, bad.D), sign=+1)
    assert np.max(np.linalg.eigvals(np.asarray(cl.A)).real) > 0
    with pytest.raises(VerificationError, match="unstable"):
        from_controller(prm, "S1", "paper", bad, 1e6, "test: destabilizing controller")


def test_rms_body_acceleration_recomputed_from_the_series(prm):
    """Mutant: rms_body_acc computed from the W_k-weighted signal. RMS over time of the body
    acceleration ddxs = (-ks (xs - xu) - cs (dxs - dxu) + u) / ms, written here from the quarter-car
    equations (paper eq. 1) and the series, by the trapezoid rule (rel 1e-3: the sample step is 1e-4 s
    against a ~1.5 Hz body mode; the W_k-weighted RMS differs by tens of %)."""
    r = simulate.run(prm, "S1", road.bump(prm))
    m = energy.metrics(r, prm)
    v = prm.vehicle
    x = r.states
    acc = (-v.ks * x[:, 0] - v.cs * (x[:, 1] - x[:, 3]) + prm.motor.phi * r.current) / v.ms
    T = r.t[-1] - r.t[0]
    rms = math.sqrt(float(np.trapezoid(acc * acc, r.t)) / T)
    # trapezoid vs the package's rectangle rule at h = 100 us on a signal with content to ~100 Hz: O(h f) ~
    # 1e-4; 1e-3
    assert m["rms_body_acc"] == pytest.approx(rms, rel=1e-3)
    # max of the same series: exact up to the output's repr round trip
    assert m["peak_body_acc"] == pytest.approx(float(np.max(np.abs(acc))), rel=1e-9)
    assert abs(m["rms_body_acc_wk"] / rms - 1) > 10 * 1e-3       # the check tells the two apart


@pytest.mark.parametrize("precision", ["fixed16", "fixed32"])
def test_integral_range_lets_the_integrator_command_any_voltage(dd, precision):
    """Mutant: the integral-state range made too small. U_unsat = -k1 i_meas - k2 sigma: for every
    measured current in the plausibility range the integrator alone must be able to command any
    voltage of the supply, i.e. |k2| sigma_max >= U_max + |k1| I_range (hand derivation; k1, k2 the
    discrete gains, sigma_max the plan's integer clamp converted with its Q format). Otherwise a
    steady current against back-EMF is clamped short of its reference."""
    p = fp.plan_fixed(dd, precision)
    k1, k2 = (float(k) for k in dd.current_loop.Kd)
    sigma_max = p.sigma_max_q * 2.0 ** -p.signals["sigma"].frac
    need = dd.current_loop.u_max + abs(k1) * p.ranges.current
    assert abs(k2) * sigma_max >= need, (abs(k2) * sigma_max, need)


def test_e2e_counter_jump_of_exactly_max_delta_is_accepted():
    """Mutant: the alive-counter check made exclusive (canbus/e2e.py). AUTOSAR E2E profile 1
    (E2E_P01Check): a counter difference 1 <= delta <= MaxDeltaCounter is OK, delta = 0 repeated,
    delta > MaxDeltaCounter a jump; differences taken mod 15 (counter 0..14), written here."""
    from codegen.canbus import e2e
    for max_delta in (1, 3, 5):
        for last in (0, 7, 13, 14):
            for delta in range(0, 15):
                cc = e2e.CounterCheck(max_delta=max_delta)
                assert cc.check(last) == e2e.INITIAL
                want = e2e.REPEATED if delta == 0 else e2e.OK if delta <= max_delta else e2e.JUMP
                assert cc.check((last + delta) % 15) == want, (max_delta, last, delta)


def test_failed_swap_of_a_tree_restores_the_old_tree(tmp_path, monkeypatch):
    """Mutant: the restore of the old tree after a failed swap removed (fsutil.py). The new tree is
    complete but the rename putting it in place fails (os.rename raising for the ".new." folder,
    as a full disk or a crash would): the folder must hold the old files again, nothing else."""
    out = tmp_path / "out"
    fsutil.atomic_write_tree(out, {"manifest.json": b"old manifest", "a.c": b"old a"})  # ours: stamped
    # the two-rename swap (the fallback where renameat2's exchange is missing) is the path with a
    # restore step; the exchange itself has no instant without the old tree
    monkeypatch.setenv("_GEN_CONTROLLER_NO_EXCHANGE", "1")
    real = os.rename

    def flaky(src, dst, *a, **k):
        if ".new." in os.path.basename(str(src)):
            raise OSError("simulated failure of the swap")
        return real(src, dst, *a, **k)
    monkeypatch.setattr(fsutil.os, "rename", flaky)
    from codegen.errors import ConfigError
    with pytest.raises(ConfigError, match="simulated failure"):     # one-line error naming --out
        fsutil.atomic_write_tree(out, {"manifest.json": b"new manifest", "b.c": b"new b"})
    assert sorted(p.name for p in out.iterdir()) == sorted(["a.c", "manifest.json", fsutil.STAMP])
    assert (out / "manifest.json").read_text() == "old manifest" and (out / "a.c").read_text() == "old a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]        # no temporary folders left
