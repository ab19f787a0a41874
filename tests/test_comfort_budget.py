"""The default comfort controller on the Cortex-M0 (issue 10, item 6; docs/design-notes.md#m0-budget):
both loops in fixed16 and fixed32 within the budgets of today's benches (text <= 2 KiB, state
<= 128 B), measured independently of the emitter's own report (arm-none-eabi-gcc with the flags of
the emitted Makefile, arm-none-eabi-size, a sizeof probe), the upper step within the M0
instruction budgets (slow); the controller order that ``synth --mode comfort --json`` reports is
the one emitted; the C is warning-free under the strict flags (gcc, clang); and the integer C computes
exactly what the bit-true Python model computes, on the host and on the emulated M0 (the comfort
controller exercises forms the paper-mode S1 does not: two row shifts, and the 32-bit
``upper_applied`` with e_meas_mul = 2^m < 2^sa). Missing toolchain: the tests FAIL naming what to
install."""

from __future__ import annotations

import functools
import json
import re
import subprocess

import numpy as np
import pytest

from codegen import fixedpoint as fp
from codegen import params as P
from codegen.cli import main
from codegen.fixedpoint.render import _row_kinds
from codegen.targets import build, pil

PRECISIONS = ("fixed16", "fixed32")
# the budgets of bench/codegen_targets.py (issue 5): both loops on the M0 in fixed point
TEXT_BUDGET_B = 2048
STATE_BUDGET_B = 128
ARM_TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm")


def _require(*tools: str) -> None:
    """Fail (never skip) naming what to install (codegen.targets.build.require's hint: the apt
    packages gcc-arm-none-eabi, qemu-system-arm, ...)."""
    for t in tools:
        try:
            build.require(t)
        except build.ToolMissing as exc:
            pytest.fail(str(exc), pytrace=False)


@pytest.fixture(scope="module")
def emitted(tmp_path_factory):
    """{precision: output folder} of ``emit --scheme S1 --mode comfort --target cortex-m0``."""
    out = {}
    for precision in PRECISIONS:
        d = tmp_path_factory.mktemp(f"comfort-{precision}")
        assert main(["emit", "--scheme", "S1", "--mode", "comfort", "--precision", precision,
                     "--target", "cortex-m0", "--out", str(d)]) == 0
        out[precision] = d
    return out


@functools.lru_cache(maxsize=None)
def _dd():
    from codegen.emit import discrete_design
    return discrete_design(P.load(None), "S1", mode="comfort")


@functools.lru_cache(maxsize=None)
def _plan(precision: str):
    return fp.plan_fixed(_dd(), precision)


def _cflags(folder) -> list[str]:
    """CFLAGS of the emitted Makefile.cortex-m0 (the emission's own compiler flags)."""
    m = re.search(r"^CFLAGS = (.*)$", (folder / "Makefile.cortex-m0").read_text(), re.M)
    assert m, "no CFLAGS in Makefile.cortex-m0"
    flags = m.group(1).split()
    assert "-mcpu=cortex-m0" in flags and "-Werror" in flags, flags
    return flags


def _compile(folder, src: str) -> str:
    obj = folder / (src[:-2] + ".o")
    r = subprocess.run(["arm-none-eabi-gcc", *_cflags(folder), "-c", "-o", str(obj), src], cwd=folder,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
    return str(obj)


def _nstates(folder, prefix: str) -> int:
    m = re.search(rf"^#define {prefix.upper()}_UPPER_NSTATES (\d+)u", (folder / f"{prefix}.h").read_text(), re.M)
    assert m
    return int(m.group(1))


@pytest.mark.parametrize("precision", PRECISIONS)
def test_comfort_controller_fits_the_m0_budget(emitted, precision):
    _require(*ARM_TOOLS)
    folder = emitted[precision]
    prefix = fp.prefix_for(precision, "S1")
    obj = _compile(folder, f"{prefix}.c")
    out = subprocess.run(["arm-none-eabi-size", "-B", obj], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(v) for v in out.splitlines()[1].split()[:3])
    assert data == 0 and bss == 0, out           # no global mutable state
    assert text <= TEXT_BUDGET_B, f"{precision}: {text} B of text on the Cortex-M0 (budget {TEXT_BUDGET_B} B)"
    # the emitter's own report (cortex-m0_build.json, what the manifest records) says the same
    report = json.loads((folder / "cortex-m0_build.json").read_text())
    assert report["measured"] and report["sizes_total"]["text"] == text
    # state: sizeof both instances, as the cross compiler lays them out
    (folder / "probe.c").write_text(
        f'#include "{prefix}.h"\n'
        f"const char state_probe[sizeof({prefix}_upper_instance) + sizeof({prefix}_current_instance)] = {{0}};\n")
    nm = subprocess.run(["arm-none-eabi-nm", "-S", _compile(folder, "probe.c")], capture_output=True,
                        text=True, check=True).stdout
    m = re.search(r"^[0-9a-f]+ ([0-9a-f]+) \w state_probe$", nm, re.M)
    assert m, nm
    state = int(m.group(1), 16)
    # upper: nk states of the word (or int32 for wide blocks), residues, status, faults (unsigned
    # int, 4 B on the M0), i_ref; current: sigma (int32), status, faults -- at least that much, so
    # the probe measured the real structs
    word = 2 if precision == "fixed16" else 4
    assert 5 * 4 + word * (_nstates(folder, prefix) + 1) <= state <= STATE_BUDGET_B, state


def test_synth_reports_the_emitted_controller_order(emitted, capsys):
    assert main(["synth", "--scheme", "S1", "--mode", "comfort", "--json"]) == 0
    order = json.loads(capsys.readouterr().out)["controller_order"]
    before, after = int(order["before"]), int(order["after"])
    assert before >= after >= 1
    for precision in PRECISIONS:
        folder = emitted[precision]
        prefix = fp.prefix_for(precision, "S1")
        assert _nstates(folder, prefix) == after, precision
        # the emitted plan has one state row per state of the reduced controller
        plan = json.loads((folder / f"{prefix}_plan.json").read_text())
        assert sum(1 for r in plan["upper_rows"] if re.fullmatch(r"x\d+", r["dst"])) == after


@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_comfort_c_is_warning_free_under_the_strict_flags(emitted, cc, tmp_path):
    """The comfort emission (both word lengths, with the M0's split product forced on and off, at
    -O0/-O2/-Os) compiles without any diagnostic under codegen.cflags.STRICT."""
    from codegen.cflags import STRICT
    _require(cc)
    for precision in PRECISIONS:
        src = emitted[precision] / f"{fp.prefix_for(precision, 'S1')}.c"
        for opt in ("-O0", "-O2", "-Os"):
            for defs in ((), ("-DREGEN_FX_SPLIT_MUL",)):
                r = subprocess.run([cc, *STRICT, opt, *defs, "-c", "-o", str(tmp_path / "x.o"), str(src)],
                                   capture_output=True, text=True, timeout=120)
                assert r.returncode == 0 and not (r.stdout + r.stderr).strip(), (precision, cc, opt, defs, r.stderr)


def _pil_files(folder, precision: str):
    """The emitted C with the PIL program over the comfort controller's PIL sequence (bump,
    class-C road, extreme section), and the model's inputs."""
    p = _plan(precision)
    prefix = fp.prefix_for(precision, "S1")
    ins = pil.fixed_inputs(p, pil.reference_sequence(_dd()), n_extreme=400)
    f = {n: (folder / n).read_bytes() for n in (f"{prefix}.c", f"{prefix}.h")}
    # the plan rebuilt here is the one emitted: it renders the same C byte for byte
    assert fp.render_fixed(_dd(), precision, plan=p, deviation=False)[f"{prefix}.c"] == f[f"{prefix}.c"]
    f.update({"pil.c": pil.pil_program(), "pil_config.h": pil.pil_config_fixed(prefix, p.word),
              "pil_data.h": pil.pil_data_h(ins, f"int{p.word}_t", bits=p.word)})
    return f, [f"{prefix}.c", "pil.c"], ins


@pytest.mark.parametrize("precision", PRECISIONS)
def test_comfort_c_equals_the_model_on_host_and_m0(emitted, precision, tmp_path):
    _require("gcc", "qemu-system-arm", *ARM_TOOLS)
    f, srcs, ins = _pil_files(emitted[precision], precision)
    p = _plan(precision)
    model = pil.model_output(p, ins)
    exe = build.host_compile(f, srcs, tmp_path / "host", exe="pil_host", flags=("-DPIL_HOST",))
    host = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert host.returncode == 0, host.stderr
    assert host.stdout == model
    img = build.cross_build("cortex-m0", f, srcs, tmp_path / "m0")
    rc, out = build.run_qemu("cortex-m0", img.elf, timeout=120)
    assert rc == 0 and out == model
    # the sequence drives the saturation paths: i_ref limited (then the anti-windup runs), U limited
    # (then upper_applied runs), inputs beyond their ranges
    st = np.array([[int(v) for v in ln.split()[1::2]] for ln in model.splitlines()])
    assert np.any(st[:, 0] & fp.STATUS_SATURATED) and np.any(st[:, 0] & fp.STATUS_RANGE)
    assert np.any(st[:, 1:] & fp.STATUS_SATURATED)


def test_comfort_fixed32_upper_applied_32_bit_form_equals_the_model(emitted, tmp_path):
    """upper_applied of the comfort fixed32 controller in its 32-bit form with e_meas_mul = 2^m,
    m < sa (codegen.fixedpoint.render._applied_narrow) against the model's int64 expression, for
    every report value at and around the clamps (+-aw_i_max_meas_q, +-i_meas_lim_q, 0) after
    states and last i_ref from random steps, saturated ones included."""
    import ctypes
    _require("gcc")
    p = _plan("fixed32")
    kinds = _row_kinds(p)
    # the case this test is for (otherwise it tests the 64-bit form, covered elsewhere)
    assert kinds["applied_narrow"] and kinds["applied_m"] < p.aw_applied_shift
    prefix = fp.prefix_for("fixed32", "S1")
    f = {n: (emitted["fixed32"] / n).read_bytes() for n in (f"{prefix}.c", f"{prefix}.h")}
    f["sil_batch.c"] = build.data_text("sil_batch.c")
    f["pil_config.h"] = pil.pil_config_fixed(prefix, 32)
    lib = ctypes.CDLL(str(build.host_compile(f, [f"{prefix}.c", "sil_batch.c"], tmp_path, shared="libfx.so")))
    lib.sil_upper_size.restype = ctypes.c_size_t
    lib.sil_upper_step.restype = ctypes.c_int32
    lib.sil_upper_step.argtypes = [ctypes.c_void_p, ctypes.c_int32, ctypes.c_int32, ctypes.POINTER(ctypes.c_uint)]
    lib.sil_upper_applied.argtypes = [ctypes.c_void_p, ctypes.c_int32]
    lim, m_lim = p.aw_i_max_meas_q, p.i_meas_lim_q
    reports = sorted({v for a in (lim, m_lim) for v in (-a - 1, -a, -a + 1, a - 1, a, a + 1)} | {-1, 0, 1})
    rng = np.random.default_rng(3)
    buf = ctypes.create_string_buffer(lib.sil_upper_size())
    st = ctypes.c_uint(0)
    n_sat = 0
    for trial in range(60):
        model = fp.FixedUpper(p)
        lib.sil_upper_init(buf)
        # random steps within (and at) the plausibility ranges: states and i_ref anywhere they go
        for _ in range(int(rng.integers(1, 30))):
            s, v = (int(x) for x in np.round(rng.uniform(-1, 1, 2) * [p.stroke_lim_q, p.body_velocity_lim_q]))
            assert lib.sil_upper_step(buf, s, v, ctypes.byref(st)) == model.step_int(s, v)
            n_sat += bool(model.status & fp.STATUS_SATURATED)
        # two reports in a row: the second one's du is formed against the first one's new i_ref
        r = reports[trial % len(reports)] if trial < 2 * len(reports) else int(rng.integers(-m_lim, m_lim + 1))
        r2 = reports[(7 * trial + 3) % len(reports)]
        for q in (r, r2):
            lib.sil_upper_applied(buf, q)
            model.applied_int(q)
        # the next steps show the corrected state and the new last i_ref
        for s, v in ((0, 0), (p.stroke_lim_q, -p.body_velocity_lim_q)):
            assert lib.sil_upper_step(buf, s, v, ctypes.byref(st)) == model.step_int(s, v), (trial, r)
            assert st.value == model.status, (trial, r)
    assert n_sat > 0  # limited steps happened: the last i_ref reached +-i_max


# the instruction budgets of bench/codegen_targets.py (issue 5) for the M0 upper step
UPPER_INSTRUCTION_BUDGET = {"fixed16": 400, "fixed32": 1200}


@pytest.mark.slow
@pytest.mark.parametrize("precision", PRECISIONS)
def test_comfort_upper_step_within_the_m0_instruction_budget(emitted, precision, tmp_path):
    """Instructions per upper step on the emulated M0 (QEMU exact count, the bench's method: the
    slope between 10 and 110 steps over the PIL sequence, less the slope of the same loop without
    the call)."""
    _require("qemu-system-arm", *ARM_TOOLS)
    f, srcs, _ = _pil_files(emitted[precision], precision)
    counts = {}
    for base in (False, True):
        for n in (10, 110):
            defs = (f"PIL_BENCH_UPPER={n}",) + (("PIL_BENCH_BASELINE",) if base else ())
            img = build.cross_build("cortex-m0", f, srcs, tmp_path / f"{n}-{int(base)}", defines=defs)
            counts[base, n] = build.count_instructions("cortex-m0", img.elf)
    per_step = ((counts[False, 110] - counts[False, 10]) - (counts[True, 110] - counts[True, 10])) / 100
    # at least one 32 x 32 product's worth per multiply-accumulate (the count is real)
    assert per_step > len(_plan(precision).upper_output_row.terms)
    assert per_step <= UPPER_INSTRUCTION_BUDGET[precision], f"{precision}: {per_step:.1f} instructions per upper step"
