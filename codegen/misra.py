"""MISRA C:2012 check of generated C with cppcheck's misra addon, and clang-tidy.

- :data:`CATEGORY`: the category (mandatory / required / advisory) of every MISRA C:2012 rule
  (Amendments 1 and 2 included); rule numbers and categories are public, the rule headlines are
  not reproduced here (cppcheck runs without the rule-text file and prints rule numbers only);
- :func:`run_cppcheck` runs ``cppcheck --addon=misra`` on a set of C files in one call and returns
  :class:`Finding` s; :func:`run_clang_tidy` runs clang-tidy with ``clang-analyzer-*`` and
  ``bugprone-*``;
- :data:`DEVIATIONS`: the advisory findings the generated code keeps on purpose, one rationale per
  rule and construct; :func:`deviation_record` finds, from the text of an emission alone (no
  cppcheck at emission time, so the manifest stays byte-deterministic), which deviations apply to
  which file and how many times; :func:`summary` is the ``misra`` section of ``manifest.json`` and
  :func:`deviations_markdown` the ``MISRA_DEVIATIONS.md`` shipped with each emission. The test
  ``sil_tests/test_misra.py`` checks that the live cppcheck findings equal that record.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from .errors import UserError

#: cppcheck release the deviation records were verified with (sil_tests/test_misra.py)
CPPCHECK_VERSION = "2.10"
CHECKS = "cppcheck --addon=misra (MISRA C:2012 incl. Amendments 1-2), C99"
#: bugprone-easily-swappable-parameters is left out: it flags every API taking two physical
#: quantities of the same type (stroke and body velocity, i_ref and i_meas); the order is fixed
#: by the header's parameter names and units, and changing the types would break the API
CLANG_TIDY_CHECKS = "-*,clang-analyzer-*,bugprone-*,-bugprone-easily-swappable-parameters"
#: the CAN C covered by the record: frame code, node logic and the nodes' frame-in/frames-out step
#: (susp_step.c, lock-step and bench link) with the bench-link header; the JSON report writer
#: (susp_report.c, stdio) is Linux-only harness code like the mains
CAN_CHECKED = ("susp_can.c", "susp_can.h", "susp_nodes.c", "susp_nodes.h", "susp_step.c", "susp_step.h",
               "susp_hil.h")
INSTALL_HINT = {"cppcheck": "apt-get install cppcheck", "clang-tidy": "apt-get install clang-tidy"}


def _cat(spec: str) -> dict[str, str]:
    """'M' / 'R' / 'A' per rule from a compact 'section: c c c ...' table."""
    out = {}
    names = {"M": "mandatory", "R": "required", "A": "advisory"}
    for line in spec.strip().splitlines():
        sec, cats = line.split(":")
        for i, c in enumerate(cats.split(), start=1):
            out[f"{sec.strip()}.{i}"] = names[c]
    return out


#: MISRA C:2012 (with Amendments 1 and 2) rule -> category; rule n.i is the i-th letter of row n.
CATEGORY: dict[str, str] = _cat("""
1: R A R R
2: R R A A A A A
3: R R
4: R A
5: R R R R R R R R A
6: R R
7: R R R R
8: R R R R R R A R A R A R A R
9: M R R R R
10: R R R R A R R R
11: R R R A A R R R R
12: A R A A M
13: R R A A R M
14: R R R R
15: A R R A A R R
16: R R R R R R R
17: R R M M A M R A
18: R R R A A R R R
19: M A
20: A R R R A R R R R A R R R R
21: R R R R R R R R R R R A M R R R M M M M R
22: R M R M M M R R R R
""")


def category(rule: str) -> str:
    """'mandatory', 'required' or 'advisory' of a MISRA C:2012 rule number such as '10.4'.

    Raises KeyError for a number that is not a MISRA C:2012 rule."""
    return CATEGORY[rule]


#: the rules cppcheck 2.10's misra addon implements itself (its ``misra_<n>_<i>`` checks)
ADDON_RULES: tuple[str, ...] = tuple("""
1.4 2.2 2.3 2.4 2.5 2.7 3.1 3.2 4.1 4.2 5.1 5.2 5.4 5.5 5.6 5.7 5.8 5.9 6.1 6.2 7.1 7.2 7.3
7.4 8.1 8.2 8.4 8.5 8.6 8.7 8.8 8.9 8.10 8.11 8.12 8.14 9.2 9.3 9.4 9.5 10.1 10.2 10.3 10.4
10.5 10.6 10.7 10.8 11.1 11.2 11.3 11.4 11.5 11.6 11.7 11.8 11.9 12.1 12.2 12.3 12.4 13.1 13.3
13.4 13.5 13.6 14.1 14.2 14.4 15.1 15.2 15.3 15.4 15.5 15.6 15.7 16.1 16.2 16.3 16.4 16.5 16.6
16.7 17.1 17.2 17.3 17.6 17.7 17.8 18.4 18.5 18.7 18.8 19.2 20.1 20.2 20.3 20.4 20.5 20.7 20.8
20.9 20.10 20.11 20.12 20.13 20.14 21.1 21.2 21.3 21.4 21.5 21.6 21.7 21.8 21.9 21.10 21.11
21.12 21.14 21.15 21.16 21.19 21.20 21.21 22.5 22.7 22.8 22.9 22.10
""".split())


def _rule_key(rule: str) -> tuple[int, int]:
    a, b = rule.split(".")
    return int(a), int(b)


#: cppcheck core checks that the misra addon leaves to cppcheck itself (misra.py
#: getCppcheckRules): message id -> MISRA rule
CORE_RULE = {"alwaysFalse": "14.3", "alwaysTrue": "14.3", "duplicateBreak": "2.1",
             "redundantCondition": "2.2", "redundantAssignment": "2.2", "unreadVariable": "2.2",
             "unusedLabel": "2.6", "shadowVariable": "5.3", "shadowArgument": "5.3",
             "shadowFunction": "5.3", "funcArgNamesDifferent": "8.3", "constParameter": "8.13",
             "constPointer": "8.13", "constVariable": "8.13", "constParameterPointer": "8.13",
             "uninitvar": "9.1", "unknownEvaluationOrder": "13.2", "sizeofCalculation": "13.6",
             "missingReturn": "17.4", "argumentSize": "17.5", "pointerOutOfBounds": "18.1",
             "comparePointers": "18.2", "danglingLifetime": "18.6", "overlappingWriteUnion": "19.1",
             "compareValueOutOfTypeRangeError": "14.3", "invalidFunctionArg": "21.13",
             "bufferAccessOutOfBounds": "21.17", "memleak": "22.1", "resourceLeak": "22.1"}


@dataclass(frozen=True, order=True)
class Finding:
    """One finding: file (base name), line, rule ('10.4', or a checker id such as
    'bugprone-narrowing-conversions' for findings without a MISRA rule), category
    ('mandatory'/'required'/'advisory', or 'other' for a non-MISRA finding) and the tool."""

    file: str
    line: int
    rule: str
    category: str
    tool: str
    text: str = ""   # the source line, stripped (what a deviation's construct pattern matches)


def require(tool: str) -> str:
    """Path of cppcheck / clang-tidy, or UserError naming the package to install."""
    path = shutil.which(tool)
    if path is None:
        raise UserError(f"{tool} not found: {INSTALL_HINT[tool]} (bash scripts/setup.sh installs it)")
    return path


def cppcheck_version() -> str:
    out = subprocess.run([require("cppcheck"), "--version"], capture_output=True, text=True).stdout
    return out.strip().split()[-1]


def _line(path: Path, lineno: int) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return lines[lineno - 1].strip() if 0 < lineno <= len(lines) else ""


_TEMPLATE = "{file}\t{line}\t{severity}\t{id}"


def run_cppcheck(paths, include_dirs=(), defines=(), timeout: float = 300) -> list[Finding]:
    """Run cppcheck's misra addon (and its core checks) on C files, all in one call.

    Parameters
    ----------
    paths : C source files (headers are checked through their includes).
    include_dirs : -I folders (default: the folders of the sources).
    defines : -D macros (e.g. ``__ARM_FP`` for a target with an FPU).

    Returns
    -------
    Sorted findings: MISRA rule findings of the addon, and core findings (mapped to their MISRA
    rule where cppcheck checks one for the addon, category 'other' otherwise). Addon
    configuration problems (``misra-config``: an unknown type) are returned as rule
    'misra-config', category 'other', so that a caller sees that the check was incomplete.
    """
    exe = require("cppcheck")
    paths = [Path(p).resolve() for p in paths]
    incs = list(include_dirs) or sorted({str(p.parent) for p in paths})
    with tempfile.TemporaryDirectory(prefix="regen-misra-") as tmp:
        cmd = [exe, "--addon=misra", "--std=c99", "--language=c", "--enable=warning,style,portability",
               "--inline-suppr", "--suppress=missingIncludeSystem", "--suppress=unusedFunction",
               "--suppress=checkersReport", f"--cppcheck-build-dir={tmp}", "-q", f"-j{os.cpu_count() or 1}",
               f"--template={_TEMPLATE}", *[f"-I{d}" for d in incs], *[f"-D{d}" for d in defines],
               *[str(p) for p in paths]]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"cppcheck failed ({p.returncode}): {p.stderr.strip()[:800]}")
    out = []
    for row in p.stderr.splitlines():
        parts = row.split("\t")
        if len(parts) != 4 or not parts[1].isdigit():
            continue
        file, line, severity, ident = parts
        if severity == "information":
            continue
        m = re.fullmatch(r"misra-c2012-(\d+\.\d+)", ident)
        if m:
            rule, cat = m.group(1), CATEGORY.get(m.group(1), "other")
        elif ident in CORE_RULE:
            rule, cat = CORE_RULE[ident], CATEGORY[CORE_RULE[ident]]
        else:
            rule, cat = ident, "other"
        out.append(Finding(Path(file).name, int(line), rule, cat, "cppcheck", _line(Path(file), int(line))))
    return sorted(set(out))


def run_clang_tidy(paths, include_dirs=(), defines=(), extra_flags=(), timeout: float = 300) -> list[Finding]:
    """clang-tidy ``clang-analyzer-*,bugprone-*`` on C files (C99, the folders of the sources as
    include path); returns its warnings as findings of category 'other'."""
    exe = require("clang-tidy")
    paths = [Path(p).resolve() for p in paths]
    incs = list(include_dirs) or sorted({str(p.parent) for p in paths})
    cmd = [exe, f"--checks={CLANG_TIDY_CHECKS}", "--quiet", *[str(p) for p in paths], "--",
           "-std=c99", *[f"-I{d}" for d in incs], *[f"-D{d}" for d in defines], *extra_flags]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    out = []
    for m in re.finditer(r"^(/[^:\n]+):(\d+):\d+: (?:warning|error): .*?\[([\w.,-]+)\]$", p.stdout, re.M):
        path = Path(m.group(1))
        out.append(Finding(path.name, int(m.group(2)), m.group(3), "other", "clang-tidy",
                           _line(path, int(m.group(2)))))
    if p.returncode != 0 and not out:
        raise RuntimeError(f"clang-tidy failed ({p.returncode}): {(p.stdout + p.stderr).strip()[:800]}")
    return sorted(set(out))


# ---- deviation record -------------------------------------------------------------------------

@dataclass(frozen=True)
class Deviation:
    """An advisory finding kept on purpose.

    ident : short name of the deviation (stable; the record's key).
    rule : MISRA C:2012 rule number (advisory rules only).
    files : regular expression on the file name where the deviation applies.
    construct : regular expression matched against the flagged source line (stripped); every line
        of a matching file that matches it is one finding.
    rationale : why the construct is kept (our words, not the rule's).
    only_if_unused : the construct is a ``#define``; it is a finding only in an emission where no
        other line of any file uses the macro (rule 2.5 is about unused macros).
    """

    ident: str
    rule: str
    files: str
    construct: str
    rationale: str
    only_if_unused: bool = False


FIXED_C = r"^regen_s\d+_fx(16|32)\.c$"
FIXED_H = r"^regen_s\d+_fx(16|32)\.h$"
FIXED_SI = r"^regen_s\d+_fx(16|32)_si\.c$"

DEVIATIONS: tuple[Deviation, ...] = (
    # ---- controller (float, double, fixed point) ----
    Deviation(
        "ieee-bits-union", "19.2", r"^regen_s\d+(_upper|_current|_fx(16|32)_si)\.c$",
        r"^(typedef union \{|\w+_real_bits r;|\w+_double_bits b;)$",
        "The NaN/Inf and range checks read the IEEE-754 bits of a float/double through a union "
        "(reported at the union type and at the local object): the C99 way to look at an "
        "object's representation without the pointer casts that rules 11.3/11.5 forbid, and "
        "unlike a floating comparison the integer test is not removed under -ffast-math. The "
        "floating member is written and only the unsigned member read, inside one helper; no "
        "union value leaves it."),
    Deviation(
        "fx-shift-check", "2.3", FIXED_C, r"_arith_shift_check\[",
        "A never-used typedef is the C99 form of a static assertion: its array size is negative, "
        "so the file does not compile, on a compiler whose >> of a negative value is not "
        "arithmetic (the rounding shifts of the fixed-point arithmetic rely on it)."),
    Deviation(
        "fx-guard-return", "15.5", FIXED_C, r"^return 0;$",
        "The fixed-point step functions return the safe output 0 at once when an input is "
        "outside its plausibility range, before any state is read or written; the guard stays "
        "next to its test and the rest of the function is the straight-line arithmetic the "
        "bit-true model mirrors operation by operation."),
    Deviation(
        "fx-ref-clamp", "17.8", FIXED_C, r"^i_ref = -?REGEN_S\d+_FX(16|32)_I_MAX;$",
        "The current step limits its i_ref parameter in place (defence in depth behind the upper "
        "layer's limit); the parameter is a value copy, the caller's variable is untouched, and "
        "the bit-true model performs the same clamp on the same name."),
    Deviation(
        "fx-api-linkage", "8.7", FIXED_C,
        r"^(void|int(16|32)_t) regen_s\d+_fx(16|32)_(upper_step|upper_applied|current_step|ctrl_reset)\(",
        "The upper and current-loop steps (with the upper layer's applied-current report) and the "
        "reset are the integrator's API (declared in the "
        "header, called by the application, which is not part of the emission); external "
        "linkage is what lets the layers run on separate tasks or processors."),
    Deviation(
        "fx-interface-macros", "2.5", FIXED_H,
        r"^#define REGEN_S\d+_FX(16|32)_(STROKE_FRAC|BODY_VELOCITY_FRAC|I_REF_FRAC|I_MEAS_FRAC|"
        r"VOLTAGE_FRAC|U_MAX) ",
        "The Q-format exponents and the supply limit are part of the header's interface: the "
        "integrator's code scales sensor values with them (the generated SI conversions use the "
        "same numbers as literals)."),
    Deviation(
        "fx-nstates-macro", "2.5", FIXED_H, r"^#define REGEN_S\d+_FX(16|32)_UPPER_NSTATES ",
        "The number of upper-controller states is part of the header's interface. Where some "
        "states live in wide (int32) blocks they are stored in separate arrays, so the step "
        "itself does not use the macro.", only_if_unused=True),
    # ---- Cortex-M startup and semihosting (test harness shipped with a target emission) ----
    Deviation(
        "linker-symbols", "8.11", r"^startup\.c$", r"^extern uint32_t regen_",
        "The section boundaries are symbols defined by the linker script; they have no C size, "
        "so they are declared as arrays of unknown size (only their addresses are used)."),
    Deviation(
        "linker-symbol-addresses", "11.4", r"^startup\.c$",
        r"(\(uintptr_t\)regen_(stack_top|data_end|bss_end)|^\*\(volatile uint32_t \*\)0xE000ED88u)",
        "The reset handler converts the linker's section symbols to addresses (vector table, "
        "section sizes) and writes the FPU access register CPACR at its architectural address "
        "0xE000ED88: conversions between pointers and integers are inherent to start-up code."),
    Deviation(
        "semihost-arguments", "11.4", r"^semihost\.c$", r"^(open_args\[0\]|write_args\[1\]) = \(uintptr_t\)",
        "The ARM semihosting interface takes its arguments as a block of machine words, "
        "pointers included; the harness passes the console name and the buffer as addresses."),
    # ---- CAN frame code (susp_can.c/.h, susp_nodes.c/.h, susp_step.c/.h, susp_hil.h) ----
    Deviation(
        "can-guard-return", "15.5", r"^susp_can\.c$", r"^return (-1|SUSP_CAN_RX_[A-Z_]+|rlo|rhi);",
        "The pack/unpack/check functions return an error code at the first failed check (null "
        "pointer, DLC, CRC, counter, reserved bits, range) before the output is written, in the "
        "order AUTOSAR E2E profile 1 specifies; the saturating encoder returns the limit it hit."),
    Deviation(
        "can-signal-api", "8.7", r"^susp_can\.c$", r"^(int32_t|double) susp_can_\w+_(encode|decode)\(",
        "The per-signal encode/decode functions are the frame API generated from the DBC for any "
        "node (the two example nodes use the packed-frame functions only)."),
    Deviation(
        "can-dbc-macros", "2.5", r"^susp_(can|nodes)\.h$",
        r"^#define (SUSP_CAN_\w+_(MIN|MAX|FACTOR) \(|SUSP_CAN_CYCLE_US |SUSP_DRIVE_FAULT_CMD_TIMEOUT )",
        "The physical ranges, scale factors and cycle time of each signal, and the status bit "
        "of a command timeout, are the DBC's facts published for the integrator's code; the "
        "generated code itself uses them as literals or through the frame fields."),
)


def deviation_record(files: dict[str, bytes]) -> list[dict]:
    """The deviations that apply to the C files of an emission (from their text alone).

    Returns
    -------
    [{id, rule, category, rationale, files: {name: number of flagged lines}}] for every
    deviation with at least one match, in the order of :data:`DEVIATIONS`.
    """
    rec = []
    for d in DEVIATIONS:
        counts = {}
        for name in sorted(files):
            if "/" in name or not name.endswith((".c", ".h")) or not re.search(d.files, name):
                continue
            n = sum(1 for ln in files[name].decode(errors="replace").splitlines()
                    if re.search(d.construct, ln.strip())
                    and not (d.only_if_unused and _macro_used(ln.split()[1], files)))
            if n:
                counts[name] = n
        if counts:
            rec.append({"id": d.ident, "rule": d.rule, "category": CATEGORY[d.rule],
                        "rationale": d.rationale, "files": counts})
    return rec


def _macro_used(macro: str, files: dict[str, bytes]) -> bool:
    """Whether a line other than the macro's own ``#define`` names it in any C file."""
    pat = re.compile(rf"\b{re.escape(macro)}\b")
    for name, data in files.items():
        if "/" in name or not name.endswith((".c", ".h")):
            continue
        for ln in data.decode(errors="replace").splitlines():
            if pat.search(ln) and not ln.strip().startswith(f"#define {macro}"):
                return True
    return False


def match_deviation(f: Finding) -> Deviation | None:
    """The deviation that covers a finding, if any."""
    for d in DEVIATIONS:
        if d.rule == f.rule and re.search(d.files, f.file) and re.search(d.construct, f.text):
            return d
    return None


def live_record(findings) -> dict[tuple[str, str], int]:
    """{(deviation id, file): count} of live findings covered by a deviation."""
    c: Counter = Counter()
    for f in findings:
        d = match_deviation(f)
        if d is not None:
            c[(d.ident, f.file)] += 1
    return dict(c)


def static_record(record: list[dict]) -> dict[tuple[str, str], int]:
    """{(deviation id, file): count} of a :func:`deviation_record`."""
    return {(r["id"], name): n for r in record for name, n in r["files"].items()}


def summary(files: dict[str, bytes]) -> dict:
    """The ``misra`` section of an emission's manifest: how it was checked, the count of findings
    by category (the mandatory and required counts are zero by construction: the CI test fails
    otherwise) and the deviation record. Static: needs no cppcheck."""
    rec = deviation_record(files)
    checked = sorted(n for n in files if n.endswith(".c") and "/" not in n)
    return {
        "standard": "MISRA C:2012 (Amendments 1 and 2)",
        "checked_with": f"cppcheck {CPPCHECK_VERSION} misra addon; clang-tidy {CLANG_TIDY_CHECKS}",
        "checked_files": checked,
        "rules_checked": {
            "addon": list(ADDON_RULES),
            "cppcheck_core": sorted(set(CORE_RULE.values()), key=_rule_key),
            "by_category": {c: sum(1 for r in set(ADDON_RULES) | set(CORE_RULE.values())
                                   if CATEGORY[r] == c) for c in ("mandatory", "required", "advisory")},
        },
        "findings": {"mandatory": 0, "required": 0,
                     "advisory": sum(sum(r["files"].values()) for r in rec)},
        "deviations": rec,
        "record": "MISRA_DEVIATIONS.md",
    }


def deviations_markdown(files: dict[str, bytes], title: str) -> str:
    """``MISRA_DEVIATIONS.md``: the deviation record of an emission, for an assessor."""
    s = summary(files)
    lines = [f"# MISRA C:2012 deviation record: {title}", "",
             f"Checked with {s['checked_with']} (sil_tests/test_misra.py runs both on every "
             "precision and target; it fails if a finding is not listed here or an entry is stale).",
             "", "Files checked: " + ", ".join(f"`{n}`" for n in s["checked_files"]) + ".", "",
             f"Findings: mandatory {s['findings']['mandatory']}, required {s['findings']['required']}, "
             f"advisory {s['findings']['advisory']} (all listed below). clang-tidy: none.", ""]
    if "susp_can.c" in s["checked_files"]:
        lines += ["The Linux-only programs (`susp_ecu_main.c`, `susp_drive_main.c`, `can_socket.c`: "
                  "SocketCAN, stdio, signal handling) and the nodes' JSON report writer "
                  "(`susp_report.c`, snprintf) are test and demonstration harness code, not part of "
                  "an ECU: they use the standard library against rules 21.x and are not claimed "
                  "MISRA compliant (cppcheck also reports rules 17.7, 10.x and 15.7 there). The "
                  "portable frame-in/frames-out step of the nodes (`susp_step.c`, lock-step and "
                  "bench link) is checked with the frame code and node logic.", ""]
    if not s["deviations"]:
        lines += ["No deviations.", ""]
    for r in s["deviations"]:
        where = ", ".join(f"`{n}` ({k}x)" for n, k in r["files"].items())
        lines += [f"## Rule {r['rule']} ({r['category']}): {r['id']}", "", f"Where: {where}.", "",
                  r["rationale"], ""]
    return "\n".join(lines).rstrip() + "\n"
