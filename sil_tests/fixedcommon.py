"""Shared, memoised fixed-point plans, emissions, host libraries and Cortex-M images of the
fixed-point SIL and QEMU tests (imported by those modules as ``fixedcommon``).

Images and libraries are built once per test process (lru_cache) into a private temporary folder
per process (parallel-safe under pytest-xdist), removed at exit.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import hashlib
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest

from codegen import fixedpoint as fp
from codegen import params as P
from codegen.targets import build, pil

PRECISIONS = ("fixed16", "fixed32")
_WORK = Path(tempfile.mkdtemp(prefix="regen-fixed-tests-"))
atexit.register(shutil.rmtree, _WORK, True)


def workdir(name: str) -> Path:
    """A build folder private to this test process."""
    d = _WORK / name
    d.mkdir(parents=True, exist_ok=True)
    return d


def require_tools(*tools: str) -> None:
    """Fail (never skip) with what to install when a tool is missing."""
    for t in tools:
        try:
            build.require(t)
        except build.ToolMissing as exc:
            pytest.fail(str(exc), pytrace=False)


@functools.lru_cache(maxsize=None)
def dd(scheme: str = "S1"):
    from codegen.emit import discrete_design
    return discrete_design(P.load(None), scheme)


@functools.lru_cache(maxsize=None)
def plan(precision: str, tighten: str = "none", scheme: str = "S1"):
    return fp.plan_fixed(dd(scheme), precision, tighten=tighten, margin=1.0)


@functools.lru_cache(maxsize=None)
def files(precision: str, tighten: str = "none", scheme: str = "S1") -> dict:
    return fp.render_fixed(dd(scheme), precision, plan=plan(precision, tighten, scheme), deviation=False)


@functools.lru_cache(maxsize=None)
def float_emission(target: str = "host"):
    from codegen.emit import build as ebuild
    return ebuild(P.load(None), "S1", precision="float", target=target)


@functools.lru_cache(maxsize=None)
def sequence(scheme: str = "S1") -> dict:
    return pil.reference_sequence(dd(scheme))


def _key(files_: dict, *extra) -> str:
    h = hashlib.sha256()
    for name in sorted(files_):
        data = files_[name]
        h.update(name.encode() + b"\0" + (data if isinstance(data, bytes) else data.encode()) + b"\0")
    for e in extra:
        h.update(repr(e).encode())
    return h.hexdigest()[:20]


class FixedLib:
    """ctypes view of a host build of a fixed-point emission with the SIL batch harness."""

    def __init__(self, path, word: int):
        self.lib = ctypes.CDLL(str(path))
        self.word = word
        self.np_t = np.int16 if word == 16 else np.int32
        ct = ctypes.c_int16 if word == 16 else ctypes.c_int32
        self.ct = ct
        L = self.lib
        L.sil_upper_size.restype = ctypes.c_size_t
        L.sil_current_size.restype = ctypes.c_size_t
        L.sil_upper_step.restype = ct
        L.sil_upper_step.argtypes = [ctypes.c_void_p, ct, ct, ctypes.POINTER(ctypes.c_uint)]
        L.sil_current_step.restype = ct
        L.sil_current_step.argtypes = [ctypes.c_void_p, ct, ct, ctypes.POINTER(ctypes.c_uint)]
        L.sil_upper_applied.restype = None
        L.sil_upper_applied.argtypes = [ctypes.c_void_p, ct]

    def batch_upper(self, stroke, body_velocity):
        n = len(stroke)
        s = np.ascontiguousarray(stroke, self.np_t)
        v = np.ascontiguousarray(body_velocity, self.np_t)
        out = np.zeros(n, self.np_t)
        st = np.zeros(n, np.uint32)
        self.lib.sil_batch_upper(ctypes.c_uint32(n), s.ctypes.data_as(ctypes.c_void_p),
                                 v.ctypes.data_as(ctypes.c_void_p), out.ctypes.data_as(ctypes.c_void_p),
                                 st.ctypes.data_as(ctypes.c_void_p))
        return out, st

    def batch_ctrl(self, stroke, body_velocity, i_meas):
        n = len(i_meas)
        a, b, c = (np.ascontiguousarray(x, self.np_t) for x in (stroke, body_velocity, i_meas))
        out = np.zeros(n, self.np_t)
        self.lib.sil_batch_ctrl(ctypes.c_uint32(n), a.ctypes.data_as(ctypes.c_void_p),
                                b.ctypes.data_as(ctypes.c_void_p), c.ctypes.data_as(ctypes.c_void_p),
                                out.ctypes.data_as(ctypes.c_void_p))
        return out

    def batch_current(self, i_ref, i_meas):
        n = len(i_ref)
        a = np.ascontiguousarray(i_ref, self.np_t)
        b = np.ascontiguousarray(i_meas, self.np_t)
        out = np.zeros(n, self.np_t)
        st = np.zeros(n, np.uint32)
        self.lib.sil_batch_current(ctypes.c_uint32(n), a.ctypes.data_as(ctypes.c_void_p),
                                   b.ctypes.data_as(ctypes.c_void_p), out.ctypes.data_as(ctypes.c_void_p),
                                   st.ctypes.data_as(ctypes.c_void_p))
        return out, st


class CUpper:
    """Simulator protocol (``ts``, ``reset``, ``step(y) -> i_ref A``) around the C upper step;
    SI values are quantized exactly as the bit-true model's ``step`` does."""

    def __init__(self, lib: FixedLib, plan_):
        self.lib, self.plan, self.ts = lib, plan_, plan_.ts_upper
        self.buf = ctypes.create_string_buffer(lib.lib.sil_upper_size())
        self.st = ctypes.c_uint(0)
        self.reset()

    def reset(self):
        self.lib.lib.sil_upper_init(self.buf)

    def step(self, y):
        p = self.plan
        q = [fp.quantize(float(y[0]), p.signals["stroke"].frac, p.word),
             fp.quantize(float(y[1]), p.signals["body_velocity"].frac, p.word)]
        i = self.lib.lib.sil_upper_step(self.buf, q[0], q[1], ctypes.byref(self.st))
        return i * 2.0 ** -p.signals["i_ref"].frac

    def applied(self, i_applied):
        """The anti-windup report (``<prefix>_upper_applied``), quantized like the model's."""
        if np.isfinite(i_applied):
            q = fp.quantize(float(i_applied), self.plan.signals["i_meas"].frac, self.plan.word)
            self.lib.lib.sil_upper_applied(self.buf, self.lib.ct(q))

    @property
    def status(self):
        return int(self.st.value)


class CCurrent:
    def __init__(self, lib: FixedLib, plan_):
        self.lib, self.plan, self.ts = lib, plan_, plan_.ts_lower
        self.buf = ctypes.create_string_buffer(lib.lib.sil_current_size())
        self.st = ctypes.c_uint(0)
        self.reset()

    def reset(self):
        self.lib.lib.sil_current_init(self.buf)

    def step(self, i_ref, i_meas):
        p = self.plan
        a = fp.quantize(float(i_ref), p.signals["i_ref"].frac, p.word)
        b = fp.quantize(float(i_meas), p.signals["i_meas"].frac, p.word)
        return self.lib.lib.sil_current_step(self.buf, a, b, ctypes.byref(self.st)) * 2.0 ** -p.signals["u"].frac

    @property
    def status(self):
        return int(self.st.value)


def _sil_sources(precision: str, tighten: str, scheme: str = "S1") -> tuple[dict, list[str]]:
    prefix = fp.prefix_for(precision, scheme)
    f = dict(files(precision, tighten, scheme))
    f["sil_batch.c"] = build.data_text("sil_batch.c")
    f["pil_config.h"] = pil.pil_config_fixed(prefix, plan(precision, tighten, scheme).word)
    return f, [f"{prefix}.c", "sil_batch.c"]


@functools.lru_cache(maxsize=None)
def host_lib(precision: str, tighten: str = "none", cc: str = "gcc", flags: tuple = (),
             scheme: str = "S1") -> FixedLib:
    require_tools(cc)
    f, srcs = _sil_sources(precision, tighten, scheme)
    d = workdir("sil-" + _key(f, cc, flags))
    so = build.host_compile(f, srcs, d, shared="libfx.so", cc=cc, flags=flags)
    return FixedLib(so, plan(precision, tighten, scheme).word)


def ubsan_exe(precision: str, tighten: str, cc: str, inputs: dict):
    """Host PIL program built with UBSan (every report fatal) over ``inputs``."""
    require_tools(cc)
    prefix = fp.prefix_for(precision, "S1")
    p = plan(precision, tighten)
    f = dict(files(precision, tighten))
    f.update({"pil.c": pil.pil_program(), "pil_config.h": pil.pil_config_fixed(prefix, p.word),
              "pil_data.h": pil.pil_data_h(inputs, f"int{p.word}_t", bits=p.word)})
    flags = ("-DPIL_HOST", "-fsanitize=undefined,integer-divide-by-zero,shift,signed-integer-overflow",
             "-fno-sanitize-recover=all", "-g")
    d = workdir("ubsan-" + _key(f, cc, flags))
    return build.host_compile(f, [f"{prefix}.c", "pil.c"], d, exe="pil_ubsan", cc=cc, flags=flags)


# ---- PIL images ---------------------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def fixed_pil_files(precision: str) -> tuple[dict, list[str], dict]:
    prefix = fp.prefix_for(precision, "S1")
    p = plan(precision)
    ins = pil.fixed_inputs(p, sequence())
    f = dict(files(precision))
    f.update({"pil.c": pil.pil_program(), "pil_config.h": pil.pil_config_fixed(prefix, p.word),
              "pil_data.h": pil.pil_data_h(ins, f"int{p.word}_t", bits=p.word)})
    return f, [f"{prefix}.c", "pil.c"], ins


@functools.lru_cache(maxsize=None)
def float_pil_files() -> tuple[dict, list[str]]:
    em = float_emission("cortex-m4f")
    ins = pil.float_inputs(sequence(), em.discrete.ranges)
    f = {k: v for k, v in em.files.items() if k.endswith((".c", ".h"))}
    f.update({"pil.c": pil.pil_program(), "pil_config.h": pil.pil_config(pil.float_api(em.prefix)),
              "pil_data.h": pil.pil_data_h(ins, f"{em.prefix}_real", floats=True)})
    return f, [f"{em.prefix}_upper.c", f"{em.prefix}_current.c", "pil.c"]


@functools.lru_cache(maxsize=None)
def host_pil_output(kind: str) -> str:
    """stdout of the host build of the PIL program (kind: fixed16, fixed32 or float)."""
    f, srcs = (fixed_pil_files(kind)[:2] if kind != "float" else float_pil_files())
    d = workdir("pilhost-" + _key(f))
    exe = build.host_compile(f, srcs, d, exe="pil_host", flags=("-DPIL_HOST", "-lm"))
    p = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    return p.stdout


@functools.lru_cache(maxsize=None)
def image(kind: str, target: str, defines: tuple = ()):
    require_tools("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm", "arm-none-eabi-objdump")
    f, srcs = (fixed_pil_files(kind)[:2] if kind != "float" else float_pil_files())
    d = workdir(f"pil-{target}-" + _key(f, defines))
    return build.cross_build(target, f, srcs, d, defines=defines)
