"""Compile, measure and run the generated C for the host and the QEMU Cortex-M boards.

- :func:`cross_build` compiles sources with ``arm-none-eabi-gcc`` (``-fstack-usage``) and links a
  bare-metal image with the project's startup code and linker script;
- :func:`object_sizes` reads text/data/bss with ``arm-none-eabi-size``; :func:`stack_usage` the
  per-function frames from the ``.su`` files plus the frames of the libgcc helpers a function calls
  (read from their disassembly), i.e. the worst-case stack of each step function (no recursion);
- :func:`run_qemu` runs an image with semihosting under a timeout and returns (status, stdout);
- :func:`count_instructions` counts the guest instructions an image executes: QEMU with
  ``-icount shift=0`` and ``-singlestep`` logs one ``Trace`` line per executed instruction
  (``-d exec,nochain``; a line followed by "Stopped execution of TB chain" was not executed),
  exact and repeatable.

Missing tools raise :class:`ToolMissing` with what to install (tests fail with that message).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import UserError
from .specs import OPT_FLAGS, WARN_FLAGS, data_text, linker_script, spec

INSTALL_HINT = ("install the ARM cross toolchain and QEMU: apt-get install gcc-arm-none-eabi "
                "libnewlib-arm-none-eabi qemu-system-arm (or run bash scripts/setup.sh)")


class ToolMissing(UserError):
    """A compiler or emulator the build needs is not installed."""


HOST_HINT = {"gcc": "apt-get install gcc", "clang": "apt-get install clang",
             "valgrind": "apt-get install valgrind"}


def require(tool: str) -> str:
    """Path of a tool, or ToolMissing naming what to install."""
    path = shutil.which(tool)
    if path is None:
        hint = HOST_HINT.get(tool, INSTALL_HINT)
        raise ToolMissing(f"{tool} not found: {hint} (bash scripts/setup.sh installs everything)"
                          if tool in HOST_HINT else f"{tool} not found: {hint}")
    return path


def _run(cmd: list[str], cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"command failed ({p.returncode}): {' '.join(cmd)}\n{p.stdout}{p.stderr}")
    return p


@dataclass(frozen=True)
class Image:
    """A linked bare-metal image and the objects it was built from."""

    target: str
    elf: Path
    objects: dict       # source name -> object path
    su_files: dict      # source name -> .su path


def write_sources(out_dir: Path, files: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        p = out_dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, str):
            data = data.encode()
        if not p.exists() or p.read_bytes() != data:
            p.write_bytes(data)


def cross_build(target: str, files: dict, sources: list[str], out_dir: str | Path, *,
                defines: tuple[str, ...] = (), warn: bool = True, extra_flags: tuple[str, ...] = (),
                elf_name: str = "image.elf", link: bool = True, keep: tuple[str, ...] = ()) -> Image:
    """Compile ``sources`` (names in ``files``, written to ``out_dir``) for a Cortex-M target and
    link them with startup.c and semihost.c into ``elf_name``.

    ``warn`` applies the project's warning flags (-Werror) to the sources (the harness too).
    """
    s = spec(target)
    if s.machine is None:
        raise ValueError("cross_build: use a Cortex-M target")
    gcc = require("arm-none-eabi-gcc")
    out_dir = Path(out_dir)
    all_files = dict(files)
    all_files.update({"startup.c": data_text("startup.c"), "semihost.c": data_text("semihost.c"),
                      "semihost.h": data_text("semihost.h"), f"{target}.ld": linker_script(target)})
    write_sources(out_dir, all_files)
    flags = list(s.cpu_flags) + list(OPT_FLAGS) + ["-fstack-usage", "-g0"] + list(extra_flags)
    flags += [f"-D{d}" for d in defines]
    objs, sus = {}, {}
    for src in list(sources) + ["startup.c", "semihost.c"]:
        obj = out_dir / (Path(src).stem + ".o")
        wf = list(WARN_FLAGS) if warn else ["-std=c99"]
        _run([gcc, *wf, *flags, "-I", str(out_dir), "-c", "-o", str(obj), str(out_dir / src)])
        objs[src] = obj
        sus[src] = obj.with_suffix(".su")
    elf = out_dir / elf_name
    if link:
        _run([gcc, *s.cpu_flags, "-nostartfiles", "-T", str(out_dir / f"{target}.ld"),
              "-Wl,--gc-sections", *[f"-Wl,--undefined={k}" for k in keep],
              "--specs=nano.specs", "--specs=nosys.specs", "-o", str(elf),
              *[str(o) for o in objs.values()], "-lm", "-lgcc"])  # -lm: fmaf where the FPU has no fused multiply-add
    return Image(target=target, elf=elf, objects=objs, su_files=sus)


def object_sizes(paths) -> dict:
    """{"text", "data", "bss"} summed over object/ELF files (arm-none-eabi-size, Berkeley format)."""
    size = require("arm-none-eabi-size")
    p = _run([size, *[str(x) for x in paths]])
    tot = {"text": 0, "data": 0, "bss": 0}
    for line in p.stdout.splitlines()[1:]:
        parts = line.split()
        if len(parts) >= 3 and parts[0].isdigit():
            tot["text"] += int(parts[0])
            tot["data"] += int(parts[1])
            tot["bss"] += int(parts[2])
    return tot


def undefined_symbols(obj_or_elf) -> set[str]:
    """Undefined symbols of an object (arm-none-eabi-nm -u)."""
    nm = require("arm-none-eabi-nm")
    return {ln.split()[-1] for ln in _run([nm, "-u", str(obj_or_elf)]).stdout.splitlines() if ln.strip()}


def defined_symbols(elf) -> set[str]:
    nm = require("arm-none-eabi-nm")
    out = set()
    for ln in _run([nm, str(elf)]).stdout.splitlines():
        parts = ln.split()
        if len(parts) == 3:
            out.add(parts[2])
    return out


def _helper_frames(elf: Path) -> dict:
    """Stack bytes each libgcc/libc function of a linked image pushes (push/sub sp in its prologue)."""
    objdump = require("arm-none-eabi-objdump")
    txt = _run([objdump, "-d", str(elf)]).stdout
    frames, cur = {}, None
    for ln in txt.splitlines():
        m = re.match(r"^[0-9a-f]+ <([^>]+)>:", ln)
        if m:
            cur = m.group(1)
            frames[cur] = 0
            continue
        if cur is None:
            continue
        m = re.search(r"\bpush\s+\{([^}]*)\}", ln)
        if m:
            frames[cur] += 4 * len([r for r in m.group(1).split(",") if r.strip()])
        m = re.search(r"\bsub\s+sp,\s*(?:sp,\s*)?#(\d+)", ln)
        if m:
            frames[cur] += int(m.group(1))
        m = re.search(r"\bvpush\s+\{([^}]*)\}", ln)
        if m:
            regs = m.group(1)
            n = 0
            for part in regs.split(","):
                part = part.strip()
                r = re.match(r"[sd](\d+)-[sd](\d+)", part)
                n += (int(r.group(2)) - int(r.group(1)) + 1) if r else 1
            frames[cur] += n * (8 if regs.strip().startswith("d") else 4)
    return frames


def _callees(elf: Path, func: str) -> set[str]:
    objdump = require("arm-none-eabi-objdump")
    txt = _run([objdump, "-d", str(elf)]).stdout
    out, inside = set(), False
    for ln in txt.splitlines():
        m = re.match(r"^[0-9a-f]+ <([^>]+)>:", ln)
        if m:
            inside = m.group(1) == func
            continue
        if inside:
            c = re.search(r"\bbl\s+[0-9a-f]+ <([^>+]+)>", ln)
            if c:
                out.add(c.group(1))
    return out


def stack_usage(image: Image, functions: list[str]) -> dict:
    """Worst-case stack (bytes) of each function: its own frame (-fstack-usage) plus the deepest
    callee chain (frames of the callees from the .su files or, for library helpers, from their
    prologue in the linked image). Returns {func: {"frame", "worst_case", "callees"}}."""
    frames = {}
    for su in image.su_files.values():
        if su.exists():
            for ln in su.read_text().splitlines():
                parts = ln.split("\t")
                if len(parts) >= 2:
                    frames[parts[0].split(":")[-1]] = int(parts[1])
    helper = _helper_frames(image.elf)

    def worst(f: str, seen: tuple) -> int:
        own = frames.get(f, helper.get(f, 0))
        if f in seen:
            raise RuntimeError(f"recursion through {f}")
        subs = [worst(c, seen + (f,)) for c in _callees(image.elf, f)]
        return own + (max(subs) if subs else 0)
    return {f: {"frame": frames.get(f), "worst_case": worst(f, ()),
                "callees": sorted(_callees(image.elf, f))} for f in functions}


def compiler_version() -> str:
    return _run([require("arm-none-eabi-gcc"), "--version"]).stdout.splitlines()[0]


def target_report(target: str, files: dict) -> dict:
    """Sizes (text/data/bss per controller source and in total) and the worst-case stack of every
    step function of an emission built for a Cortex-M target -- what the manifest records.

    The controller sources are compiled with the target's flags, linked with the startup code and
    an empty main that keeps every ``*_step`` function (so library helpers they call are present
    and their frames counted). Without the toolchain: {"measured": False, "reason": ...}.
    """
    from .specs import controller_sources
    s = spec(target)
    srcs = [c for c in controller_sources(files) if not (c.endswith("_si.c") and not s.has_fpu)]
    try:
        version = compiler_version()
    except ToolMissing as exc:
        return {"target": target, "measured": False, "reason": str(exc)}
    with tempfile.TemporaryDirectory() as td:
        f = dict(files)
        f["report_main.c"] = "int main(void);\nint main(void)\n{\n    return 0;\n}\n"
        img = cross_build(target, f, srcs + ["report_main.c"], td, link=False)
        steps = []
        for src in srcs:
            su = img.su_files[src]
            if su.exists():
                steps += [ln.split("\t")[0].split(":")[-1] for ln in su.read_text().splitlines()
                          if ln.split("\t")[0].endswith("_step")]
        img = cross_build(target, f, srcs + ["report_main.c"], td, keep=tuple(steps))
        per = {src: object_sizes([img.objects[src]]) for src in srcs}
        total = {k: sum(v[k] for v in per.values()) for k in ("text", "data", "bss")}
        stack = stack_usage(img, steps)
        soft = sorted(x for x in defined_symbols(img.elf) if re.match(r"__aeabi_[fd]", x))
    flags = list(s.cpu_flags) + list(OPT_FLAGS)
    return {"target": target, "measured": True, "compiler": version, "flags": flags,
            "sources": srcs, "sizes": per, "sizes_total": total,
            "stack_bytes": {fn: v["worst_case"] for fn, v in stack.items()},
            "stack_frames": {fn: {"own": v["frame"], "callees": v["callees"]} for fn, v in stack.items()},
            "soft_float_helpers_linked": soft,
            "note": ("sizes of the controller objects alone (no startup, no harness); stack: own "
                     "frame (-fstack-usage) + deepest callee chain (library helpers from their "
                     "prologue); no recursion")}


def qemu_command(target: str, elf: str | Path, *, icount: bool = False) -> list[str]:
    s = spec(target)
    cmd = [require("qemu-system-arm"), "-M", s.machine, "-nographic", "-monitor", "none",
           "-serial", "none", "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)]
    if icount:
        cmd[1:1] = ["-icount", "shift=0"]
    return cmd


def run_qemu(target: str, elf: str | Path, *, timeout: float = 60) -> tuple[int, str]:
    """Run an image under qemu-system-arm; returns (exit status, stdout). Bounded by ``timeout``."""
    try:
        p = subprocess.run(qemu_command(target, elf), capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise RuntimeError(f"qemu-system-arm -M {spec(target).machine} timed out after {timeout} s") from exc
    return p.returncode, p.stdout.decode(errors="replace")


# QEMU logs a block's ``Trace`` line before running it; when the instruction budget of -icount runs
# out at that moment the block is not run ("Stopped execution of TB chain before ...") and is logged
# again when it does run: such a Trace line is not an executed instruction
STOPPED = b"Stopped execution of TB chain before "


def count_instructions(target: str, elf: str | Path, *, timeout: float = 120) -> int:
    """Guest instructions executed by an image from reset to its semihosting exit.

    One translation block per instruction (-singlestep), no block chaining, every executed block
    logged (-d exec,nochain): the count of ``Trace`` lines, less the blocks QEMU logged but stopped
    before running (:data:`STOPPED`), is the instruction count.
    """
    with tempfile.TemporaryDirectory() as td:
        log = Path(td) / "exec.log"
        cmd = qemu_command(target, elf, icount=True) + ["-singlestep", "-d", "exec,nochain", "-D", str(log)]
        try:
            p = subprocess.run(cmd, capture_output=True, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"instruction count of {elf} timed out after {timeout} s") from exc
        if p.returncode != 0:
            raise RuntimeError(f"{elf} exited with {p.returncode}: {p.stderr.decode(errors='replace')}")
        n = 0
        with open(log, "rb") as fh:
            for ln in fh:
                if ln.startswith(b"Trace "):
                    n += 1
                elif ln.startswith(STOPPED):
                    n -= 1
        return n


def host_compile(files: dict, sources: list[str], out_dir: str | Path, *, exe: str | None = None,
                 shared: str | None = None, cc: str = "gcc", flags: tuple[str, ...] = (),
                 warn: bool = True) -> Path:
    """Compile sources for the host into an executable or a shared library (for ctypes)."""
    require(cc)
    out_dir = Path(out_dir)
    write_sources(out_dir, files)
    wf = list(WARN_FLAGS) if warn else ["-std=c99"]
    srcs = [str(out_dir / s) for s in sources]
    libs = [f for f in flags if f.startswith("-l")]
    flags = tuple(f for f in flags if not f.startswith("-l"))
    if shared:
        out = out_dir / shared
        _run([cc, *wf, "-O2", "-fPIC", "-shared", *flags, "-I", str(out_dir), "-o", str(out), *srcs, *libs])
    else:
        out = out_dir / (exe or "a.out")
        _run([cc, *wf, "-O2", *flags, "-I", str(out_dir), "-o", str(out), *srcs, *libs])
    return out


def cache_dir(name: str) -> Path:
    """A per-user build cache for test/bench images (content-addressed by the caller)."""
    base = Path(os.environ.get("REGEN_BUILD_CACHE", Path(tempfile.gettempdir()) / f"regen-build-{os.getuid()}"))
    d = base / name
    d.mkdir(parents=True, exist_ok=True)
    return d
