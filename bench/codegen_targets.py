"""Generated C on emulated Cortex-M: instructions per step and code size, float and fixed point.

For each block (upper controller, current loop), precision (float, fixed16, fixed32) and target
(Cortex-M0 on ``qemu-system-arm -M microbit``, Cortex-M4F on ``-M mps2-an386``), the PIL program
runs the step N times over the PIL input sequence (bump, class-C road); QEMU counts every executed
guest instruction (``-icount shift=0 -singlestep -d exec,nochain``: one logged block per
instruction -- exact and repeatable). Instructions per step *including the call* = slope between two
loop lengths minus the slope of the same loop without the call (baseline of the same run). The
host column is valgrind callgrind's Ir per step of the host emission, measured the same way
(slope minus baseline).

Printed next to each count: the number of multiply-accumulates of the upper step (non-zero
coefficients), instructions per MAC, the ratio to the M4F float upper step of the same run, the
code size (text/data/bss of the controller objects) and the state size of both instances, and the
targets of issue 5 (the M4F one tightened by issue 13): M4F float upper <= 3.5 instructions per
MAC; M0 fixed32 upper <= 1 200, fixed16 <= 400; both loops on the M0 in fixed point <= 2 KiB text and <= 128 B state.

One table per design: the paper-mode S1 (``--mode paper``) and the default comfort controller
(``--mode comfort``: ``emit --scheme S1 --mode comfort``, the order-reduced controller of issue 10
with a feedthrough D; docs/design-notes.md#m0-budget), each over its own PIL sequence and with the
same targets.

Usage: ``python bench/codegen_targets.py [--steps 200] [--mode paper|comfort|both]`` (default both); exits 1 when a target is missed.
"""

from __future__ import annotations

import _benchpath  # first: bench/codegen.py must not shadow the package
del _benchpath  # imported for its sys.path fix only
import sys  # noqa: E402

import argparse  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from codegen import fixedpoint as fp  # noqa: E402
from codegen import params as P  # noqa: E402
from codegen.emit import discrete_design, emission  # noqa: E402
from codegen.targets import build, pil  # noqa: E402

KINDS = ("float", "fixed16", "fixed32")
TARGETS = ("cortex-m0", "cortex-m4f")
BLOCKS = ("upper", "current")
N_SHORT = 10


def sources(kind: str, dd, seq, target: str):
    """(files, sources, core sources, prefix, upper MAC count) of the PIL program for a kind, as
    emitted for ``target`` ("host", "cortex-m4f", "cortex-m0"; float emissions differ per target:
    explicit fmaf chains on the M4F only) from the discrete design ``dd``."""
    if kind == "float":
        em = emission(dd, "float", target)
        ins = pil.float_inputs(seq, em.discrete.ranges)
        f = {k: v for k, v in em.files.items() if k.endswith((".c", ".h"))}
        f.update({"pil.c": pil.pil_program(), "pil_config.h": pil.pil_config(pil.float_api(em.prefix)),
                  "pil_data.h": pil.pil_data_h(ins, f"{em.prefix}_real", floats=True)})
        core = [f"{em.prefix}_upper.c", f"{em.prefix}_current.c"]
        d = em.discrete
        macs = int(sum(np.count_nonzero(np.asarray(m)) for m in (d.Ad, d.Bd, d.Cd, d.Dd)))
        return f, core + ["pil.c"], core, em.prefix, macs
    plan = fp.plan_fixed(dd, kind)
    prefix = fp.prefix_for(kind, dd.design.scheme)
    ins = pil.fixed_inputs(plan, seq)
    f = dict(fp.render_fixed(dd, kind, plan=plan, deviation=False))
    f.update({"pil.c": pil.pil_program(), "pil_config.h": pil.pil_config_fixed(prefix, plan.word),
              "pil_data.h": pil.pil_data_h(ins, f"int{plan.word}_t", bits=plan.word)})
    macs = len(plan.upper_output_row.all_terms) + sum(len(r.all_terms) for r in plan.upper_state_rows)
    return f, [f"{prefix}.c", "pil.c"], [f"{prefix}.c"], prefix, macs


def qemu_per_step(target, f, srcs, block, n_long, work) -> float:
    counts = {}
    for base in (False, True):
        for n in (N_SHORT, n_long):
            defs = (f"PIL_BENCH_{block.upper()}={n}",) + (("PIL_BENCH_BASELINE",) if base else ())
            img = build.cross_build(target, f, srcs, work / f"{target}-{block}-{n}-{int(base)}", defines=defs)
            counts[base, n] = build.count_instructions(target, img.elf)
    slope = lambda b: (counts[b, n_long] - counts[b, N_SHORT]) / (n_long - N_SHORT)  # noqa: E731
    return slope(False) - slope(True)


def callgrind_per_step(f, srcs, block, n_long, work) -> float | None:
    if shutil.which("valgrind") is None:
        return None
    ir = {}
    for base in (False, True):
        for n in (N_SHORT, n_long):
            d = work / f"host-{block}-{n}-{int(base)}"
            defs = (f"-DPIL_BENCH_{block.upper()}={n}", "-DPIL_HOST") + (("-DPIL_BENCH_BASELINE",) if base else ())
            exe = build.host_compile(f, srcs, d, exe="bench", flags=defs + ("-lm",))
            out = d / "cg.out"
            subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", str(exe)],
                           capture_output=True, check=True, timeout=300)
            m = re.search(r"^(?:summary|totals):\s*(\d+)", out.read_text(), re.M)
            ir[base, n] = int(m.group(1))
    slope = lambda b: (ir[b, n_long] - ir[b, N_SHORT]) / (n_long - N_SHORT)  # noqa: E731
    return slope(False) - slope(True)


def state_bytes(target, f, prefix, kind, work) -> int:
    if kind == "float":
        types = (f"{prefix}_upper_instance", f"{prefix}_current_instance")
        inc = f'#include "{prefix}_upper.h"\n#include "{prefix}_current.h"\n'
    else:
        types = (f"{prefix}_upper_instance", f"{prefix}_current_instance")
        inc = f'#include "{prefix}.h"\n'
    g = dict(f)
    g["probe.c"] = inc + f"const char state_probe[sizeof({types[0]}) + sizeof({types[1]})] = {{0}};\n"
    img = build.cross_build(target, g, ["probe.c"], work / f"probe-{target}", link=False)
    out = subprocess.run(["arm-none-eabi-nm", "-S", str(img.objects["probe.c"])], capture_output=True,
                         text=True, check=True).stdout
    return int(re.search(r"^[0-9a-f]+ ([0-9a-f]+) \w state_probe$", out, re.M).group(1), 16)


def measure(dd, steps: int) -> list[dict]:
    """One row per (precision, target) of the design ``dd``: instructions per step of each block on
    QEMU and on the host (callgrind), upper MACs, code size, state size, soft-float helpers."""
    seq = pil.reference_sequence(dd)
    n_long = N_SHORT + steps
    rows = []
    with tempfile.TemporaryDirectory() as td:
        work = Path(td)
        for kind in KINDS:
            f, srcs, core, prefix, macs = sources(kind, dd, seq, "host")
            host = {b: callgrind_per_step(f, srcs, b, n_long, work / kind) for b in BLOCKS}
            for target in TARGETS:
                f, srcs, core, prefix, macs = sources(kind, dd, seq, target)
                w = work / kind / target
                st = {b: qemu_per_step(target, f, srcs, b, n_long, w) for b in BLOCKS}
                img = build.cross_build(target, f, srcs, w / "size", defines=("PIL_BENCH_UPPER=1",))
                size = build.object_sizes([img.objects[c] for c in core])
                soft = sorted(s for s in build.defined_symbols(img.elf) if re.match(r"__aeabi_[fd]", s))
                rows.append({"kind": kind, "target": target, "macs": macs, "steps": st, "host": host,
                             "size": size, "state": state_bytes(target, f, prefix, kind, w),
                             "soft_float": len(soft)})
    return rows


def report(title: str, rows: list[dict], steps: int) -> list[tuple[str, float, float]]:
    """Print the table and the targets of one design; returns the checks (name, value, limit)."""
    base = next(r for r in rows if r["kind"] == "float" and r["target"] == "cortex-m4f")["steps"]["upper"]
    print(f"{title}\ninstructions per step, call included (QEMU exact count; host: callgrind Ir); "
          f"{steps} steps over the PIL sequence; baseline = M4F float upper step ({base:.1f})")
    print(f"{'precision':9s} {'target':10s} {'upper':>8s} {'/MAC':>6s} {'x base':>7s} {'current':>8s} "
          f"{'host up':>8s} {'host cur':>8s} {'text':>6s} {'data':>5s} {'bss':>4s} {'state B':>7s} {'softfp':>6s}")
    for r in rows:
        s, h = r["steps"], r["host"]
        hs = lambda v: f"{v:8.1f}" if v is not None else f"{'n/a':>8s}"  # noqa: E731
        print(f"{r['kind']:9s} {r['target']:10s} {s['upper']:8.1f} {s['upper'] / r['macs']:6.2f} "
              f"{s['upper'] / base:7.2f} {s['current']:8.1f} {hs(h['upper'])} {hs(h['current'])} "
              f"{r['size']['text']:6d} {r['size']['data']:5d} {r['size']['bss']:4d} {r['state']:7d} {r['soft_float']:6d}")
    get = lambda k, t: next(r for r in rows if r["kind"] == k and r["target"] == t)  # noqa: E731
    m4 = get("float", "cortex-m4f")
    checks = [
        ("M4F float upper <= 3.5 instructions/MAC (issue 13)", m4["steps"]["upper"] / m4["macs"], 3.5),
        ("M0 fixed32 upper <= 1200 instructions", get("fixed32", "cortex-m0")["steps"]["upper"], 1200.0),
        ("M0 fixed16 upper <= 400 instructions", get("fixed16", "cortex-m0")["steps"]["upper"], 400.0),
    ]
    for k in ("fixed16", "fixed32"):
        r = get(k, "cortex-m0")
        checks.append((f"M0 {k} both loops text <= 2048 B", r["size"]["text"], 2048.0))
        checks.append((f"M0 {k} state <= 128 B", r["state"], 128.0))
    print("\ntargets (issue 5):")
    for name, val, lim in checks:
        print(f"  {name:40s} {val:9.2f}  {'met' if val <= lim else 'MISSED'}")
    return checks


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="steps of the long loop (default 200)")
    ap.add_argument("--mode", choices=("paper", "comfort", "both"), default="both",
                    help="design: paper-mode S1, the default comfort controller, or both (default)")
    args = ap.parse_args(argv)
    for t in ("arm-none-eabi-gcc", "qemu-system-arm"):
        build.require(t)
    modes = ("paper", "comfort") if args.mode == "both" else (args.mode,)
    missed = False
    for i, mode in enumerate(modes):
        dd = discrete_design(P.load(None), "S1", mode=mode)
        title = ("S1, paper mode" if mode == "paper" else
                 f"S1, comfort mode (the default comfort controller, order {dd.Ad.shape[0]})")
        if i:
            print()
        missed |= any(val > lim for _, val, lim in report(title, measure(dd, args.steps), args.steps))
    return 1 if missed else 0  # a MISSED target reaches a script


if __name__ == "__main__":
    sys.exit(main())
