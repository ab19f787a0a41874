"""MISRA C:2012 (cppcheck's misra addon, run live) and clang-tidy on the generated C.

Checked: the controller C of S1-S3 in float, double, fixed16 and fixed32 for the host, the
Cortex-M4F and the Cortex-M0 (with the startup and semihosting C a target emission ships), and the
CAN frame code, node logic and the nodes' frame steps (susp_can.c, susp_nodes.c, susp_step.c and
their headers; the stdio report writer susp_report.c and the SocketCAN mains are Linux-only harness
code, not checked). Each must have no mandatory or required
finding and no clang-tidy (clang-analyzer-*, bugprone-*) warning; every advisory finding must be
one of the deviation record's entries (codegen.misra.DEVIATIONS, rendered into each emission's
MISRA_DEVIATIONS.md and manifest ``misra``), and the record must list exactly the findings
cppcheck makes (per deviation and file, with their counts: no stale entries).

cppcheck is run once per distinct emission over all its .c files (the addon's cross-unit rules
such as 8.7 and 2.5 need the whole emission; a single call over several emissions would see
their identically named symbols as clashes). Files that differ between targets only in the
header line naming the target are checked once.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from codegen import emit, misra
from codegen import params as P
from codegen.fixedpoint import render_fixed
from codegen.fixedpoint.plan import plan_fixed
from codegen.targets import data_text

ROOT = Path(__file__).resolve().parents[1]
SCHEMES = ("S1", "S2", "S3")
TARGETS = ("host", "cortex-m4f", "cortex-m0")
TARGET_FILES = ("startup.c", "semihost.c", "semihost.h")


def _need(tool: str) -> None:
    if shutil.which(tool) is None:
        pytest.fail(f"{tool} is not installed: {misra.INSTALL_HINT[tool]} (bash scripts/setup.sh)")


def _c_files(files: dict) -> dict[str, bytes]:
    return {n: d for n, d in files.items() if n.endswith((".c", ".h")) and "/" not in n}


def _key(files: dict[str, bytes]) -> str:
    """Content key without the header line that only names the precision/target."""
    h = hashlib.sha256()
    for n in sorted(files):
        h.update(n.encode() + b"\0" + re.sub(rb"(?m)^ \* Precision : .*$", b"", files[n]) + b"\0")
    return h.hexdigest()


@pytest.fixture(scope="module")
def emissions() -> dict[str, dict]:
    """{label: C files}: for every precision and target the C of S1, S2 and S3 together (their
    symbols carry the scheme, so they link into one program and are checked as one), groups
    that differ only in the header line naming the target dropped; and the Cortex-M support C.

    A second group ("undamped_", S2 and S3 designed with the disk alone, no minimum damping) keeps
    the code paths the packaged designs no longer take in the check: S2's 22 s mode needs int32/int64
    blocks in fixed16, S3's two adjacent real poles are paired on the host
    (docs/design-notes.md#min-damping)."""
    prm = P.load(None)
    undamped = P.override(prm, "design.pole_region", min_damping_ratio=0.0)
    groups: dict[tuple[str, str, str], dict] = {}
    for variant, vprm, schemes in (("", prm, SCHEMES), ("undamped_", undamped, ("S2", "S3"))):
        for s in schemes:
            dd = emit._as_emitted(emit.discrete_design(vprm, s, mode="paper"))
            plans = {p: plan_fixed(dd, p) for p in ("fixed16", "fixed32")}
            for p in emit.PRECISIONS:
                for t in TARGETS:
                    if p in plans:   # the closed-loop deviation figure is not part of the C
                        files = render_fixed(dd, p, t, plan=plans[p], deviation=False)
                    else:
                        files = emit.render_float(dd, p, t)
                    groups.setdefault((variant, p, t), {}).update(_c_files(files))
    out: dict[str, dict] = {}
    seen: set[str] = set()
    for (variant, p, t), files in groups.items():
        k = _key(files)
        if k not in seen:
            seen.add(k)
            out[f"{variant}{p}_{t}"] = files
    out["cortex-m-support"] = {n: data_text(n).encode() for n in TARGET_FILES}
    return out


@pytest.fixture(scope="module")
def can_files() -> dict[str, bytes]:
    from codegen.canbus import dbc, nodes
    prm = P.load(None)
    em = emit.build(prm, "S1", mode="paper", precision="float")
    files = nodes.node_sources(dbc.network(prm), em)
    keep = set(misra.CAN_CHECKED)
    keep |= {n for n in files if n.startswith(em.prefix + "_") and n.endswith(".h")}
    return {n: files[n] for n in sorted(keep)}


def _write(root: Path, files: dict[str, bytes]) -> list[Path]:
    root.mkdir(parents=True, exist_ok=True)
    for n, d in files.items():
        (root / n).write_bytes(d)
    return [root / n for n in sorted(files) if n.endswith(".c")]


@pytest.fixture(scope="module")
def findings(emissions, can_files, tmp_path_factory) -> dict[str, list]:
    """{label: cppcheck findings} of every distinct emission and of the CAN frame/node C."""
    _need("cppcheck")
    base = tmp_path_factory.mktemp("misra")
    jobs = {label: _write(base / label, files) for label, files in emissions.items()}
    jobs["can"] = _write(base / "can", can_files)
    with ThreadPoolExecutor(max_workers=2) as pool:
        futs = {label: pool.submit(misra.run_cppcheck, paths) for label, paths in jobs.items()}
        return {label: f.result() for label, f in futs.items()}


def test_cppcheck_is_the_version_the_record_was_made_with():
    _need("cppcheck")
    assert misra.cppcheck_version() == misra.CPPCHECK_VERSION, (
        f"cppcheck {misra.cppcheck_version()} installed, the deviation record was verified with "
        f"{misra.CPPCHECK_VERSION}: rerun this test and update codegen/misra.py")


def test_the_rule_list_of_the_summary_is_the_installed_addons():
    """manifest ``misra.rules_checked.addon`` (static) = the misra_<n>_<i> checks of the addon."""
    _need("cppcheck")
    import glob
    found = sorted(glob.glob("/usr/lib/*/cppcheck/addons/misra.py") + glob.glob("/usr/share/cppcheck/addons/misra.py")
                   + glob.glob("/usr/lib/cppcheck/addons/misra.py"))
    assert found, "cppcheck's misra addon (misra.py) not found: apt-get install cppcheck"
    rules = set(re.findall(r"^\s*def misra_(\d+)_(\d+)\(", Path(found[0]).read_text(), re.M))
    assert {f"{a}.{b}" for a, b in rules} == set(misra.ADDON_RULES)
    assert all(r in misra.CATEGORY for r in misra.ADDON_RULES)


def test_every_generated_controller_file_is_covered(emissions):
    """All precisions, every target's distinct C, and the target support files are checked."""
    labels = set(emissions)
    for p in emit.PRECISIONS:
        files = emissions[f"{p}_host"]
        for s in SCHEMES:
            assert any(n.startswith(f"regen_{s.lower()}") and n.endswith(".c") for n in files), (p, s)
    assert set(emissions["cortex-m-support"]) == set(TARGET_FILES)
    # float C differs by target (fmaf on the M4F, paired real poles on the host): three variants
    # where a design has adjacent real poles (undamped S3), two for the packaged designs
    assert {lab for lab in labels if lab.startswith("undamped_float_")} == {f"undamped_float_{t}" for t in TARGETS}
    assert {lab for lab in labels if lab.startswith("float_")} == {"float_host", "float_cortex-m4f"}


def test_no_mandatory_or_required_finding(findings):
    bad = {label: [(f.file, f.line, f.rule, f.category) for f in fs if f.category != "advisory"]
           for label, fs in findings.items()}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, f"MISRA mandatory/required (or cppcheck core) findings: {bad}"


def test_every_advisory_finding_is_in_the_deviation_record_and_no_entry_is_stale(findings, emissions, can_files):
    for label, fs in findings.items():
        files = can_files if label == "can" else emissions[label]
        uncovered = [(f.file, f.line, f.rule, f.text) for f in fs
                     if f.category == "advisory" and misra.match_deviation(f) is None]
        assert not uncovered, f"{label}: advisory findings without a deviation: {uncovered}"
        live = misra.live_record(fs)
        static = misra.static_record(misra.deviation_record(files))
        assert live == static, f"{label}: cppcheck {live} != deviation record {static}"
    used = {ident for fs in findings.values() for ident, _ in misra.live_record(fs)}
    assert used == {d.ident for d in misra.DEVIATIONS}, "deviations that no generated file needs"


def test_deviations_are_advisory_and_categories_are_complete():
    assert all(misra.CATEGORY[d.rule] == "advisory" for d in misra.DEVIATIONS)
    # MISRA C:2012: 143 rules, Amendment 1 adds 14, Amendment 2 one (21.21): 158; the mandatory
    # ones (10 in 2012, 6 more in Amendment 1), listed independently of the module's table
    assert len(misra.CATEGORY) == 158
    assert sorted((r for r, c in misra.CATEGORY.items() if c == "mandatory"),
                  key=lambda r: tuple(map(int, r.split(".")))) == [
        "9.1", "12.5", "13.6", "17.3", "17.4", "17.6", "19.1", "21.13", "21.17", "21.18", "21.19",
        "21.20", "22.2", "22.4", "22.5", "22.6"]
    assert misra.category("10.4") == "required" and misra.category("19.2") == "advisory"
    assert misra.category("9.1") == "mandatory"


def test_can_sources_ship_their_record(can_files):
    from codegen.canbus import dbc, nodes
    prm = P.load(None)
    text = nodes.node_sources(dbc.network(prm), emit.build(prm, "S1"))["MISRA_DEVIATIONS.md"].decode()
    rec = misra.deviation_record(can_files)
    assert rec and all(f"Rule {r['rule']} ({r['category']}): {r['id']}" in text for r in rec)
    assert "mandatory 0, required 0" in text


def test_every_portable_can_file_is_covered(can_files):
    """Every C file that goes onto an ECU (nodes.PORTABLE, the frame steps susp_step.c included)
    and the headers they include from the emission are checked; the stdio report writer is not
    portable code and stays out of susp_step.c."""
    from codegen.canbus import dbc, nodes
    for name in nodes.PORTABLE:
        assert name in can_files, f"{name} (portable CAN C) is not MISRA-checked"
        for inc in re.findall(r'^#include "([^"]+)"', can_files[name].decode(), re.M):
            assert inc in can_files, f"{inc} (included by {name}) is not MISRA-checked"
    step = can_files["susp_step.c"].decode()
    assert "<stdio.h>" not in step and "printf" not in step
    assert nodes.REPORT not in misra.CAN_CHECKED
    prm = P.load(None)
    text = nodes.node_sources(dbc.network(prm), emit.build(prm, "S1"))["MISRA_DEVIATIONS.md"].decode()
    assert "`susp_step.c`" in text.split("Files checked:")[1].split("\n")[0]
    assert "not covered" not in text.lower()


@pytest.mark.slow
def test_clang_tidy_clean(emissions, can_files, tmp_path):
    _need("clang-tidy")
    arm = ("--target=arm-none-eabi", "-mcpu=cortex-m4", "-mthumb", "-ffreestanding")
    jobs = []
    for label, files in list(emissions.items()) + [("can", can_files)]:
        paths = _write(tmp_path / label, files)
        if label == "cortex-m-support":   # ARM code (inline assembly), with and without the FPU
            jobs += [(paths, arm), (paths, arm + ("-D__ARM_FP=4",))]
        else:
            jobs.append((paths, ()))
    with ThreadPoolExecutor(max_workers=2) as pool:
        out = [f for fs in pool.map(lambda j: misra.run_clang_tidy(j[0], extra_flags=j[1]), jobs) for f in fs]
    assert not out, [(f.file, f.line, f.rule) for f in out]


def test_generated_manifest_carries_the_record(findings):
    """generated/S1 (committed): its manifest ``misra`` section and MISRA_DEVIATIONS.md are what
    the record makes of its files, and cppcheck on the committed files agrees."""
    d = ROOT / "generated" / "S1"
    man = json.loads((d / "manifest.json").read_text())
    files = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}
    m = man["misra"]
    assert m["findings"]["mandatory"] == 0 and m["findings"]["required"] == 0
    assert m["checked_files"] == sorted(n for n in files if n.endswith(".c"))
    live = misra.run_cppcheck([d / n for n in m["checked_files"]])
    assert [f for f in live if f.category != "advisory"] == []
    assert misra.live_record(live) == misra.static_record(m["deviations"])
    assert m["findings"]["advisory"] == len(live)
    assert "MISRA_DEVIATIONS.md" in man["files"]
    text = files["MISRA_DEVIATIONS.md"].decode()
    for r in m["deviations"]:
        assert f"Rule {r['rule']} ({r['category']}): {r['id']}" in text
