#!/usr/bin/env python3
"""Curated mutation testing of regen-suspension-codegen, fanned out on dask.distributed.

Each mutant is one (or a few) exact textual replacements in one file, with what it breaks. The
harness

0. takes one snapshot of the checkout (tracked and untracked, not ignored, files; uncommitted edits
   included) as a tar archive, scattered once to every dask worker, which unpacks it per mutant (so
   workers need no shared folder);
1. baseline: unpacks the snapshot, regenerates ``generated/`` and runs every recorded killing test
   (``scripts/mutation-killers.json``) on the unmutated code: a test that fails anyway would give
   false kills. A mutant killed by a test outside that set has the test re-run on the unmutated
   snapshot at the end; a kill whose test also fails there is not counted;
2. per mutant, on a worker: unpacks the snapshot, applies the mutant, regenerates ``generated/``
   from the mutated code (``python -m codegen``), so that the byte comparison with committed output
   cannot be what kills it (if the generator itself refuses, e.g. because a packaged design no
   longer verifies, the mutant counts as killed "by generation"). Only what is needed: the
   baseline's generation records the package modules the generator imports, and a mutant of a
   module outside that set (energy, road, E2E, the fixed-point plan and model today) keeps the
   snapshot's generated/, which the baseline regenerated from the unmutated code and which is
   therefore what the mutated code generates too (templates are always regenerated). Then it runs,
   each with ``pytest -x`` (stop at the first failing test):

   a. the mutant's recorded killing tests (node ids, from the last run), so the test that killed it
      last time runs first and a kill costs one short pytest run;
   b. if they pass: the test files mapped to the mutant (the killing tests deselected);
   c. if those pass too: the whole fast tier (``-m "not slow" tests sil_tests``), unless
      ``--no-fallback``; only survivors of (a) and (b) get here.

   ``--record-killers`` writes the killing test of each mutant back to the killers file, so the
   next run starts with it. A stale node id (a renamed test) is dropped by the baseline with a
   warning; the mutant then falls back to its mapped files.

It prints one line per mutant, the score, the survivors (with the reason recorded in
``SURVIVOR_REASONS``), the duration and the load average, and writes a JSON report (``--report``).

Fan-out: a dask ``LocalCluster`` of ``--workers`` processes (one thread each) by default, or an
existing cluster with ``--scheduler tcp://host:8786`` (its workers need this project's Python
environment: pytest, gcc/clang, the package's dependencies), or ``--scheduler synchronous`` (in this
process, one mutant at a time), as ``gen-controller campaign`` does (codegen/campaign.py).

Usage::

    python scripts/mutation.py --report mutation.json     # all mutants, 2 workers
    python scripts/mutation.py --list                     # the mutants, and a check that each applies once
    python scripts/mutation.py --only fixed-si-voltage-scale,kaw-halved --workers 1
    python scripts/mutation.py --scheduler tcp://host:8786                # an existing dask cluster
    python scripts/mutation.py --deselect tests/test_x.py::test_broken     # leave out a test failing unmutated
"""

from __future__ import annotations

import argparse
import datetime
import io
import json
import os
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KILLERS = ROOT / "scripts" / "mutation-killers.json"
IND = "tests/test_independent_checks.py"
PYTEST = ["-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-o", "addopts=", "-rfE"]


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
      "sp.C2, sp.D22, corner * np.eye(nc))", "sp.C2, sp.D22, 2 * corner * np.eye(nc))",
      "lumped peak constraint twice as loose (paper mode)",
      ["tests/test_synthesis.py", "tests/test_designs.py", "tests/test_cli_emit.py"]),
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
    # ---- added with the minimum damping, the upper anti-windup and the supply-aware designs ----
    M("damping-refusal-removed", "codegen/synthesis/design.py",
      "    if zeta_req > 0 and zeta < zeta_req * (1 - 1e-3):",
      "    if False and zeta_req > 0 and zeta < zeta_req * (1 - 1e-3):",
      "a controller below design.pole_region.min_damping_ratio is accepted", ["tests/test_synthesis.py"]),
    M("aw-radius-ignored", "codegen/antiwindup.py", "    As = Ad / radius",
      "    As = Ad", "anti-windup gain computed without the pole radius (saturated poles only inside 1)",
      ["tests/test_antiwindup.py"]),
    M("supply-voltage-check-disabled", "codegen/synthesis/supply.py",
      "    if st.rms_V > tg.sigma_max * (1 + rtol):", "    if False:",
      "a controller whose RMS winding voltage exceeds the supply-aware bound is accepted",
      ["tests/test_supply.py"]),
    M("fill-budget-unchecked", "codegen/synthesis/comfort.py",
      '    if e["rms_voltage_predicted_v"] > budget or e["rms_body_acc_wk_predicted"] >= e0["rms_body_acc_wk_predicted"]:',
      '    if e["rms_body_acc_wk_predicted"] >= e0["rms_body_acc_wk_predicted"]:',
      "fill_voltage_budget keeps a redesign whose exact loop exceeds the configured voltage budget",
      ["tests/test_comfort.py"]),
]

# Why a survivor survives, once known (an equivalent mutant, or the test added for it).
# Survivors of the first pass (2026-12-15), each killed since by the test named:
#   stability-unchecked   tests/test_independent_checks.py::test_destabilizing_controller_is_refused_as_unstable
#   rms-uses-weighted     tests/test_independent_checks.py::test_rms_body_acceleration_recomputed_from_the_series
#   sigma-bound-small     tests/test_independent_checks.py::test_integral_range_lets_the_integrator_command_any_voltage
#   e2e-max-delta         tests/test_independent_checks.py::test_e2e_counter_jump_of_exactly_max_delta_is_accepted
#   tree-no-restore       tests/test_independent_checks.py::test_failed_swap_of_a_tree_restores_the_old_tree
# Not counted in the run of 08:14 (2026-12-15), before main's damping test follow-ups: lmi-coupling-dropped,
# whose killing tests (test_synthesis.py::test_rigorous_*envelope*) failed unmutated then; killed since.
SURVIVOR_REASONS: dict[str, str] = {}

# Left out of the snapshot (caches and build output; .git is never listed by git ls-files).
SKIP_PARTS = {"__pycache__", ".pytest_cache", "build", ".mutation"}


def check_applies(m: Mutant, root: Path = ROOT) -> str | None:
    text = (root / m.file).read_text()
    for old, _ in m.edits:
        n = text.count(old)
        if n != 1:
            return f"{m.id}: snippet occurs {n} times in {m.file}: {old[:60]!r}"
    return None


def snapshot(root: Path = ROOT) -> bytes:
    """The checkout's files (tracked and untracked, not ignored) as an uncompressed tar archive."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                         capture_output=True, check=True).stdout.decode()
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for rel in sorted(set(filter(None, out.split("\0")))):
            p = root / rel
            if p.is_file() and not SKIP_PARTS.intersection(Path(rel).parts) and not rel.endswith(".pyc"):
                tar.add(p, arcname=rel, recursive=False)
    return buf.getvalue()


def _unpack(archive: bytes, dest: Path) -> None:
    with tarfile.open(fileobj=io.BytesIO(archive), mode="r") as tar:
        tar.extractall(dest, filter="data")


def _env(copy: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1")
    env.pop("PYTEST_ADDOPTS", None)
    return env


def _failures(out: str) -> list[str]:
    """Node ids of the FAILED/ERROR lines of pytest's short summary (``-rfE``)."""
    ids = []
    for line in out.splitlines():
        m = re.match(r"(FAILED|ERROR) (\S+?)(?: - .*)?$", line)
        if m:
            ids.append(m.group(2))
    return ids


def _pytest(copy: Path, args: list[str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *PYTEST, *args], cwd=copy, env=_env(copy), capture_output=True,
                          text=True, timeout=timeout)


# `python -m codegen` that also writes, at exit, the package files it imported (relative paths)
_PROBE = ("import atexit, json, runpy, sys\n"
          "def _dump():\n"
          "    mods = [m.__file__ for n, m in list(sys.modules.items()) if n.split('.')[0] == 'codegen'\n"
          "            and getattr(m, '__file__', None)]\n"
          "    open(out, 'w').write(json.dumps(mods))\n"
          "atexit.register(_dump)\n"
          "out = sys.argv[1]; sys.argv = ['codegen']\n"
          "runpy.run_module('codegen', run_name='__main__')\n")


def _regenerate(copy: Path, timeout: float, probe: Path | None = None) -> subprocess.CompletedProcess:
    cmd = ["-c", _PROBE, str(probe)] if probe is not None else ["-m", "codegen"]
    return subprocess.run([sys.executable, *cmd], cwd=copy, env=_env(copy), capture_output=True, text=True,
                          timeout=timeout)


def _tar_dir(root: Path) -> bytes:
    """``root`` (the regenerated base) as an uncompressed tar archive, caches left out."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for p in sorted(root.rglob("*")):
            rel = p.relative_to(root)
            if p.is_file() and not SKIP_PARTS.intersection(rel.parts) and p.suffix != ".pyc":
                tar.add(p, arcname=str(rel), recursive=False)
    return buf.getvalue()


def run_mutant(m: dict, archive: bytes, killers: list[str], regenerate: bool, fallback: bool, timeout: float,
               excluded: tuple[str, ...] = ()) -> dict:
    """One mutant on a worker (``m`` is :class:`Mutant` as a dict): unpack, mutate, regenerate, test.

    ``regenerate`` False: the generator does not import the mutated module (the baseline recorded
    what it imports), so the archive's generated/, regenerated from the unmutated code, is already
    what the mutated code generates."""
    t0 = time.monotonic()
    res = {"id": m["id"], "killed": False, "by": None, "stage": None, "killer": None, "regenerated": regenerate,
           "host": os.uname().nodename}
    with tempfile.TemporaryDirectory(prefix=f"mutation.{m['id']}.") as tmp:
        copy = Path(tmp)
        try:
            _unpack(archive, copy)
            f = copy / m["file"]
            text = f.read_text()
            for old, new in m["edits"]:
                if text.count(old) != 1:
                    res.update(by=f"error: snippet does not occur once in {m['file']}", killed=False,
                               stage="apply")
                    return dict(res, seconds=time.monotonic() - t0)
                text = text.replace(old, new, 1)
            f.write_text(text)
            gen = _regenerate(copy, timeout) if regenerate else None
            if gen is not None and gen.returncode != 0:
                last = (gen.stderr.strip().splitlines() or ["?"])[-1].replace(tmp, "<tmp>")
                res.update(killed=True, stage="generation", by=f"generation (exit {gen.returncode}): {last[:160]}")
                return dict(res, seconds=time.monotonic() - t0)
            skip = [a for k in excluded for a in ("--deselect", k)]
            deselect = [a for k in killers for a in ("--deselect", k)] + skip
            stages = [("killer", [*killers, *skip] if killers else []), ("mapped", [*m["tests"], *deselect])]
            if fallback:
                stages.append(("fast tier", ["-m", "not slow", "tests", "sil_tests", *deselect,
                                             *[a for t in m["tests"] for a in ("--deselect", t)]]))
            for stage, args in stages:
                if not args:
                    continue
                r = _pytest(copy, args, timeout if stage != "fast tier" else 4 * timeout)
                if stage == "killer" and r.returncode in (4, 5):
                    continue                  # a node id no longer collected: the mapped files decide
                if r.returncode not in (0, 5):
                    fail = _failures(r.stdout)
                    res.update(killed=True, stage=stage, killer=fail[0] if fail else None,
                               by=(f"{stage}: " if stage == "fast tier" else "") + (
                                   f"FAILED {fail[0]}" if fail else f"pytest exit {r.returncode}"))
                    break
        except subprocess.TimeoutExpired:
            res.update(killed=True, stage="timeout", by="timeout (counted as killed: the tests hang)")
    return dict(res, seconds=time.monotonic() - t0)


def baseline(archive: bytes, killers: dict[str, list[str]], timeout: float, base: Path,
             excluded: tuple[str, ...] = ()) -> tuple[str | None, set]:
    """Unpack the unmutated snapshot into ``base``, regenerate, and run every killing test there.

    Returns (error or None, the node ids that passed). Stale ids (no longer collected) are dropped
    from ``killers`` in place, with a warning."""
    _unpack(archive, base)
    gen = _regenerate(base, timeout, probe=base / ".mutation-generator-imports.json")
    if gen.returncode != 0:
        return f"generation exit {gen.returncode}: {gen.stderr.strip()[-300:]}", set()
    ids = sorted({k for ks in killers.values() for k in ks})
    while ids:
        r = subprocess.run([sys.executable, *PYTEST[:2], "-q", "-p", "no:cacheprovider", "-o", "addopts=",
                            "-rfE", *ids, *[a for k in excluded for a in ("--deselect", k)]], cwd=base,
                           env=_env(base), capture_output=True, text=True, timeout=6 * timeout)
        if r.returncode == 4:
            gone = re.findall(r"ERROR: not found: (\S+)", r.stdout + r.stderr)
            stale = {i for i in ids for g in gone if str(base / i.split("::")[0]) == g.split("::")[0]
                     and i.split("::")[1].split("[")[0] == g.split("::")[-1].split("[")[0]}
            if not stale:
                return f"pytest exit 4: {(r.stdout + r.stderr)[-300:]}", set()
            print(f"baseline: stale killing test id(s) dropped: {', '.join(sorted(stale))}", file=sys.stderr)
            for ks in killers.values():
                ks[:] = [k for k in ks if k not in stale]
            ids = [i for i in ids if i not in stale]
            continue
        if r.returncode != 0:
            return "unmutated checkout fails: " + (", ".join(_failures(r.stdout)) or r.stdout[-500:]), set()
        break
    return None, set(ids)


def confirm(base: Path, ids: set[str], timeout: float) -> set[str]:
    """Those of ``ids`` that fail on the unmutated snapshot (their kills are no evidence)."""
    if not ids:
        return set()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", "-rfE",
                        *sorted(ids)], cwd=base, env=_env(base), capture_output=True, text=True,
                       timeout=6 * timeout)
    return set(_failures(r.stdout)) if r.returncode != 0 else set()


def fan_out(fn, items: list, args: tuple, scheduler: str | None, workers: int, on_result) -> None:
    """``fn(item[0], args[0], *item[1:], *args[1:])`` for every item on dask.distributed; ``on_result``
    gets each result as it ends. ``args[0]`` (the snapshot, bytes) is scattered once to every worker."""
    if scheduler == "synchronous":
        import dask
        for item in items:
            task = dask.delayed(fn, pure=False)(item[0], args[0], *item[1:], *args[1:])
            on_result(dask.compute(task, scheduler="synchronous")[0])
        return
    import logging

    from distributed import Client, LocalCluster, as_completed
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        cluster = None
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise SystemExit(f"--scheduler: {scheduler!r} unreachable within 10 s ({type(exc).__name__}); "
                             "allowed tcp://host:port of a running dask scheduler, or 'synchronous'") from None
    try:
        big = client.scatter(args[0], broadcast=True)
        futs = [client.submit(fn, item[0], big, *item[1:], *args[1:], pure=False, key=f"mutant-{item[0]['id']}")
                for item in items]
        for fut in as_completed(futs):
            on_result(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def load_killers(path: Path = KILLERS) -> dict[str, list[str]]:
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    return {k: list(v) for k, v in data.get("killers", {}).items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--list", action="store_true", help="list the mutants and check they apply, then exit")
    ap.add_argument("--only", default="", help="comma-separated mutant ids")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    ap.add_argument("--scheduler", metavar="ADDRESS", help="tcp://host:8786 of an existing dask scheduler, or "
                    "'synchronous' (in this process); default: a LocalCluster of --workers processes")
    ap.add_argument("--no-fallback", action="store_true", help="do not rerun survivors on the fast tier")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per pytest run (default 600)")
    ap.add_argument("--skip-baseline", action="store_true",
                    help="do not first check that the unmutated checkout passes the killing tests")
    ap.add_argument("--report", default="", help="write the results as JSON to this file")
    ap.add_argument("--deselect", action="append", default=[], metavar="NODEID",
                    help="leave this test out of every run (a test known to fail on the unmutated checkout; "
                    "repeatable; reported in the summary and the JSON report)")
    ap.add_argument("--record-killers", action="store_true",
                    help=f"write each mutant's killing test to {KILLERS.relative_to(ROOT)} (run first next time)")
    args = ap.parse_args(argv)
    if args.workers < 1:
        print(f"--workers: {args.workers}; allowed an integer >= 1", file=sys.stderr)
        return 2

    bad = [e for e in (check_applies(m) for m in MUTANTS) if e]
    if bad:
        print("\n".join(bad), file=sys.stderr)
        return 2
    ids = [m.id for m in MUTANTS]
    assert len(set(ids)) == len(ids), "duplicate mutant ids"
    killers = load_killers()
    unknown = set(killers) - set(ids)
    if unknown:
        print(f"{KILLERS.name}: unknown mutant(s) {', '.join(sorted(unknown))}", file=sys.stderr)
        return 2
    sel = MUTANTS
    if args.only:
        want = set(args.only.split(","))
        unknown = want - set(ids)
        if unknown:
            print(f"--only: unknown mutant(s) {', '.join(sorted(unknown))}; allowed ids from --list", file=sys.stderr)
            return 2
        sel = [m for m in MUTANTS if m.id in want]
    if args.list:
        for m in sel:
            print(f"{m.id:34s} {m.file:32s} {'[issue 14] ' if m.named else ''}{m.breaks}")
        print(f"{len(sel)} mutants ({sum(m.named for m in sel)} named in issue 14), all apply exactly once")
        return 0

    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    load0 = os.getloadavg()
    t0 = time.monotonic()
    archive = snapshot()
    generator_files: set[str] | None = None     # package files the generator imports (None: unknown)
    excluded = tuple(args.deselect)
    killers = {m.id: [k for k in killers.get(m.id, []) if not k.startswith(excluded or ("\0",))] for m in sel}
    results: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="mutation.base.") as tmp:
        base = Path(tmp)
        passed: set[str] = set()
        t_base = 0.0
        if not args.skip_baseline:
            err, passed = baseline(archive, killers, args.timeout, base, excluded)
            t_base = time.monotonic() - t0
            if err:
                print(f"baseline: {err}", file=sys.stderr)
                return 2
            probe = base / ".mutation-generator-imports.json"
            b = base.resolve()
            generator_files = {str(Path(f).resolve().relative_to(b)) for f in json.loads(probe.read_text())
                               if Path(f).resolve().is_relative_to(b)}
            probe.unlink()
            archive = _tar_dir(base)            # with generated/ regenerated from the unmutated code
            print(f"baseline: unmutated snapshot regenerated, its {len(passed)} killing tests pass "
                  f"({t_base:.0f} s)", flush=True)

        def show(r):
            results.append(r)
            tag = "killed  " if r["killed"] else "SURVIVED"
            print(f"{tag} {r['id']:34s} {r['seconds']:6.1f} s  {r['by'] or ''}", flush=True)

        def needs_regeneration(m: Mutant) -> bool:
            # templates and data are read, not imported: always regenerate for them
            return generator_files is None or not m.file.endswith(".py") or m.file in generator_files
        items = [(dict(asdict(m), edits=[list(e) for e in m.edits], tests=list(m.tests)), killers[m.id],
                  needs_regeneration(m)) for m in sel]
        fan_out(run_mutant, items, (archive, not args.no_fallback, args.timeout, excluded), args.scheduler,
                args.workers, show)
        # a kill by a test the baseline did not run counts only if that test passes unmutated
        new = {r["killer"] for r in results if r["killed"] and r["killer"] and r["killer"] not in passed}
        if new and not args.skip_baseline:
            bad = confirm(base, new, args.timeout)
            for r in results:
                if r["killer"] in bad:
                    r.update(killed=False, by=f"not counted: {r['killer']} fails on the unmutated snapshot too")
                    print(f"UNKNOWN  {r['id']:34s} {r['by']}", flush=True)
    seconds = time.monotonic() - t0
    load1 = os.getloadavg()
    order = {m.id: i for i, m in enumerate(MUTANTS)}
    results.sort(key=lambda r: order[r["id"]])
    killed = sum(r["killed"] for r in results)
    survivors = [r["id"] for r in results if not r["killed"]]
    named = [m.id for m in sel if m.named]
    named_killed = [r["id"] for r in results if r["killed"] and r["id"] in named]
    score = killed / len(results) if results else 0.0
    workers = "synchronous" if args.scheduler == "synchronous" else (args.scheduler or f"LocalCluster x {args.workers}")
    regen = sum(bool(r.get("regenerated")) for r in results)
    print(f"\ngenerated/ regenerated from the mutated code for {regen} mutants; for {len(results) - regen} the "
          "generator does not import the mutated module (its output is the unmutated one)")
    print(f"mutation score: {killed}/{len(results)} killed = {100 * score:.1f} % "
          f"(issue-14 mutants: {len(named_killed)}/{len(named)} killed), {seconds:.0f} s "
          f"(baseline {t_base:.0f} s) on {workers}; load average {load0[0]:.2f} at the start, "
          f"{load1[0]:.2f} at the end, {os.cpu_count()} cores")
    if excluded:
        print(f"  left out of every run (--deselect): {', '.join(excluded)}")
    for s in survivors:
        m = next(x for x in MUTANTS if x.id == s)
        print(f"  survivor {s}: {m.breaks}; {SURVIVOR_REASONS.get(s, 'no reason recorded yet')}")
    if args.report:
        Path(args.report).write_text(json.dumps({
            "started_utc": started, "score": score, "killed": killed, "total": len(results),
            "named_killed": len(named_killed), "named_total": len(named),
            "survivors": [{"id": s, "breaks": next(x for x in MUTANTS if x.id == s).breaks,
                           "reason": SURVIVOR_REASONS.get(s, "no reason recorded yet")} for s in survivors],
            "seconds": round(seconds, 1), "baseline_seconds": round(t_base, 1), "fan_out": workers,
            "fallback": not args.no_fallback, "deselected": list(excluded), "regenerated": regen,
            "generator_imports": sorted(generator_files) if generator_files is not None else None, "loadavg_start": load0, "loadavg_end": load1,
            "cores": os.cpu_count(), "results": results}, indent=1) + "\n")
    if args.record_killers:
        rec = load_killers()
        for r in results:
            if r["killed"] and r["killer"]:
                rec[r["id"]] = [r["killer"]]
            elif r["killed"]:
                rec.pop(r["id"], None)          # killed by generation: no test needed first
        KILLERS.write_text(json.dumps({"comment": "killing test of each mutant in its last run (mutation.py "
                                                  "--record-killers); run first, before the mapped files",
                                       "killers": dict(sorted(rec.items(), key=lambda kv: order[kv[0]]))},
                                      indent=1) + "\n")
    return 0 if score >= 0.95 and len(named_killed) == len(named) else 1


if __name__ == "__main__":
    sys.exit(main())
