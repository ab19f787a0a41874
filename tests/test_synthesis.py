"""Upper synthesis, checked independently of the LMI variables.

The H-infinity norm is recomputed here by a different method than the package's Hamiltonian
bisection: SLICOT AB13DD (through slycot) and a dense frequency sweep refined by a bounded scalar
search; the closed loop is formed with python-control's LFT, not with the package's code.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import minimize_scalar
from scipy.signal import lsim

from codegen import params as P
from codegen.errors import InfeasibleDesign
from codegen.plant import plant
from codegen.synthesis import synthesize, synthesize_cached


def lft_closed_loop(prm, scheme, k):
    """w -> [z; z4] of the plant closed with controller k, via python-control (independent)."""
    p = plant(prm, scheme)
    C = np.vstack([p.C1, p.C2, p.Cy])
    D = np.block([[p.D11, p.D12], [p.D21, p.D22], [p.Dy, np.zeros((2, 1))]])
    G = control.ss(p.A, np.hstack([p.B1, p.B2]), C, D)
    K = control.ss(k.A, k.B, k.C, k.D)
    cl = G.lft(K, nu=1, ny=2)
    return cl, p.C1.shape[0]


def sweep_hinf(sys) -> float:
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    sv = lambda w: np.linalg.svd(C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D, compute_uv=False)[0]
    ws = np.logspace(-2, 5, 4000)
    vals = np.array([sv(w) for w in ws])
    i = int(np.argmax(vals))
    lo, hi = ws[max(i - 1, 0)], ws[min(i + 1, len(ws) - 1)]
    r = minimize_scalar(lambda w: -sv(w), bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
    return max(vals[i], -r.fun)


def slicot_hinf(sys) -> float:
    from slycot import ab13dd
    A, B, C, D = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    # SLICOT ab13dd's own relative accuracy
    gpeak, fpeak = ab13dd("C", "I", "N", "D", n, m, p, A, np.eye(n), B, C, D, tol=1e-10)
    return float(gpeak)


@pytest.mark.parametrize("mode", ["paper", "hinf"])
@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_feasible_verified_and_independently_checked(default_params, scheme, mode):
    d = synthesize_cached(default_params, scheme, mode)
    cl, nz = lft_closed_loop(default_params, scheme, d.controller)
    clz = cl[:nz, :]
    assert np.max(np.linalg.eigvals(cl.A).real) < 0, "closed loop unstable"
    h_sweep = sweep_hinf(clz)
    h_slicot = slicot_hinf(clz)
    # SLICOT (tol 1e-10) vs a golden-section sweep to xatol 1e-10 at a peak of curvature ~1: both ~1e-10; 1e-6
    assert h_slicot == pytest.approx(h_sweep, rel=1e-6)
    assert h_sweep <= d.gamma * (1 + 1e-3)
    # the package's bisection is to 2e-9 relative (verify.hinf_norm rtol 1e-9); 1e-6 is slack
    assert d.verification.hinf_norm == pytest.approx(h_slicot, rel=1e-6)
    # generalized-H2 from a Gramian computed here
    A4, B4, C4 = (np.asarray(m) for m in (cl.A, cl.B, cl[nz:nz + 3, :].C))
    W = sla.solve_continuous_lyapunov(A4, -B4 @ B4.T)
    g = np.sqrt(np.diag(C4 @ W @ C4.T))
    # Lyapunov solves of the same loop: cond(W) ~1e3 x eps ~ 1e-13; 1e-6 is slack
    assert np.allclose(d.verification.gh2_norms, g, rtol=1e-6)
    assert d.solver["status"] in ("optimal", "optimal_inaccurate")


def test_s1_hinf_sits_on_the_invariant_point_limit(default_params):
    """docs/design-notes.md#invariant-point: gamma of S1 cannot go below w0 mu / ms, and the optimum reaches it."""
    v = default_params.vehicle
    limit = math.sqrt(v.ku / v.mu) * v.mu / v.ms
    d = synthesize_cached(default_params, "S1", "hinf")
    # below the limit only by the accuracy of the norm's bisection (2 x its rtol 1e-9, verify.hinf_norm)
    assert limit * (1 - 2e-9) <= d.verification.hinf_norm
    # above it by what the LMIs are solved to: every strict LMI is imposed as >= lmi_margin I (1e-7)
    # and clarabel stops at a 1e-8 relative gap, which lift gamma by O(lmi_margin) relative (measured
    # 5.2e-8); 10 x lmi_margin. The verified norm is <= gamma up to the bisection's accuracy.
    assert d.gamma <= limit * (1 + 10 * default_params.design.lmi_margin)
    assert d.verification.hinf_norm <= d.gamma * (1 + 2e-9)


def test_paper_mode_is_labelled_heuristic(default_params):
    d = synthesize_cached(default_params, "S1", "paper")
    assert "heuristic" in d.guarantee and "guarantees nothing" in d.guarantee
    # the bound it does give: ||T_z4||_g < gamma (docs/design-notes.md#gamma-placement)
    assert np.max(d.verification.gh2_norms) < d.gamma


def test_printed_form_is_reported_infeasible(default_params):
    with pytest.raises(InfeasibleDesign, match="as printed"):
        synthesize(default_params, "S1", "printed")


def test_rigorous_infeasible_with_envelope(default_params):
    with pytest.raises(InfeasibleDesign) as ei:
        synthesize(default_params, "S1", "rigorous")
    res = ei.value.result
    assert res["feasible"] is False
    env = res["envelope"]
    # docs/design-notes.md#energy-to-peak-guarantee states best worst-case peak sqrt(rho_bump t*) = 1.95
    # (3 digits: +/- 0.005); the largest bump is then the 10 cm bump divided by it, 5.1 cm
    assert env["best_peak"] == pytest.approx(1.95, abs=0.005)
    assert env["bump_height_max_m"] == pytest.approx(default_params.bump.height / 1.95, rel=0.005 / 1.95 + 1e-9)
    # independent bracket: the envelope design (rigorous, rho = 0.98 rho_max) has peaks <= 1 at its
    # rho, so its energy-to-peak gains (Gramian computed here from python-control's LFT) give, at the
    # bump's energy, a worst case between the optimum over all controllers (the envelope without a
    # pole region, where the change of variables is exact: no controller beats it) and
    # best_peak / sqrt(0.98) (1e-6: the Lyapunov solve and the solver's 1e-9 tolerances). With the
    # pole region the common Lyapunov matrix makes best_peak conservative, so it is no lower bound.
    d = synthesize_cached(default_params, "S1", "rigorous", True)
    cl, nz = lft_closed_loop(default_params, "S1", d.controller)
    A4, B4, C4 = (np.asarray(m) for m in (cl.A, cl.B, cl[nz:nz + 3, :].C))
    W = sla.solve_continuous_lyapunov(A4, -B4 @ B4.T)
    worst = math.sqrt(default_params.rho_bump) * float(np.max(np.sqrt(np.diag(C4 @ W @ C4.T))))
    margin = d.rho / env["rho_max"]
    free = P.override(default_params, "design.pole_region", disk_radius=0.0, min_damping_ratio=0.0)
    with pytest.raises(InfeasibleDesign) as ef:
        synthesize(free, "S1", "rigorous")
    infimum = ef.value.result["envelope"]["best_peak"]
    assert infimum <= env["best_peak"] * (1 + 1e-6)
    assert infimum * (1 - 1e-6) <= worst <= env["best_peak"] / math.sqrt(margin) * (1 + 1e-6)
    # closed forms of the same rho_max: a few ulps
    assert env["bump_height_max_m"] == pytest.approx(
        0.1 * math.sqrt(env["rho_max"] / default_params.rho_bump), rel=1e-12)
    # closed forms of the same rho_max: a few ulps; 1e-9 is slack
    assert env["best_peak"] == pytest.approx(math.sqrt(default_params.rho_bump / env["rho_max"]), rel=1e-9)


def bump_velocity(height, length, speed, t):
    """Road velocity of the bump (Am/2)(1 - cos(2 pi l / L)), computed here, not by codegen.road."""
    l = speed * t
    w = height / 2 * (2 * math.pi / length) * np.sin(2 * math.pi * l / length) * speed
    return np.where((l >= 0) & (l <= length), w, 0.0)


def test_rigorous_at_envelope_keeps_bump_peaks_below_one(default_params):
    d = synthesize_cached(default_params, "S1", "rigorous", True)
    # peaks are <= 1 up to the LMIs' margin 1e-7 and clarabel's 1e-8 feasibility tolerance; 1e-6 = 10 x
    assert np.max(d.verification.peak_bounds) <= 1 + 1e-6
    height = default_params.bump.height * math.sqrt(d.rho / default_params.rho_bump)
    cl, nz = lft_closed_loop(default_params, "S1", d.controller)
    t = np.linspace(0, 3.0, 30001)
    w = bump_velocity(height, default_params.bump.length, default_params.bump_speed, t)
    s4 = cl[nz:nz + 3, :]
    _, z, _ = lsim((s4.A, s4.B, s4.C, s4.D), w, t)
    # energy of that input is the design rho
    assert np.trapezoid(w**2, t) == pytest.approx(d.rho, rel=1e-3)
    peaks = np.max(np.abs(z), axis=0)
    assert np.all(peaks <= 1.0), peaks
    # and the response is not degenerate (the test could fail): the bump is not the worst input of
    # its energy, its largest peak sits at about half the worst-case bound (0.50 measured with the
    # default pole region, 0.55 with the disk alone), so a quarter is far from both
    assert np.max(peaks) > 0.25


def test_rigorous_beyond_envelope_never_returns_a_design(default_params):
    from codegen.errors import UserError
    d = synthesize_cached(default_params, "S1", "rigorous", True)
    rho_max = d.envelope.rho_max
    with pytest.raises(InfeasibleDesign):
        synthesize(P.override(default_params, "design", rho=2.0 * rho_max), "S1", "rigorous")
    # near the boundary the solver may claim success (which depends on the BLAS kernel: with
    # OPENBLAS_CORETYPE=Haswell it does at 1.1 x); verification must then refuse the design
    for factor in (1.1, 1.03):
        with pytest.raises(UserError):
            synthesize(P.override(default_params, "design", rho=factor * rho_max), "S1", "rigorous")


_SYNTH_IN_CHILD = (
    "import json, sys; from codegen import params as P; from codegen.synthesis import synthesize;"
    "d = synthesize(P.load(None), 'S2', 'paper');"
    "json.dump({'gamma': d.gamma, **{k: getattr(d.controller, k).tolist() for k in 'ABCD'}}, sys.stdout)")


def _synth_in_child(**env):
    import json
    import os
    import subprocess
    import sys
    e = dict(os.environ, **env)
    e.setdefault("PYTHONPATH", os.getcwd())
    proc = subprocess.run([sys.executable, "-c", _SYNTH_IN_CHILD], capture_output=True, text=True, env=e)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def test_reproducible_across_processes_hash_seeds_and_blas_kernels():
    """Two fresh interpreters with different hash seeds (dict/set order) give the same controller to
    1e-9 (the solver's tolerances are 1e-9: tol_gap_rel, tol_feas); a third with another OpenBLAS
    kernel reaches the same gamma to 1e-5 (the README's promise for `check`; its controller may
    differ: the LMI optimum is unique in gamma only, see README "Designs are inputs")."""
    import platform
    a = _synth_in_child(PYTHONHASHSEED="1")
    b = _synth_in_child(PYTHONHASHSEED="4242")
    for k in "ABCD":
        x, y = np.array(a[k]), np.array(b[k])
        # two processes, other hash seeds and BLAS kernels: the LMI solution moves by the solver's 1e-9
        # tolerance times cond ~1
        assert np.allclose(x, y, rtol=1e-9, atol=1e-9 * np.max(np.abs(x)))
    kernel = {"x86_64": "Nehalem", "aarch64": "ARMV8"}.get(platform.machine())
    assert kernel, f"no second OpenBLAS kernel known for {platform.machine()}: add one here"
    c = _synth_in_child(PYTHONHASHSEED="7", OPENBLAS_CORETYPE=kernel)
    # gamma of two processes/BLAS kernels: clarabel stops at a 1e-8 relative gap and the optimum is unique in
    # gamma; 1e-5
    assert c["gamma"] == pytest.approx(a["gamma"], rel=1e-5)


def test_pole_region_is_respected(default_params):
    prm = P.override(default_params, "design.pole_region", disk_radius=800.0, min_decay=2.0,
                     max_angle_deg=75.0)
    d = synthesize(prm, "S1", "hinf")
    poles = d.verification.closed_loop_poles
    # the pole-region LMIs hold to clarabel's 1e-8 feasibility and the 1e-7 margin; the eigenvalues to ~1e-13;
    # 1e-6
    assert np.max(np.abs(poles)) <= 800.0 * (1 + 1e-6)
    assert np.max(poles.real) <= -2.0 * (1 - 1e-6)
    # damping sector: |Im| <= tan(75 deg) |Re|, i.e. damping ratio >= cos(75 deg)
    assert np.all(np.abs(poles.imag) <= np.tan(np.radians(75.0)) * np.abs(poles.real) * (1 + 1e-6))
    free = synthesize(P.override(default_params, "design.pole_region", disk_radius=0.0), "S1", "hinf")
    assert np.max(np.abs(free.verification.closed_loop_poles)) > 800.0  # the region did something
    assert d.split_condition >= 1.0


def test_scs_is_selectable_and_judged_by_the_independent_check(default_params):
    """SCS at practical tolerances often returns points that violate the LMIs (docs/design-notes.md#lmi-scaling). Whatever it
    returns, the package must accept it exactly when the closed loop recomputed here (SLICOT norm of
    the recovered controller) meets the claimed gamma, and refuse it (one line) otherwise."""
    from codegen.errors import VerificationError
    from codegen.synthesis.lmi import scale_plant, scaling_for, solve_design
    from codegen.synthesis.recover import recover

    prm = P.override(default_params, "design", solver="scs")
    ds = prm.design
    sp = scale_plant(plant(prm, "S1"), scaling_for(prm))
    sol, status = solve_design(sp, mode="hinf", rho=prm.rho, peak_form=ds.peak_form,
                               region=ds.pole_region, solver="scs", margin=ds.lmi_margin,
                               tie_break=ds.tie_break)
    assert sol is not None and sol.solver == "scs", status
    k, _ = recover(sol, sp)
    cl, nz = lft_closed_loop(prm, "S1", k)
    ok = np.max(np.linalg.eigvals(cl.A).real) < 0 and slicot_hinf(cl[:nz, :]) <= sol.gamma * (1 + 1e-3)
    if ok:
        d = synthesize(prm, "S1", "hinf")
        # SCS stops at its 1e-6..1e-4 tolerances (first-order solver), so its gamma is good to ~1e-4; 1e-3 =
        # design.hinf_tolerance
        assert d.solver["name"] == "scs" and d.verification.hinf_norm <= d.gamma * (1 + 1e-3)
    else:
        with pytest.raises(VerificationError) as ei:
            synthesize(prm, "S1", "hinf")
        assert "\n" not in str(ei.value)


@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_packaged_designs_have_the_minimum_damping_and_synth_json_reports_it(default_params, scheme):
    """Issue 10 item 4: every closed-loop pole of the paper-mode designs has damping ratio >= 0.05
    (the default design.pole_region.min_damping_ratio), recomputed here from python-control's LFT of
    the packaged controller; `synth --json` reports the same figure for its fresh synthesis."""
    import json
    import subprocess
    import sys

    from codegen import designs
    d = designs.design_for(default_params, scheme)
    cl, _ = lft_closed_loop(default_params, scheme, d.controller)
    poles = np.linalg.eigvals(np.asarray(cl.A))
    zeta = float(np.min(-poles.real / np.abs(poles)))
    # the sector LMI holds with the solver's 1e-9 feasibility margin; 1e-6 covers the eigenvalue
    # computation of this well-conditioned 8x8 closed loop
    assert zeta >= 0.05 * (1 - 1e-6)
    out = subprocess.run([sys.executable, "-m", "codegen", "synth", "--scheme", scheme, "--json"],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    js = json.loads(out)
    assert js["pole_region"]["min_damping_ratio"] == 0.05
    assert js["min_damping_ratio"] >= 0.05 * (1 - 1e-6)
    # fresh synthesis and packaged design reach the same optimum in gamma; their damping agrees to
    # the 10 digits the packaged controller keeps, through the pole sensitivity (1e-3 relative)
    assert js["min_damping_ratio"] == pytest.approx(zeta, rel=1e-3)


def test_a_controller_below_the_minimum_damping_is_refused(default_params):
    """The verification recomputes the closed-loop damping from the recovered loop: S2 designed with
    the disk alone (a pair at damping ~3.6e-5, docs/design-notes.md#min-damping) meets its gamma but
    is refused under the default minimum damping 0.05, naming the field."""
    from codegen.errors import VerificationError
    from codegen.synthesis.design import from_controller
    free = P.override(default_params, "design.pole_region", min_damping_ratio=0.0)
    d = synthesize_cached(free, "S2", "paper")
    poles = np.linalg.eigvals(np.asarray(lft_closed_loop(free, "S2", d.controller)[0].A))
    assert float(np.min(-poles.real / np.abs(poles))) < 1e-3      # the lightly damped pair is there
    with pytest.raises(VerificationError, match="min_damping_ratio"):
        from_controller(default_params, "S2", "paper", d.controller, d.gamma, "test")
    from_controller(free, "S2", "paper", d.controller, d.gamma, "test")   # accepted without the demand
