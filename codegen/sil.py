"""Software-in-the-loop: compile generated C on the host and run it from Python.

:func:`compile_library` builds the emitted sources plus a small shim (sizes of the instance structs,
batch runners) into a shared library with gcc or clang and the project's strict flags;
:func:`load` wraps it with ctypes as objects that follow the simulator protocol of
:mod:`codegen.simulate`:

* :class:`SilUpper`: ``ts``, ``reset()``, ``step(y) -> i_ref`` (y = [stroke m, body velocity m/s]);
* :class:`SilLower`: ``ts``, ``reset()``, ``step(i_ref, i_meas) -> U``;
* :class:`SilTwoLayer`: ``ts`` (lower), ``reset()``, ``step(y, i_meas) -> U``.

:class:`SilUpper` and :class:`SilLower` also expose ``c_step`` (function and instance addresses),
so :func:`codegen.simulate.simulate` runs them in its C engine, calling the generated step
functions directly at the instants its Python loop would call ``step``.

Each also has ``status``/``faults`` (the C status bits) and ``run(...)`` (a whole input sequence in
one C call, for back-to-back tests).

Sanitizers: a sanitized shared library cannot be loaded into a non-sanitized Python without
LD_PRELOAD tricks, so :func:`compile_driver` builds the same shim with a ``main`` into an
executable (``-fsanitize=address,undefined -fno-sanitize-recover=all``) that reads an input file of
doubles and writes the outputs; :func:`run_driver` runs it and fails on any sanitizer report.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .cflags import STRICT as STRICT_FLAGS  # noqa: E402
SANITIZE_FLAGS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")
COMPILERS = ("gcc", "clang")


class SilError(RuntimeError):
    """The host toolchain is missing or the generated C does not build/run cleanly."""


def find_compiler(name: str) -> str:
    """Path of ``gcc`` or ``clang``; SilError naming the package to install when missing."""
    path = shutil.which(name)
    if path is None:
        raise SilError(f"C compiler {name!r} not found: install it (apt-get install {name}; "
                       "scripts/setup.sh does)")
    return path


def _cache_root() -> Path:
    root = Path(os.environ.get("REGEN_SIL_CACHE", Path(tempfile.gettempdir()) / f"regen-sil-{os.getuid()}"))
    root.mkdir(parents=True, exist_ok=True)
    return root


def shim_source(prefix: str) -> str:
    """C of the SIL shim: struct sizes, status accessors and batch runners over double arrays."""
    p, P = prefix, prefix.upper()
    return f"""/* SIL shim (not part of the product): sizes and batch runners for ctypes and the driver. */
#include <stddef.h>
#include "{p}_ctrl.h"

size_t sil_upper_size(void) {{ return sizeof({p}_upper_instance); }}
size_t sil_current_size(void) {{ return sizeof({p}_current_instance); }}
size_t sil_ctrl_size(void) {{ return sizeof({p}_ctrl_instance); }}
unsigned int sil_upper_status(const {p}_upper_instance *s) {{ return s->status; }}
unsigned int sil_upper_faults(const {p}_upper_instance *s) {{ return s->faults; }}
unsigned int sil_current_status(const {p}_current_instance *s) {{ return s->status; }}
unsigned int sil_current_faults(const {p}_current_instance *s) {{ return s->faults; }}
double sil_current_sigma(const {p}_current_instance *s) {{ return (double)s->sigma; }}
void sil_upper_state(const {p}_upper_instance *s, double *xi)
{{
    size_t i;
    for (i = 0u; i < (size_t){P}_UPPER_NSTATES; ++i) {{
        xi[i] = (double)s->xi[i];
    }}
}}
/* tests only: overwrite the state (e.g. a corrupted NaN state for the OVERFLOW guard) */
void sil_upper_set_state({p}_upper_instance *s, const double *xi)
{{
    size_t i;
    for (i = 0u; i < (size_t){P}_UPPER_NSTATES; ++i) {{
        s->xi[i] = ({p}_real)xi[i];
    }}
}}

/* in: n x 2 (stroke, body velocity); out: n i_ref; status: n */
void sil_upper_run({p}_upper_instance *s, const double *in, double *out, unsigned int *status, size_t n)
{{
    size_t k;
    for (k = 0u; k < n; ++k) {{
        out[k] = (double){p}_upper_step(s, ({p}_real)in[2u * k], ({p}_real)in[2u * k + 1u]);
        status[k] = s->status;
    }}
}}

/* in: n x 2 (i_ref, i_meas); out: n U */
void sil_current_run({p}_current_instance *s, const double *in, double *out, unsigned int *status, size_t n)
{{
    size_t k;
    for (k = 0u; k < n; ++k) {{
        out[k] = (double){p}_current_step(s, ({p}_real)in[2u * k], ({p}_real)in[2u * k + 1u]);
        status[k] = s->status;
    }}
}}

/* as sil_ctrl_run, and the held i_ref of each step (A) */
void sil_ctrl_run_i_ref({p}_ctrl_instance *s, const double *in, double *out, double *i_ref, unsigned int *status, size_t n)
{{
    size_t k;
    for (k = 0u; k < n; ++k) {{
        out[k] = (double){p}_ctrl_step(s, ({p}_real)in[3u * k], ({p}_real)in[3u * k + 1u],
                                       ({p}_real)in[3u * k + 2u]);
        i_ref[k] = (double)s->i_ref;
        status[k] = s->upper.status | (s->current.status << 8);
    }}
}}

/* in: n x 3 (stroke, body velocity, i_meas); out: n U; status: upper | current << 8 */
void sil_ctrl_run({p}_ctrl_instance *s, const double *in, double *out, unsigned int *status, size_t n)
{{
    size_t k;
    for (k = 0u; k < n; ++k) {{
        out[k] = (double){p}_ctrl_step(s, ({p}_real)in[3u * k], ({p}_real)in[3u * k + 1u],
                                       ({p}_real)in[3u * k + 2u]);
        status[k] = s->upper.status | (s->current.status << 8);
    }}
}}
"""


def driver_source(prefix: str) -> str:
    """C ``main`` of the file-fed test driver: ``driver BLOCK IN OUT`` with BLOCK upper|current|ctrl.

    IN holds n rows of 2 (upper, current) or 3 (ctrl) doubles; OUT receives n rows of
    (output, status) doubles. No allocation beyond fixed buffers processed in chunks.
    """
    p = prefix
    return f"""/* SIL test driver (not part of the product). */
#include <stdio.h>
#include <string.h>
#include "{p}_ctrl.h"

void sil_upper_run({p}_upper_instance *s, const double *in, double *out, unsigned int *status, size_t n);
void sil_current_run({p}_current_instance *s, const double *in, double *out, unsigned int *status, size_t n);
void sil_ctrl_run({p}_ctrl_instance *s, const double *in, double *out, unsigned int *status, size_t n);

#define CHUNK 4096u

int main(int argc, char **argv)
{{
    static double in[3u * CHUNK];
    static double out[CHUNK];
    static double rec[2u * CHUNK];
    static unsigned int status[CHUNK];
    {p}_upper_instance up;
    {p}_current_instance cur;
    {p}_ctrl_instance ctl;
    size_t width, n, k;
    int block;
    FILE *fi;
    FILE *fo;
    if (argc != 4) {{
        fprintf(stderr, "usage: %s upper|current|ctrl IN OUT\\n", argv[0]);
        return 2;
    }}
    block = strcmp(argv[1], "upper") == 0 ? 0 : strcmp(argv[1], "current") == 0 ? 1 : 2;
    width = block == 2 ? 3u : 2u;
    fi = fopen(argv[2], "rb");
    fo = fopen(argv[3], "wb");
    if (fi == NULL || fo == NULL) {{
        fprintf(stderr, "cannot open files\\n");
        return 2;
    }}
    {p}_upper_init(&up);
    {p}_current_init(&cur);
    {p}_ctrl_init(&ctl);
    while ((n = fread(in, sizeof(double) * width, CHUNK, fi)) > 0u) {{
        if (block == 0) {{
            sil_upper_run(&up, in, out, status, n);
        }} else if (block == 1) {{
            sil_current_run(&cur, in, out, status, n);
        }} else {{
            sil_ctrl_run(&ctl, in, out, status, n);
        }}
        for (k = 0u; k < n; ++k) {{
            rec[2u * k] = out[k];
            rec[2u * k + 1u] = (double)status[k];
        }}
        if (fwrite(rec, sizeof(double) * 2u, n, fo) != n) {{
            return 3;
        }}
    }}
    fclose(fi);
    fclose(fo);
    return 0;
}}
"""


def _prefix_of(files: dict[str, bytes]) -> str:
    for name in files:
        if name.endswith("_ctrl.h"):
            return name[:-len("_ctrl.h")]
    raise SilError("no <prefix>_ctrl.h among the files: not a float/double emission")


def _build_dir(files: dict[str, bytes], key: str) -> Path:
    """Cache folder keyed by the sources, the shim/driver text, the compiler and the flags."""
    h = hashlib.sha256(key.encode())
    prefix = _prefix_of(files)
    h.update(shim_source(prefix).encode() + driver_source(prefix).encode())
    for name in sorted(files):
        h.update(name.encode() + b"\0" + files[name] + b"\0")
    return _cache_root() / h.hexdigest()[:24]


def _run_cc(cmd: list[str], cwd: Path) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0 or proc.stderr.strip():
        raise SilError(f"{' '.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr.strip()}")


def _prepare(files: dict[str, bytes], compiler: str, flags: tuple[str, ...], kind: str) -> tuple[Path, str, list[str], Path]:
    """(cache folder, compiler path, source names, private source folder of this process)."""
    cc = find_compiler(compiler)
    prefix = _prefix_of(files)
    d = _build_dir(files, f"{kind}|{compiler}|{' '.join(flags)}")
    d.mkdir(parents=True, exist_ok=True)
    src = Path(tempfile.mkdtemp(prefix="src.", dir=d))  # private: parallel workers never share files
    for name, data in files.items():
        if name.endswith((".c", ".h")):
            (src / name).write_bytes(data)
    (src / "sil_shim.c").write_text(shim_source(prefix))
    if kind == "driver":
        (src / "sil_driver.c").write_text(driver_source(prefix))
    sources = sorted(n.name for n in src.glob("*.c"))
    return d, cc, sources, src


def compile_library(files: dict[str, bytes], compiler: str = "gcc", *, opt: str = "-O2",
                    extra_flags: tuple[str, ...] = ()) -> Path:
    """Shared library of the emitted C (+ shim) built with the strict flags; cached by content.

    Raises SilError if the compiler is missing or emits any diagnostic.
    """
    flags = STRICT_FLAGS + (opt, "-fPIC") + tuple(extra_flags)
    lib = _build_dir(files, f"lib|{compiler}|{' '.join(flags)}") / "libsil.so"
    if not lib.exists():
        d, cc, sources, src = _prepare(files, compiler, flags, "lib")
        try:
            _run_cc([cc, *flags, "-shared", "-o", "libsil.so", *sources], src)
            os.replace(src / "libsil.so", lib)
        finally:
            shutil.rmtree(src, ignore_errors=True)
    return lib


def compile_driver(files: dict[str, bytes], compiler: str = "gcc", *, sanitize: bool = True,
                   opt: str = "-O1") -> Path:
    """The file-fed driver executable (sanitized by default)."""
    flags = STRICT_FLAGS + (opt,) + (SANITIZE_FLAGS if sanitize else ())
    exe = _build_dir(files, f"driver|{compiler}|{' '.join(flags)}") / "sil_driver"
    if not exe.exists():
        d, cc, sources, src = _prepare(files, compiler, flags, "driver")
        try:
            _run_cc([cc, *flags, "-o", "sil_driver", *sources], src)
            os.replace(src / "sil_driver", exe)
        finally:
            shutil.rmtree(src, ignore_errors=True)
    return exe


def run_driver(exe: Path, block: str, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run the driver on ``inputs`` (n, 2|3); returns (outputs (n,), status (n,) int).

    Raises SilError on a non-zero exit or any output on stderr (a sanitizer report)."""
    inputs = np.ascontiguousarray(inputs, dtype="<f8")
    with tempfile.TemporaryDirectory() as td:
        fin, fout = Path(td) / "in.bin", Path(td) / "out.bin"
        fin.write_bytes(inputs.tobytes())
        env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:halt_on_error=1",
                   UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
        proc = subprocess.run([str(exe), block, str(fin), str(fout)], capture_output=True, text=True, env=env)
        if proc.returncode != 0 or proc.stderr.strip():
            raise SilError(f"driver {block} exit {proc.returncode}: {proc.stderr.strip()[:4000]}")
        rec = np.frombuffer(fout.read_bytes(), dtype="<f8").reshape(-1, 2)
    return rec[:, 0].copy(), rec[:, 1].astype(int)


# ---- ctypes wrappers ---------------------------------------------------------------------------

_dp = ctypes.POINTER(ctypes.c_double)
_up = ctypes.POINTER(ctypes.c_uint)


def _ptr(a: np.ndarray, t):
    return a.ctypes.data_as(t)


class SilLibrary:
    """A compiled emission loaded with ctypes; makes :class:`SilUpper`, :class:`SilLower`,
    :class:`SilTwoLayer` instances (each owns its C instance struct)."""

    def __init__(self, path: Path, prefix: str, precision: str, ts_upper: float, ts_lower: float,
                 nk: int):
        self.path = Path(path)
        self.nk = nk
        self.prefix = prefix
        self.precision = precision
        self.ts_upper, self.ts_lower = ts_upper, ts_lower
        self.real = ctypes.c_float if precision == "float" else ctypes.c_double
        lib = ctypes.CDLL(str(path))
        self.lib = lib
        R = self.real
        vp = ctypes.c_void_p
        for blk, nin in (("upper", 2), ("current", 2), ("ctrl", 3)):
            for fn in ("init", "reset"):
                f = getattr(lib, f"{prefix}_{blk}_{fn}")
                f.argtypes, f.restype = [vp], None
            f = getattr(lib, f"{prefix}_{blk}_step")
            f.argtypes, f.restype = [vp] + [R] * nin, R
            f = getattr(lib, f"sil_{blk}_size")
            f.argtypes, f.restype = [], ctypes.c_size_t
            f = getattr(lib, f"sil_{blk}_run")
            f.argtypes, f.restype = [vp, _dp, _dp, _up, ctypes.c_size_t], None
        for name in ("sil_upper_status", "sil_upper_faults", "sil_current_status", "sil_current_faults"):
            f = getattr(lib, name)
            f.argtypes, f.restype = [vp], ctypes.c_uint
        lib.sil_current_sigma.argtypes, lib.sil_current_sigma.restype = [vp], ctypes.c_double
        lib.sil_upper_state.argtypes, lib.sil_upper_state.restype = [vp, _dp], None
        lib.sil_upper_set_state.argtypes, lib.sil_upper_set_state.restype = [vp, _dp], None
        lib.sil_ctrl_run_i_ref.argtypes = [vp, _dp, _dp, _dp, _up, ctypes.c_size_t]
        lib.sil_ctrl_run_i_ref.restype = None
        f = getattr(lib, f"{prefix}_upper_applied")
        f.argtypes, f.restype = [vp, R], None
        self.u_max = None   # set by load(): the supply limit as the C clamps to it (V)
        self.anti_windup = None  # set by load(): the emitted UpperAntiWindup

    def upper(self) -> "SilUpper":
        return SilUpper(self)

    def lower(self) -> "SilLower":
        return SilLower(self)

    def two_layer(self) -> "SilTwoLayer":
        return SilTwoLayer(self)


class _Block:
    block = ""
    nin = 2

    def __init__(self, L: SilLibrary):
        self.L = L
        size = getattr(L.lib, f"sil_{self.block}_size")()
        self._buf = ctypes.create_string_buffer(max(int(size), 8) + 16)
        # 16-byte aligned pointer inside the buffer
        addr = ctypes.addressof(self._buf)
        self._p = ctypes.c_void_p(addr + (-addr) % 16)
        self._step = getattr(L.lib, f"{L.prefix}_{self.block}_step")
        getattr(L.lib, f"{L.prefix}_{self.block}_init")(self._p)

    def reset(self) -> None:
        getattr(self.L.lib, f"{self.L.prefix}_{self.block}_reset")(self._p)

    @property
    def c_step(self) -> tuple[int, int, str]:
        """(address of ``<prefix>_<block>_step``, address of this instance, precision): lets the C
        engine of :func:`codegen.simulate.simulate` call the step itself (same calls as ``step``)."""
        return ctypes.cast(self._step, ctypes.c_void_p).value, self._p.value, self.L.precision

    def run(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step through ``inputs`` (n, nin) in one C call (no reset): (outputs (n,), status (n,))."""
        x = np.ascontiguousarray(inputs, float).reshape(-1, self.nin)
        out = np.empty(x.shape[0])
        st = np.empty(x.shape[0], dtype=np.uintc)
        getattr(self.L.lib, f"sil_{self.block}_run")(self._p, _ptr(x, _dp), _ptr(out, _dp), _ptr(st, _up),
                                                     x.shape[0])
        return out, st.astype(int)


class SilUpper(_Block):
    """Generated upper controller: ``step(y) -> i_ref`` (A) at ``ts`` = ts_upper."""

    block = "upper"

    def __init__(self, L: SilLibrary):
        super().__init__(L)
        self.ts = L.ts_upper

    def step(self, y) -> float:
        return float(self._step(self._p, float(y[0]), float(y[1])))

    # False: the simulator does not report supply saturation to this block (as the CAN ECU node,
    # whose upper step conditions on its own i_ref limit only)
    report_applied = True

    def applied(self, i_applied: float) -> None:
        """``<prefix>_upper_applied``: the current actually applied in the last period (A)."""
        if self.report_applied:
            getattr(self.L.lib, f"{self.L.prefix}_upper_applied")(self._p, float(i_applied))

    @property
    def c_applied(self) -> int | None:
        """Address of ``<prefix>_upper_applied`` (the simulator's C engine calls it after a
        supply-saturated upper period, as ``<prefix>_ctrl_step`` does); None when not reported."""
        if not self.report_applied:
            return None
        return ctypes.cast(getattr(self.L.lib, f"{self.L.prefix}_upper_applied"), ctypes.c_void_p).value

    @property
    def c_state(self) -> tuple[int, int]:
        """(address of the shim's ``sil_upper_state``, number of states): lets the simulator's C
        engine record max |xi| of the generated controller."""
        return ctypes.cast(self.L.lib.sil_upper_state, ctypes.c_void_p).value, self.L.nk

    @property
    def anti_windup(self):
        """The emitted design's conditioning (guaranteed state bound), if known."""
        return self.L.anti_windup

    def set_state(self, xi) -> None:
        buf = np.ascontiguousarray(xi, float).reshape(self.L.nk)
        self.L.lib.sil_upper_set_state(self._p, _ptr(buf, _dp))

    @property
    def status(self) -> int:
        return int(self.L.lib.sil_upper_status(self._p))

    @property
    def faults(self) -> int:
        return int(self.L.lib.sil_upper_faults(self._p))

    @property
    def xi(self) -> np.ndarray:
        buf = np.zeros(self.L.nk)
        self.L.lib.sil_upper_state(self._p, _ptr(buf, _dp))
        return buf


class SilLower(_Block):
    """Generated current loop: ``step(i_ref, i_meas) -> U`` (V) at ``ts`` = ts_lower."""

    block = "current"

    def __init__(self, L: SilLibrary):
        super().__init__(L)
        self.ts = L.ts_lower
        # the supply limit as the C clamps to it: the simulator's C engine reads |U| >= u_max as
        # "the current loop was supply-limited" (for the upper layer's anti-windup)
        self.u_max = L.u_max if L.u_max is not None else float("inf")

    def step(self, i_ref: float, i_meas: float) -> float:
        return float(self._step(self._p, float(i_ref), float(i_meas)))

    @property
    def status(self) -> int:
        return int(self.L.lib.sil_current_status(self._p))

    @property
    def faults(self) -> int:
        return int(self.L.lib.sil_current_faults(self._p))

    @property
    def sigma(self) -> float:
        return float(self.L.lib.sil_current_sigma(self._p))


class SilTwoLayer(_Block):
    """Generated two-layer step: ``step(y, i_meas) -> U`` (V) at ``ts`` = ts_lower."""

    block = "ctrl"
    nin = 3
    c_step = None  # three inputs: not the two-argument step the simulator's C engine calls

    def __init__(self, L: SilLibrary):
        super().__init__(L)
        self.ts = L.ts_lower

    def step(self, y, i_meas: float) -> float:
        return float(self._step(self._p, float(y[0]), float(y[1]), float(i_meas)))

    def run_i_ref(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`run`, with the held current reference of each step: (U, i_ref, status)."""
        x = np.ascontiguousarray(inputs, float).reshape(-1, 3)
        out, iref = np.empty(x.shape[0]), np.empty(x.shape[0])
        st = np.empty(x.shape[0], dtype=np.uintc)
        self.L.lib.sil_ctrl_run_i_ref(self._p, _ptr(x, _dp), _ptr(out, _dp), _ptr(iref, _dp),
                                      _ptr(st, _up), x.shape[0])
        return out, iref, st.astype(int)


def load(emission, compiler: str = "gcc", *, opt: str = "-O2") -> SilLibrary:
    """Compile (cached) and load a float/double :class:`~codegen.emit.Emission`."""
    if emission.precision not in ("float", "double"):
        raise SilError(f"SIL ctypes wrappers handle float/double, not {emission.precision}")
    path = compile_library(emission.files, compiler, opt=opt)
    dd = emission.discrete
    lib = SilLibrary(path, emission.prefix, emission.precision, dd.ts_upper, dd.ts_lower, dd.nk)
    u_max = float(dd.current_loop.u_max)
    lib.u_max = float(np.float32(u_max)) if emission.precision == "float" else u_max
    lib.anti_windup = dd.anti_windup
    return lib


def current_loop_float_bound(cl, i_ref, i_meas, sigma, unit_roundoff: float = 2.0 ** -24) -> np.ndarray:
    """Bound on |U_float - U_exact| (V) of the generated float current-loop step along a trajectory.

    First order in u = 2^-24 (as :func:`codegen.realize.float_error_bound`). Per step, with the
    exact trajectory (i_ref, i_meas, sigma before the step): the local error of
    u_unsat = -K1 i_meas - K2 sigma is <= gamma_4 (K1 |i_meas| + K2 |sigma|) =: d_u (two products,
    one sum, rounded coefficients and inputs); e = i_meas - i_ref has <= gamma_3 (|i_meas| + |i_ref|)
    =: d_e; the update sigma + TS (e + KAW (u_unsat - u)) adds <= gamma_5 (|sigma| + TS |e| +
    TS KAW |u_unsat - u|) =: d_s. The propagated integral error e_s enters u_unsat as -K2 e_s and
    the back-calculation term as s (-K2 e_s) with s in [0, 1] (u_unsat - clamp(u_unsat) is
    1-Lipschitz with slope 0 or 1), so e_s is multiplied by 1 - s TS KAW K2, which lies in [-1, 1]
    when TS KAW K2 <= 2 (checked): e_s[k+1] <= e_s[k] + TS (d_e + KAW d_u) + d_s. The clamp is
    1-Lipschitz: |dU[k]| <= K2 e_s[k] + d_u[k]. Open loop (i_meas given) the integral error only
    accumulates, so this bound grows linearly with time; in closed loop the loop contracts it.
    The factor 1.001 covers second-order terms.
    """
    u = unit_roundoff
    gam = lambda n: n * u / (1 - n * u)  # noqa: E731
    k1, k2 = (float(k) for k in cl.Kd)
    ts, kaw = float(cl.ts), float(cl.kaw_d)
    if cl.anti_windup == "back-calculation" and ts * kaw * k2 > 2:
        raise ValueError("bound needs TS KAW K2 <= 2")
    i_ref, i_meas, sigma = (np.asarray(a, float) for a in (i_ref, i_meas, sigma))
    u_unsat = -k1 * i_meas - k2 * sigma
    u_sat = np.clip(u_unsat, -cl.u_max, cl.u_max)
    d_u = gam(4) * (k1 * np.abs(i_meas) + k2 * np.abs(sigma))
    d_e = gam(3) * (np.abs(i_meas) + np.abs(i_ref))
    d_s = gam(5) * (np.abs(sigma) + ts * np.abs(i_meas - i_ref) + ts * kaw * np.abs(u_unsat - u_sat))
    inc = ts * (d_e + kaw * d_u) + d_s
    e_s = np.concatenate([[0.0], np.cumsum(inc)[:-1]])
    return 1.001 * (k2 * e_s + d_u)
