#!/usr/bin/env python3
"""Curated mutation testing of regen-suspension-codegen.

Each mutant is one (or a few) exact textual replacements in one file, with what it breaks. For each
mutant the harness

0. checks the baseline: the unmutated snapshot, regenerated, passes every mapped test file (else
   a failing test would "kill" mutants);
1. copies the repository (without .git and caches) to a temporary folder and applies the mutant;
2. regenerates ``generated/`` there from the mutated code (``python -m codegen``), so that the
   byte comparison with committed output cannot be what kills it (if the generator itself refuses
   to run, e.g. because its own verification rejects the mutated design, the mutant counts as
   killed "by generation");
3. runs the test files mapped to the mutant with ``pytest -x`` (stop at the first failure); a
   survivor of those is run again on the whole fast tier (``-m "not slow"``) unless
   ``--no-fallback``.

It prints one line per mutant, the score and the survivors (with the reason recorded in
``SURVIVOR_REASONS`` when one is known), and writes a JSON report (``--report``).

Usage::

    python scripts/mutation.py                 # all mutants, 2 at a time
    python scripts/mutation.py --list          # the mutants, and a check that each applies once
    python scripts/mutation.py --only fixed-si-voltage-scale,kaw-halved --jobs 1
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IND = "tests/test_independent_checks.py"


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    edits: tuple[tuple[str, str], ...]      # (exact original snippet, replacement), each must occur once
    breaks: str
    tests: tuple[str, ...]
    named: bool = False                     # one of the 11 mutants of issue 14
    extra: dict = field(default_factory=dict)


def M(id, file, old, new, breaks, tests, named=False, more=()):
    return Mutant(id, file, ((old, new),) + tuple(more), breaks, tuple(tests), named)


MUTANTS: list[Mutant] = [
    # ---- synthesis ---------------------------------------------------------------------------
    M("verify-refusal-removed", "codegen/synthesis/design.py",
      "    if ver.hinf_norm > gamma * (1 + ds.hinf_tolerance):",
      "    if False and ver.hinf_norm > gamma * (1 + ds.hinf_tolerance):",
      "a controller whose verified norm exceeds gamma is accepted", [IND, "tests/test_designs.py"], named=True),
    M("check-synthesis-disabled", "codegen/cli/check.py", "GAMMA_RTOL = 1e-5", "GAMMA_RTOL = 1e9",
      "`check` no longer compares a fresh synthesis with the packaged gamma", [IND], named=True,
      more=[("NORM_RTOL = 1e-4", "NORM_RTOL = 1e9")]),
    M("lmi-d11-dropped", "codegen/synthesis/lmi.py", "        m43 = sp.D11", "        m43 = 0 * sp.D11",
      "bounded-real LMI without the direct road feed-through (S2/S3)", ["tests/test_synthesis.py"]),
    M("lmi-coupling-dropped", "codegen/synthesis/lmi.py",
      "cons = [M >> self.margin * np.eye(M.shape[0]) for _, M in self.psd]",
      "cons = [M >> self.margin * np.eye(M.shape[0]) for _, M in self.psd[1:]]",
      "X, Y coupling LMI [[X, I], [I, Y]] > 0 dropped", ["tests/test_synthesis.py"]),
    M("lmi-peak-corner-doubled", "codegen/synthesis/lmi.py",
      "[R, S, corner * np.eye(nc)]]))", "[R, S, 2 * corner * np.eye(nc)]]))",
      "lumped peak constraint twice as loose (paper mode)", ["tests/test_synthesis.py", "tests/test_designs.py"]),
    M("hinf-bisection-coarse", "codegen/synthesis/verify.py", "        g = (1 + 2 * rtol) * lb",
      "        g = (1 + 2e-2) * lb", "H-infinity norm only to 2 % (may under-report)", ["tests/test_synthesis.py"]),
    M("gh2-scaled", "codegen/synthesis/verify.py",
      "    return np.sqrt(np.maximum(np.einsum(\"ij,jk,ik->i\", cl.C4, W, cl.C4), 0.0))",
      "    return 0.9 * np.sqrt(np.maximum(np.einsum(\"ij,jk,ik->i\", cl.C4, W, cl.C4), 0.0))",
      "energy-to-peak gains 10 % optimistic", ["tests/test_synthesis.py"]),
    M("closed-loop-d11-dropped", "codegen/synthesis/verify.py", "    Dz = p.D11 + p.D12 @ k.D @ p.Dy",
      "    Dz = p.D12 @ k.D @ p.Dy", "verified closed loop without the road feed-through",
      ["tests/test_synthesis.py"]),
    M("stability-unchecked", "codegen/synthesis/verify.py", "    stable = bool(np.max(poles.real) < 0)",
      "    stable = bool(np.max(poles.real) < 1e3)", "an unstable closed loop is called stable",
      [IND, "tests/test_designs.py", "tests/test_synthesis.py"]),
    # ---- plant ------------------------------------------------------------------------------
    M("plant-damping-sign", "codegen/plant.py", "        [ks / mu, cs / mu, -ku / mu, -cs / mu],",
      "        [ks / mu, cs / mu, -ku / mu, cs / mu],", "unsprung-mass damping sign", ["tests/test_plant.py"]),
    M("plant-tyre-load-scale", "codegen/plant.py", "    C2[1, 2] = params.vehicle.ku / params.tyre_static_load",
      "    C2[1, 2] = 0.5 * params.vehicle.ku / params.tyre_static_load", "tyre-load constraint output halved",
      ["tests/test_plant.py", "tests/test_synthesis.py"]),
    # ---- discretization ---------------------------------------------------------------------
    M("prewarp-factor", "codegen/discretize.py", "            t_eff = 2 * math.tan(w * ts / 2) / w",
      "            t_eff = math.tan(w * ts / 2) / w", "prewarped Tustin at the wrong frequency",
      ["tests/test_discretize.py"]),
    M("zoh-half-step", "codegen/discretize.py", "    E = expm(M * ts)", "    E = expm(M * ts * 0.5)",
      "plant sampled at half the sample time", ["tests/test_discretize.py"]),
    M("dhinf-bilinear-scale", "codegen/discretize.py", "    r2 = math.sqrt(2.0)", "    r2 = 1.0",
      "discrete H-infinity norm halved by the bilinear map", ["tests/test_discretize.py"]),
    M("discrete-loop-feedthrough-sign", "codegen/discretize.py",
      "    A = np.block([[Phi + G2 @ Dd @ p.Cy, G2 @ Cd], [Bd @ p.Cy, Ad]])",
      "    A = np.block([[Phi - G2 @ Dd @ p.Cy, G2 @ Cd], [Bd @ p.Cy, Ad]])",
      "discrete closed loop with the controller feed-through's sign flipped", ["tests/test_discretize.py"]),
    M("delay-output-gain", "codegen/discretize.py",
      "        Cd = np.hstack([np.zeros((1, nk)), np.ones((1, 1))])",
      "        Cd = np.hstack([np.zeros((1, nk)), 0.5 * np.ones((1, 1))])", "one-sample delay halves the output",
      ["tests/test_discretize.py"]),
    M("rate-check-factor", "codegen/discretize.py", "    if s.rate_upper < 2 * f_up:",
      "    if s.rate_upper < 1 * f_up:", "upper rate below twice the fastest pole accepted",
      ["tests/test_discretize.py"]),
    M("reference-range-exclusive", "codegen/discretize.py",
      "        elif abs(stroke) > r.stroke or abs(vel) > r.body_velocity:",
      "        elif abs(stroke) >= r.stroke or abs(vel) >= r.body_velocity:",
      "Python reference rejects exactly the plausibility range", [IND, "tests/test_discretize.py"]),
    M("stroke-range-factor", "codegen/discretize.py", "STROKE_RANGE_FACTOR = 2.0 ", "STROKE_RANGE_FACTOR = 1.5 ",
      "stroke plausibility range 1.5 hmax instead of the documented 2 hmax", [IND, "tests/test_emit.py"]),
    # ---- current loop -----------------------------------------------------------------------
    M("kaw-halved", "codegen/current_loop.py", "    kaw_d = 0.0 if kaw == 0.0 else 1.0 / (k2d * tt)",
      "    kaw_d = 0.0 if kaw == 0.0 else 0.5 / (k2d * tt)", "back-calculation gain halved",
      [IND, "tests/test_current_loop.py"], named=True),
    M("current-k1d", "codegen/current_loop.py", "    k1d = (ad + 1.0 + c1) / bd", "    k1d = (ad + 1.1 + c1) / bd",
      "discrete current-loop poles misplaced", ["tests/test_current_loop.py"]),
    M("current-sat-limit", "codegen/current_loop.py", "    u = min(max(u_unsat, -d.u_max), d.u_max)",
      "    u = min(max(u_unsat, -2 * d.u_max), 2 * d.u_max)", "voltage limited at twice the supply",
      ["tests/test_current_loop.py"]),
    M("current-error-sign", "codegen/current_loop.py", "    e = i_meas - i_ref\n",
      "    e = i_ref - i_meas\n", "integral of the current error with the wrong sign",
      ["tests/test_current_loop.py"]),
    M("clamping-never-freezes", "codegen/current_loop.py",
      "        pushing = sat and ((u_unsat > d.u_max and e < 0) or (u_unsat < -d.u_max and e > 0))",
      "        pushing = False", "clamping anti-windup never freezes the integrator",
      [IND, "tests/test_current_loop.py", "tests/test_simulate.py"]),
    # ---- energy -----------------------------------------------------------------------------
    M("regen-power-scaled", "codegen/energy.py", "        \"avg_power_regen_w\": (E[\"mech_in\"] - E[\"copper\"]) / T,",
      "        \"avg_power_regen_w\": 1.1 * (E[\"mech_in\"] - E[\"copper\"]) / T,",
      "headline recovered power 10 % high", [IND, "tests/test_energy.py"], named=True),
    M("eq25-sign", "codegen/energy.py", "        \"avg_power_eq25_w\": (-E[\"mech_in\"] - E[\"copper\"]) / T,",
      "        \"avg_power_eq25_w\": (E[\"mech_in\"] - E[\"copper\"]) / T,", "eq. (25) as printed loses its sign flip",
      ["tests/test_energy.py"]),
    M("wk-f5", "codegen/energy.py", "w5, q5, w6, q6 = 2 * math.pi * 2.37, 0.91,", "w5, q5, w6, q6 = 2 * math.pi * 2.0, 0.91,",
      "ISO 2631-1 W_k upward-step frequency", ["tests/test_energy.py"]),
    M("rms-uses-weighted", "codegen/energy.py", "        \"rms_body_acc\": _rms(t, acc),",
      "        \"rms_body_acc\": _rms(t, acc_wk),", "unweighted RMS reported as the weighted one",
      [IND, "tests/test_energy.py", "tests/test_simulate.py"]),
    # ---- road -------------------------------------------------------------------------------
    M("iso-psd-exponent", "codegen/road.py", "    G[1:] = gd0 * (ISO_N0 / np.maximum(n[1:], ISO_N_MIN)) ** 2",
      "    G[1:] = gd0 * (ISO_N0 / np.maximum(n[1:], ISO_N_MIN)) ** 1.5", "ISO 8608 PSD slope w = 1.5 instead of 2",
      ["tests/test_road.py"]),
    M("iso-amplitude", "codegen/road.py", "    s = np.sqrt(G * dn) * n_pts / 2.0", "    s = np.sqrt(2 * G * dn) * n_pts / 2.0",
      "ISO road variance doubled", ["tests/test_road.py"]),
    M("bump-height", "codegen/road.py", "        return 0.5 * am * (1.0 - np.cos(2.0 * np.pi * s / length))",
      "        return am * (1.0 - np.cos(2.0 * np.pi * s / length))", "bump twice as high",
      ["tests/test_road.py"]),
    # ---- fixed point ------------------------------------------------------------------------
    M("i-ref-bound-x100", "codegen/fixedpoint/plan.py", "                        plan.ranges)[\"total\"]\n",
      "                        plan.ranges)[\"total\"] * 100\n",
      "guaranteed i_ref error bound 100 x loose", [IND, "tests/test_fixedpoint.py"], named=True),
    M("deviation-margin-x100", "codegen/fixedpoint/bittrue.py", "DEVIATION_MARGIN = 3.0", "DEVIATION_MARGIN = 300.0",
      "reported fixed16 deviation bound 100 x loose", [IND], named=True),
    M("bound-meaningful-forced", "codegen/fixedpoint/plan.py",
      "        out[\"i_ref_error_bound_meaningful\"] = bool(out[\"i_ref_error_bound_A\"] < i_max)",
      "        out[\"i_ref_error_bound_meaningful\"] = True", "the fixed16 'bound exceeds i_max' warning never appears",
      [IND], named=True),
    M("quantize-truncates", "codegen/fixedpoint/bittrue.py",
      "    return int(v + 0.5) if v >= 0 else -int(-v + 0.5)", "    return int(v)",
      "bit-true SI quantization truncates", ["tests/test_fixedpoint.py"]),
    M("rsr-truncates", "codegen/fixedpoint/bittrue.py",
      "    return (v + (1 << (s - 1))) >> s if s > 0 else v", "    return v >> s if s > 0 else v",
      "bit-true model's shifts truncate (the C rounds)", ["tests/test_fixedpoint.py"]),
    M("frac-wasted-bit", "codegen/fixedpoint/plan.py", "    return bits - 1 - (math.floor(math.log2(bound)) + 1)",
      "    return bits - 1 - (math.floor(math.log2(bound)) + 2)", "Q formats waste a bit of resolution",
      ["tests/test_fixedpoint.py"]),
    M("sigma-bound-small", "codegen/fixedpoint/plan.py",
      "    sigma_bound = (u_max + abs(k1) * ranges.current) / abs(k2) * 1.25",
      "    sigma_bound = (u_max + abs(k1) * ranges.current) / abs(k2) * 0.25",
      "integral-state range too small to reach the supply voltage", [IND, "tests/test_fixedpoint.py"]),
    # ---- C templates ------------------------------------------------------------------------
    M("upper-range-exclusive", "templates/upper.c.j2",
      "    if ((stroke_mag > STROKE_RANGE_BITS) || (velocity_mag > VEL_RANGE_BITS)) {",
      "    if ((stroke_mag >= STROKE_RANGE_BITS) || (velocity_mag >= VEL_RANGE_BITS)) {",
      "float C rejects exactly +/-range", [IND], named=True),
    M("upper-saturation-sign", "templates/upper.c.j2", "        i_ref = (i_ref > {{ zero }}) ? I_MAX : -I_MAX;",
      "        i_ref = I_MAX;", "negative saturation returns +I_MAX",
      ["sil_tests/test_sil_backtoback.py", "sil_tests/test_sil_paths.py"]),
    M("current-aw-sign-c", "templates/current.c.j2", "        s->sigma += TS * (e + (KAW * (u_unsat - u)));",
      "        s->sigma += TS * (e - (KAW * (u_unsat - u)));", "C back-calculation with the wrong sign",
      ["sil_tests/test_sil_backtoback.py", "sil_tests/test_sil_paths.py"]),
    M("current-umax-c", "templates/current.c.j2", "        if (u_unsat > U_MAX) {\n            u = U_MAX;",
      "        if (u_unsat > (U_MAX + U_MAX)) {\n            u = U_MAX;", "C voltage clamp only above twice the supply",
      ["sil_tests/test_sil_backtoback.py", "sil_tests/test_sil_paths.py"]),
    M("fixed-range-exclusive", "templates/fixed/fixed.c.j2",
      "(stroke <= {{ PREFIX }}_STROKE_LIMIT) &&", "(stroke < {{ PREFIX }}_STROKE_LIMIT) &&",
      "fixed-point C rejects exactly the stroke limit", [IND, "sil_tests/test_fixed_sil.py"]),
    M("fixed-shift-truncates", "templates/fixed/fixed.c.j2",
      "    acc = (acc + {{ c_int(2 ** (shift - 1), ACC) }}) >> {{ shift }};  /* round to nearest */",
      "    acc = acc >> {{ shift }};  /* round to nearest */", "fixed-point C truncates its shifts",
      ["sil_tests/test_fixed_sil.py"]),
    M("fixed-si-voltage-scale", "templates/fixed/fixed_si.c.j2",
      "    return (double)voltage_q * 0x1p{{ -signals.u.frac }};", "    return (double)voltage_q * 0x1p{{ -signals.u.frac + 1 }};",
      "SI voltage doubled", [IND], named=True),
    M("fixed-si-truncates", "templates/fixed/fixed_si.c.j2",
      "    } else if (v >= 0.0) {\n        q = ({{ wt }})(v + 0.5);\n    } else {\n        q = ({{ wt }})(v - 0.5);\n    }",
      "    } else {\n        q = ({{ wt }})v;\n    }",
      "SI -> integer truncates instead of rounding", [IND], named=True),
    # ---- E2E --------------------------------------------------------------------------------
    M("e2e-poly", "codegen/canbus/e2e.py", "POLY = 0x1D", "POLY = 0x2F", "CRC-8 with the wrong polynomial",
      ["sil_tests/test_can_frames.py", "tests/test_can_dbc.py"]),
    M("e2e-max-delta", "codegen/canbus/e2e.py", "        return OK if delta <= self.max_delta else JUMP",
      "        return OK if delta < self.max_delta else JUMP", "a counter jump of exactly max_delta rejected",
      [IND, "sil_tests/test_can_frames.py", "sil_tests/test_can_node_logic.py"]),
    M("e2e-counter-nibble", "codegen/canbus/e2e.py", "    b[1] = (b[1] & 0xF0) | counter",
      "    b[1] = (b[1] & 0x0F) | counter", "counter write clobbers the high nibble's signal",
      ["sil_tests/test_can_frames.py", "sil_tests/test_can_node_logic.py"]),
    M("e2e-dataid-low-only", "codegen/canbus/e2e.py",
      "    return _crc8_update(0x00, bytes([data_id & 0xFF, data_id >> 8]) + body)",
      "    return _crc8_update(0x00, bytes([data_id & 0xFF]) + body)", "CRC over the data ID's low byte only",
      ["sil_tests/test_can_frames.py", "tests/test_can_dbc.py"]),
    # ---- file writing -----------------------------------------------------------------------
    M("atomic-write-plain", "codegen/fsutil.py",
      "        fd, tmp = tempfile.mkstemp(prefix=f\".{path.name}.tmp.\", dir=path.parent)\n",
      "        path.write_bytes(data)\n        return\n        fd, tmp = tempfile.mkstemp(prefix=f\".{path.name}.tmp.\", dir=path.parent)\n",
      "single-file write not atomic", [IND, "tests/test_fsutil.py"], named=True),
    M("atomic-write-mode", "codegen/fsutil.py", "        os.chmod(tmp, 0o666 & ~umask)",
      "        os.chmod(tmp, 0o600)", "written files not readable by others (umask ignored)",
      ["tests/test_fsutil.py"]),
    M("tree-no-restore", "codegen/fsutil.py", "            except BaseException:\n                os.rename(old, out)",
      "            except BaseException:\n                pass", "a failed tree swap loses the old tree",
      [IND, "tests/test_fsutil.py"]),
]

# Why a survivor survives, once known (an equivalent mutant, or the test added for it).
# Survivors of the first pass (2026-12-15), each killed since by the test named:
#   stability-unchecked   tests/test_independent_checks.py::test_destabilizing_controller_is_refused_as_unstable
#   rms-uses-weighted     tests/test_independent_checks.py::test_rms_body_acceleration_recomputed_from_the_series
#   sigma-bound-small     tests/test_independent_checks.py::test_integral_range_lets_the_integrator_command_any_voltage
#   e2e-max-delta         tests/test_independent_checks.py::test_e2e_counter_jump_of_exactly_max_delta_is_accepted
#   tree-no-restore       tests/test_independent_checks.py::test_failed_swap_of_a_tree_restores_the_old_tree
SURVIVOR_REASONS: dict[str, str] = {}

IGNORE = shutil.ignore_patterns(".git", "__pycache__", "*.pyc", ".pytest_cache", "build", "*.egg-info",
                                ".mutation")


def check_applies(m: Mutant) -> str | None:
    text = (ROOT / m.file).read_text()
    for old, _ in m.edits:
        n = text.count(old)
        if n != 1:
            return f"{m.id}: snippet occurs {n} times in {m.file}: {old[:60]!r}"
    return None


def _env(copy: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1")
    env.pop("PYTEST_ADDOPTS", None)
    return env


def run_mutant(m: Mutant, base: Path, workdir: Path, fallback: bool, timeout: float) -> dict:
    t0 = time.monotonic()
    copy = Path(tempfile.mkdtemp(prefix=f"{m.id}.", dir=workdir))
    try:
        shutil.copytree(base, copy, dirs_exist_ok=True)
        f = copy / m.file
        text = f.read_text()
        for old, new in m.edits:
            text = text.replace(old, new, 1)
        f.write_text(text)
        env = _env(copy)
        gen = subprocess.run([sys.executable, "-m", "codegen"], cwd=copy, env=env, capture_output=True,
                             text=True, timeout=timeout)
        if gen.returncode != 0:
            last = (gen.stderr.strip().splitlines() or ["?"])[-1]
            return {"id": m.id, "killed": True, "by": f"generation (exit {gen.returncode}): {last[:160]}",
                    "seconds": time.monotonic() - t0}
        base = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-o", "addopts="]
        r = subprocess.run(base + list(m.tests), cwd=copy, env=env, capture_output=True, text=True,
                           timeout=timeout)
        if r.returncode not in (0, 5):
            return {"id": m.id, "killed": True, "by": _first_failure(r.stdout) or f"pytest exit {r.returncode}",
                    "seconds": time.monotonic() - t0}
        if fallback:
            r = subprocess.run(base + ["-m", "not slow", "tests", "sil_tests"], cwd=copy, env=env,
                               capture_output=True, text=True, timeout=4 * timeout)
            if r.returncode not in (0, 5):
                return {"id": m.id, "killed": True,
                        "by": "fast tier: " + (_first_failure(r.stdout) or f"pytest exit {r.returncode}"),
                        "seconds": time.monotonic() - t0}
        return {"id": m.id, "killed": False, "by": None, "seconds": time.monotonic() - t0}
    except subprocess.TimeoutExpired:
        return {"id": m.id, "killed": True, "by": "timeout (counted as killed: the tests hang)",
                "seconds": time.monotonic() - t0}
    finally:
        shutil.rmtree(copy, ignore_errors=True)


def baseline(sel, base: Path, timeout: float) -> str | None:
    """Regenerate and run every mapped test file on the unmutated snapshot: a mutant "killed" by a
    test that fails anyway would be a false kill."""
    env = _env(base)
    gen = subprocess.run([sys.executable, "-m", "codegen"], cwd=base, env=env, capture_output=True, text=True,
                         timeout=timeout)
    if gen.returncode != 0:
        return f"generation exit {gen.returncode}: {gen.stderr.strip()[-300:]}"
    files = sorted({t for m in sel for t in m.tests})
    r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-o", "addopts=",
                        *files], cwd=base, env=env, capture_output=True, text=True, timeout=6 * timeout)
    if r.returncode != 0:
        return _first_failure(r.stdout) or r.stdout[-500:]
    return None


def _first_failure(out: str) -> str | None:
    for line in out.splitlines():
        if line.startswith(("FAILED ", "ERROR ")):
            return line[:200]
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--list", action="store_true", help="list the mutants and check they apply, then exit")
    ap.add_argument("--only", default="", help="comma-separated mutant ids")
    ap.add_argument("--jobs", type=int, default=2, help="mutants run at once (default 2)")
    ap.add_argument("--no-fallback", action="store_true", help="do not rerun survivors on the fast tier")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per pytest run")
    ap.add_argument("--skip-baseline", action="store_true",
                    help="do not first check that the unmutated checkout passes the mapped tests")
    ap.add_argument("--report", default="", help="write the results as JSON to this file")
    args = ap.parse_args(argv)

    bad = [e for e in (check_applies(m) for m in MUTANTS) if e]
    if bad:
        print("\n".join(bad), file=sys.stderr)
        return 2
    ids = [m.id for m in MUTANTS]
    assert len(set(ids)) == len(ids), "duplicate mutant ids"
    sel = MUTANTS
    if args.only:
        want = set(args.only.split(","))
        unknown = want - set(ids)
        if unknown:
            print(f"--only: unknown mutant(s) {', '.join(sorted(unknown))}", file=sys.stderr)
            return 2
        sel = [m for m in MUTANTS if m.id in want]
    if args.list:
        for m in sel:
            print(f"{m.id:34s} {m.file:32s} {'[issue 14] ' if m.named else ''}{m.breaks}")
        print(f"{len(sel)} mutants ({sum(m.named for m in sel)} named in issue 14), all apply exactly once")
        return 0

    workdir = Path(tempfile.mkdtemp(prefix="mutation."))
    t0 = time.monotonic()
    results = []
    try:
        # one snapshot of the checkout for the whole run (later edits to it do not leak in)
        base = workdir / "base"
        shutil.copytree(ROOT, base, ignore=IGNORE)
        if not args.skip_baseline:
            err = baseline(sel, base, args.timeout)
            if err:
                print(f"baseline: the unmutated checkout fails its own mapped tests: {err}", file=sys.stderr)
                return 2
            print(f"baseline: unmutated checkout passes its mapped tests ({time.monotonic() - t0:.0f} s)", flush=True)
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as ex:
            futs = {ex.submit(run_mutant, m, base, workdir, not args.no_fallback, args.timeout): m for m in sel}
            for fut in concurrent.futures.as_completed(futs):
                r = fut.result()
                results.append(r)
                tag = "killed  " if r["killed"] else "SURVIVED"
                print(f"{tag} {r['id']:34s} {r['seconds']:6.1f} s  {r['by'] or ''}", flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    order = {m.id: i for i, m in enumerate(MUTANTS)}
    results.sort(key=lambda r: order[r["id"]])
    killed = sum(r["killed"] for r in results)
    survivors = [r["id"] for r in results if not r["killed"]]
    named = [m.id for m in sel if m.named]
    named_killed = [r["id"] for r in results if r["killed"] and r["id"] in named]
    score = killed / len(results) if results else 0.0
    print(f"\nmutation score: {killed}/{len(results)} killed = {100 * score:.1f} % "
          f"(issue-14 mutants: {len(named_killed)}/{len(named)} killed), {time.monotonic() - t0:.0f} s")
    for s in survivors:
        m = next(x for x in MUTANTS if x.id == s)
        print(f"  survivor {s}: {m.breaks}; {SURVIVOR_REASONS.get(s, 'no reason recorded yet')}")
    if args.report:
        Path(args.report).write_text(json.dumps({"score": score, "killed": killed, "total": len(results),
                                                 "survivors": survivors, "results": results}, indent=1))
    return 0 if score >= 0.95 and len(named_killed) == len(named) else 1


if __name__ == "__main__":
    sys.exit(main())
