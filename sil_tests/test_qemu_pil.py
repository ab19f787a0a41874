"""PIL on emulated Cortex-M: the generated controller runs on qemu-system-arm (Cortex-M0: microbit,
fixed point; Cortex-M4F: mps2-an386, float and fixed point) over a fixed input sequence (bump +
class-C road + extreme section); its printed outputs must equal the host build of the same code
(and, for fixed point, the bit-true Python model). Missing toolchain/QEMU: the tests FAIL with what
to install."""

from __future__ import annotations

import re

import pytest

import fixedcommon as fc
from codegen import fixedpoint as fp
from codegen.targets import build

pytestmark = pytest.mark.qemu

RUNS = [("fixed16", "cortex-m0"), ("fixed32", "cortex-m0"), ("fixed16", "cortex-m4f"),
        ("fixed32", "cortex-m4f"), ("float", "cortex-m4f")]


@pytest.mark.parametrize("kind,target", RUNS)
def test_target_output_identical_to_host(kind, target):
    fc.require_tools("qemu-system-arm")
    img = fc.image(kind, target)
    rc, out = build.run_qemu(target, img.elf, timeout=60)
    assert rc == 0, f"{target} exited with {rc}"
    host = fc.host_pil_output(kind)
    assert out.count("\n") >= 2000
    if out != host:
        a, b = out.splitlines(), host.splitlines()
        k = next(i for i, (x, y) in enumerate(zip(a, b)) if x != y) if len(a) == len(b) else min(len(a), len(b))
        pytest.fail(f"{kind} on {target} differs from the host build at line {k}")
    if kind != "float":
        f, srcs, ins = fc.fixed_pil_files(kind)
        assert host == fc.pil.model_output(fc.plan(kind), ins)


def test_guest_exit_status_reaches_the_host():
    """A guest that returns 3 from main makes QEMU exit with 3 (semihosting SYS_EXIT_EXTENDED)."""
    fc.require_tools("arm-none-eabi-gcc", "qemu-system-arm")
    d = fc.workdir("exit3")
    img = build.cross_build("cortex-m0", {"main.c": "int main(void);\nint main(void) { return 3; }\n"},
                            ["main.c"], d)
    assert build.run_qemu("cortex-m0", img.elf, timeout=30)[0] == 3


@pytest.mark.parametrize("precision", fc.PRECISIONS)
def test_m0_fixed_links_no_soft_float(precision):
    img = fc.image(precision, "cortex-m0")
    core = img.objects[f"{fp.prefix_for(precision, 'S1')}.c"]
    soft = re.compile(r"^__aeabi_[fd]|^__(add|sub|mul|div|neg|fix|float|extend|trunc|cmp|eq|ne|lt|le|gt|ge|un)[sdt]f")
    for syms in (build.undefined_symbols(core), build.defined_symbols(img.elf)):
        bad = sorted(s for s in syms if soft.search(s))
        assert not bad, f"soft-float helpers in the {precision} M0 build: {bad}"
    # sanity of the check itself: the optional SI-conversion file does need them on the M0
    d = fc.workdir(f"si-{precision}")
    f = fc.files(precision)
    si = build.cross_build("cortex-m0", f, [f"{fp.prefix_for(precision, 'S1')}_si.c"], d, link=False)
    assert any(soft.search(s) for s in build.undefined_symbols(si.objects[f"{fp.prefix_for(precision, 'S1')}_si.c"]))


def _state_bytes(precision: str, target: str) -> int:
    """sizeof(upper instance) + sizeof(current instance) as the cross compiler lays them out."""
    prefix = fp.prefix_for(precision, "S1")
    src = (f'#include "{prefix}.h"\n'
           f"const char state_probe[sizeof({prefix}_upper_instance) + sizeof({prefix}_current_instance)] = {{0}};\n")
    d = fc.workdir(f"probe-{precision}-{target}")
    f = dict(fc.files(precision))
    f["probe.c"] = src
    img = build.cross_build(target, f, ["probe.c"], d, link=False)
    out = build._run([build.require("arm-none-eabi-nm"), "-S", str(img.objects["probe.c"])]).stdout
    m = re.search(r"^[0-9a-f]+ ([0-9a-f]+) \w state_probe$", out, re.M)
    assert m, out
    return int(m.group(1), 16)


@pytest.mark.parametrize("precision", fc.PRECISIONS)
def test_m0_fixed_size_state_and_stack(precision):
    """Both loops on the M0 in <= 2 KiB of text and <= 128 B of state; worst-case stack recorded.

    (The anti-windup rows of fixed32 keep only their products 64-bit on the M0, which has no
    64-bit multiply: docs/design-notes.md#upper-anti-windup.)"""
    img = fc.image(precision, "cortex-m0")
    prefix = fp.prefix_for(precision, "S1")
    sizes = build.object_sizes([img.objects[f"{prefix}.c"]])
    assert sizes["data"] == 0 and sizes["bss"] == 0          # no global mutable state
    assert sizes["text"] <= 2048, sizes
    assert _state_bytes(precision, "cortex-m0") <= 128
    st = build.stack_usage(img, [f"{prefix}_upper_step", f"{prefix}_current_step"])
    for fn, s in st.items():
        assert s["frame"] is not None and 0 < s["worst_case"] <= 256, (fn, s)
        assert s["worst_case"] >= s["frame"]


def test_missing_tool_message_says_what_to_install(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(build.ToolMissing) as ei:
        build.require("qemu-system-arm")
    msg = str(ei.value)
    assert "apt-get install" in msg and "qemu-system-arm" in msg and "gcc-arm-none-eabi" in msg
    assert "\n" not in msg


@pytest.mark.parametrize("target", ["cortex-m0", "cortex-m4f"])
def test_instruction_count_is_exact(target):
    """The QEMU count used by the bench: a hand-written loop of exactly two instructions per
    iteration (subs, bne) costs exactly 2 x 1000 more instructions for 1000 more iterations."""
    fc.require_tools("arm-none-eabi-gcc", "qemu-system-arm")
    src = ("#include <stdint.h>\nint main(void);\nstatic volatile uint32_t iterations = N_ITER;\n"
           "int main(void)\n{\n    uint32_t n = iterations;\n"
           "    __asm__ volatile(\".syntax unified\\n1:\\tsubs %0, %0, #1\\n\\tbne 1b\" : \"+l\"(n) : : \"cc\");\n"
           "    return (int)n;\n}\n")
    counts = {}
    for n in (1000, 2000):
        img = build.cross_build(target, {"loop.c": src}, ["loop.c"], fc.workdir(f"icount-{target}-{n}"),
                                defines=(f"N_ITER={n}u",))
        counts[n] = build.count_instructions(target, img.elf, timeout=60)
    assert counts[2000] - counts[1000] == 2000


@pytest.mark.parametrize("scheme", ["S2", "S3"])
def test_m0_fixed16_of_the_other_schemes_equals_the_model(scheme):
    """fixed16 S2 (a wide int32/int64 block with the M0's split product, error feedback, split
    input scaling) and S3 on the Cortex-M0 print exactly what the bit-true model computes over that
    scheme's PIL sequence (bump, class-C road, extreme section)."""
    fc.require_tools("arm-none-eabi-gcc", "qemu-system-arm")
    p = fc.plan("fixed16", "none", scheme)
    prefix = fp.prefix_for("fixed16", scheme)
    ins = fc.pil.fixed_inputs(p, fc.sequence(scheme))
    f = dict(fc.files("fixed16", "none", scheme))
    f.update({"pil.c": fc.pil.pil_program(), "pil_config.h": fc.pil.pil_config_fixed(prefix, p.word),
              "pil_data.h": fc.pil.pil_data_h(ins, "int16_t", bits=16)})
    img = build.cross_build("cortex-m0", f, [f"{prefix}.c", "pil.c"], fc.workdir(f"pil-m0-fx16-{scheme}"))
    rc, out = build.run_qemu("cortex-m0", img.elf, timeout=120)
    assert rc == 0, f"cortex-m0 exited with {rc}"
    assert out.count("\n") >= 2000
    assert out == fc.pil.model_output(p, ins)
