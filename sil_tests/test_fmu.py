"""The FMI 2.0 Co-Simulation FMU (codegen.fmu): validated by fmpy, simulated by fmpy on the 60 s
class-C road, outputs bit-identical to the SIL library of the same C.

The input sequence (stroke, body velocity, measured current at every current-loop sample) comes
from the closed loop of codegen.simulate with the float SIL library of S1 in the loop (as in
test_sil_closed_loop.py). The FMU is then driven open loop by ``fmpy.simulate_fmu`` with that
sequence as its input signal, and its outputs are compared with ``==`` against the SIL: for float,
codegen.sil's two-layer step (voltage, status) and upper step (i_ref, at every ratio-th sample,
held); for fixed32, the emission's C built with the SIL's flags and stepped through its own SI
conversions. fmpy interpolates a continuous input linearly, which at the sample instants
(time column = k * step, the times fmpy steps at) returns the sample itself: an input shifted by
a sample or blended between two would not be bit-identical.

The full 60 s (600 000 steps, ~20 s per FMU in fmpy's Python loop) is marked slow; the first 2 s
run in the default tier.
"""

from __future__ import annotations

import ctypes
import functools
import io
import re
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from codegen import params as P
from codegen import road as R
from codegen.cflags import STRICT
from silcommon import emission, library

try:
    import fmpy
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave
    from fmpy.model_description import read_build_description, read_model_description
    from fmpy.validation import validate_fmu
except ImportError:  # never skip: fail naming what to install
    fmpy = None

ROAD_S = 60.0


def require_fmpy():
    if fmpy is None:
        pytest.fail("fmpy is not installed: pip install fmpy (it is in the test extra)", pytrace=False)


@functools.lru_cache(maxsize=None)
def fmu(precision: str, scheme: str = "S1"):
    from codegen.fmu import build_fmu
    return build_fmu(emission(scheme, precision))


_WORK = Path(tempfile.mkdtemp(prefix="regen-fmu-tests-"))


def fmu_path(precision: str) -> Path:
    f = fmu(precision)
    p = _WORK / f.filename
    if not p.exists():
        p.write_bytes(f.data)
    return p


@functools.lru_cache(maxsize=None)
def road_sequence() -> np.ndarray:
    """(n, 3) stroke (m), body velocity (m/s), measured current (A) at every current-loop sample of
    the 60 s class-C road, closed loop with the float SIL library of S1."""
    from codegen.simulate import simulate
    L = library("S1", "float", "gcc")
    res = simulate(P.load(None), R.iso8608("C", 30.0, ROAD_S, seed=0), L.upper(), L.lower(), label="S1")
    assert res.engine == "c"
    st = res.states[:-1:res.substeps, :2]
    seq = np.column_stack([st, res.lower_i_meas])
    assert len(seq) == round(ROAD_S / emission("S1", "float").discrete.ts_lower)
    return np.ascontiguousarray(seq)


def sil_float(seq: np.ndarray) -> dict[str, np.ndarray]:
    """The SIL library (codegen.sil) on ``seq``: voltage, held i_ref and status of the two-layer
    step (its i_ref: the upper step's, which after a supply-limited period has been told the
    applied current -- the anti-windup -- so it is not the upper block run alone)."""
    L = library("S1", "float", "gcc")
    u, i_ref, status = L.two_layer().run_i_ref(seq)
    return {"voltage": u, "i_ref": i_ref, "status": status, "faults": np.bitwise_or.accumulate(status)}


FIXED_SHIM = """/* test shim: the two-layer step through the emission's SI conversions, over arrays */
#include <stddef.h>
#include "{p}_si.h"

size_t ref_size(void) {{ return sizeof({p}_ctrl_instance); }}

void ref_run({p}_ctrl_instance *s, const double *in, double *u, double *i_ref, unsigned int *status, size_t n)
{{
    size_t k;
    {p}_ctrl_init(s);
    for (k = 0u; k < n; ++k) {{
        u[k] = {p}_voltage_to_si({p}_ctrl_step(s, {p}_stroke_from_si(in[3u * k]),
                                 {p}_body_velocity_from_si(in[3u * k + 1u]), {p}_i_meas_from_si(in[3u * k + 2u])));
        i_ref[k] = {p}_i_ref_to_si(s->i_ref);
        status[k] = s->upper.status | (s->current.status << 8u);
    }}
}}
"""


@functools.lru_cache(maxsize=None)
def fixed_library(precision: str):
    """The fixed-point emission's C (+ FIXED_SHIM) as a shared library, built with the SIL's flags
    (codegen.sil.compile_library: STRICT, -O2, -fPIC)."""
    em = emission("S1", precision)
    d = Path(tempfile.mkdtemp(prefix="src.", dir=_WORK))
    for name, data in em.files.items():
        if name.endswith((".c", ".h")) and "/" not in name:
            (d / name).write_bytes(data)
    (d / "ref_shim.c").write_text(FIXED_SHIM.format(p=em.prefix))
    cc = shutil.which("gcc")
    if cc is None:
        pytest.fail("gcc not found: apt-get install gcc", pytrace=False)
    cmd = [cc, *STRICT, "-O2", "-fPIC", "-shared", "-o", "libref.so", *sorted(p.name for p in d.glob("*.c"))]
    proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr
    lib = ctypes.CDLL(str(d / "libref.so"))
    lib.ref_size.restype = ctypes.c_size_t
    dp = ctypes.POINTER(ctypes.c_double)
    lib.ref_run.argtypes = [ctypes.c_void_p, dp, dp, dp, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t]
    return lib


def sil_fixed(precision: str, seq: np.ndarray) -> dict[str, np.ndarray]:
    lib = fixed_library(precision)
    n = len(seq)
    buf = ctypes.create_string_buffer(int(lib.ref_size()) + 16)
    x = np.ascontiguousarray(seq, float)
    u, i_ref = np.empty(n), np.empty(n)
    st = np.empty(n, dtype=np.uintc)
    dp = ctypes.POINTER(ctypes.c_double)
    lib.ref_run(buf, x.ctypes.data_as(dp), u.ctypes.data_as(dp), i_ref.ctypes.data_as(dp),
                st.ctypes.data_as(ctypes.POINTER(ctypes.c_uint)), n)
    status = st.astype(int)
    return {"voltage": u, "i_ref": i_ref, "status": status, "faults": np.bitwise_or.accumulate(status)}


def simulate_fmu_on(precision: str, seq: np.ndarray):
    """fmpy.simulate_fmu of the FMU with ``seq`` as input signal; rows 1.. are the outputs after
    each communication step (row 0: before the first)."""
    h = fmu(precision).step_size
    n = len(seq)
    sig = np.zeros(n, dtype=[("time", np.float64), ("stroke", np.float64), ("body_velocity", np.float64),
                             ("i_meas", np.float64)])
    sig["time"] = np.arange(n) * h  # the communication points fmpy steps at: start + k * step
    sig["stroke"], sig["body_velocity"], sig["i_meas"] = seq[:, 0], seq[:, 1], seq[:, 2]
    res = fmpy.simulate_fmu(str(fmu_path(precision)), start_time=0.0, stop_time=n * h, step_size=h,
                            output_interval=h, input=sig, output=["voltage", "i_ref", "status", "faults"],
                            validate=False)
    assert len(res) == n + 1, (len(res), n)
    return res


@pytest.mark.parametrize("precision", ["float", "double", "fixed16", "fixed32"])
def test_fmpy_validate_reports_nothing(precision):
    require_fmpy()
    path = fmu_path(precision)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True)
    f = fmu(precision)
    dd = emission("S1", precision).discrete
    assert md.fmiVersion == "2.0" and md.guid == f.guid
    assert md.coSimulation is not None and md.modelExchange is None
    assert md.coSimulation.modelIdentifier == f.model_identifier
    assert float(md.defaultExperiment.stepSize) == dd.ts_lower == 1.0 / P.load(None).sampling.rate_lower
    got = {v.name: (v.causality, v.type, v.unit) for v in md.modelVariables}
    assert got == {"stroke": ("input", "Real", "m"), "body_velocity": ("input", "Real", "m/s"),
                   "i_meas": ("input", "Real", "A"), "voltage": ("output", "Real", "V"),
                   "i_ref": ("output", "Real", "A"), "status": ("output", "Integer", None),
                   "faults": ("output", "Integer", None)}
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        assert f"binaries/linux64/{f.model_identifier}.so" in names
        # the sources the modelDescription lists are all inside
        srcs = md.buildConfigurations[0].sourceFileSets[0].sourceFiles  # <SourceFiles> of FMI 2.0
        assert srcs and all(f"sources/{s}" in names for s in srcs)
        with tempfile.TemporaryDirectory() as td:
            (Path(td) / "buildDescription.xml").write_bytes(zf.read("sources/buildDescription.xml"))
            # the FMI 3.0 build-description schema fmpy ships (FMI 2.0.4 uses the same file)
            bc = read_build_description(str(Path(td) / "buildDescription.xml"), validate=True)
    assert [c.modelIdentifier for c in bc] == [f.model_identifier]
    assert sorted(bc[0].sourceFileSets[0].sourceFiles) == sorted(srcs)


def test_same_inputs_give_the_same_fmu_bytes():
    from codegen.fmu import build_fmu
    a, b = fmu("float"), build_fmu(emission("S1", "float"))
    assert a.data == b.data and a.guid == b.guid
    assert fmu("fixed32").guid != a.guid and fmu("double").guid != a.guid
    with zipfile.ZipFile(io.BytesIO(a.data)) as zf:
        infos = zf.infolist()
        assert [i.filename for i in infos] == sorted(i.filename for i in infos)
        assert {i.date_time for i in infos} == {(1980, 1, 1, 0, 0, 0)}
        so = zf.read(f"binaries/linux64/{a.model_identifier}.so")
    assert a.guid.encode() in so  # the binary checks the GUID it was built for


def test_binary_exports_fmi2_cosimulation_api_and_allocates_nothing_itself():
    """Every fmi2 function of the common and Co-Simulation API is exported (names from fmpy's own
    copy of fmi2Functions.h); the binary imports no malloc/calloc/free: instance memory can only
    come from the importer's callbacks."""
    require_fmpy()
    if shutil.which("nm") is None:
        pytest.fail("nm not found: apt-get install binutils", pytrace=False)
    hdr = (Path(fmpy.__file__).parent / "c-code" / "fmi2Functions.h").read_text()
    me_only = {"fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
               "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives",
               "fmi2GetEventIndicators", "fmi2GetContinuousStates", "fmi2GetNominalsOfContinuousStates"}
    wanted = set(re.findall(r"FMI2_Export\s+\w+TYPE\s+(fmi2\w+);", hdr)) - me_only
    assert len(wanted) == 34  # 44 declared, 10 of them Model Exchange only
    f = fmu("float")
    with tempfile.TemporaryDirectory() as td:
        so = Path(td) / "m.so"
        with zipfile.ZipFile(io.BytesIO(f.data)) as zf:
            so.write_bytes(zf.read(f"binaries/linux64/{f.model_identifier}.so"))
        defined = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True).stdout
        undef = subprocess.run(["nm", "-D", "--undefined-only", str(so)], capture_output=True, text=True).stdout
    exported = {line.split()[-1] for line in defined.splitlines() if line.strip()}
    assert wanted <= exported, sorted(wanted - exported)
    imported = {line.split()[-1].split("@")[0] for line in undef.splitlines() if line.strip()}
    assert not imported & {"malloc", "calloc", "realloc", "free"}, imported


@pytest.mark.parametrize("precision", ["float", "fixed32"])
@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_sources_build_against_fmpy_headers(compiler, precision):
    """sources/ builds on its own, warning-free under the strict flags with gcc and clang, with
    another copy of the FMI headers (fmpy's)."""
    require_fmpy()
    if shutil.which(compiler) is None:
        pytest.fail(f"{compiler} not found: apt-get install {compiler}", pytrace=False)
    f = fmu(precision)
    c_dir = Path(fmpy.__file__).parent / "c-code"
    with tempfile.TemporaryDirectory() as td:
        with zipfile.ZipFile(io.BytesIO(f.data)) as zf:
            for n in zf.namelist():
                if n.startswith("sources/"):
                    (Path(td) / Path(n).name).write_bytes(zf.read(n))
        srcs = sorted(p.name for p in Path(td).glob("*.c"))
        proc = subprocess.run([compiler, *STRICT, "-O2", "-fPIC", "-shared", "-I", str(c_dir), "-o", "x.so", *srcs],
                              cwd=td, capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr


class _CountingAllocator:
    """fmi2 callbacks that record every block the FMU allocates and frees."""

    def __init__(self):
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        self.libc = ctypes.CDLL(None)
        self.libc.calloc.restype, self.libc.calloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t, ctypes.c_size_t]
        self.libc.free.argtypes = [ctypes.c_void_p]
        self.live: set[int] = set()
        self.allocated = 0
        self.messages: list[str] = []

        def alloc(nobj, size):
            p = self.libc.calloc(nobj, size)
            self.live.add(p)
            self.allocated += 1
            return p

        def release(p):
            if p:
                self.live.discard(p)
                self.libc.free(p)

        def log(env, name, status, category, message):
            self.messages.append(message.decode())

        self.cb = fmi2CallbackFunctions()
        self.cb.logger = fmi2CallbackLoggerTYPE(log)
        self.cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(alloc)
        self.cb.freeMemory = fmi2CallbackFreeMemoryTYPE(release)
        from fmpy.logging import addLoggerProxy
        addLoggerProxy(ctypes.byref(self.cb))  # formats the printf-style message in C, as fmpy does


def _slave(precision: str, alloc: _CountingAllocator | None = None):
    f = fmu(precision)
    unzip = Path(tempfile.mkdtemp(dir=_WORK))
    with zipfile.ZipFile(io.BytesIO(f.data)) as zf:
        zf.extractall(unzip)
    md = read_model_description(str(unzip))
    s = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=f.model_identifier,
                  instanceName="corner_fl")
    s.instantiate(callbacks=alloc.cb if alloc else None)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    return s


def test_step_sizes_memory_and_nan_input():
    """A step of m periods runs m samples (inputs held); any other step size is an error; memory
    comes from the callbacks and is all returned; a NaN input gives 0 V and status NONFINITE."""
    require_fmpy()
    h = fmu("float").step_size
    seq = road_sequence()[:40]
    alloc = _CountingAllocator()
    a, b = _slave("float", alloc), _slave("float")
    assert alloc.allocated >= 1 and alloc.live
    for k in range(10):  # b: ten single steps with the same held input
        b.setReal([0, 1, 2], list(seq[0]))
        b.doStep(k * h, h)
    a.setReal([0, 1, 2], list(seq[0]))
    a.doStep(0.0, 10 * h)
    assert a.getReal([3, 4]) == b.getReal([3, 4]) and a.getInteger([5, 6]) == b.getInteger([5, 6])
    ref = sil_float(np.repeat(seq[:1], 10, axis=0))
    assert a.getReal([3, 4]) == [ref["voltage"][-1], ref["i_ref"][-1]]
    for bad in (1.5 * h, 0.4 * h, -h, 0.0, float("nan")):
        with pytest.raises(FMICallException, match="error"):
            a.doStep(10 * h, bad)
        assert any("integer multiple" in m for m in alloc.messages)
    a.setReal([0], [float("nan")])
    a.doStep(10 * h, h)
    v, i = a.getReal([3, 4])
    status, faults = a.getInteger([5, 6])
    assert v == 0.0 and status & 1 and faults & 1  # NONFINITE (regen_s1_types.h) in the upper bits
    a.reset()  # back to instantiated: state, outputs and faults cleared
    assert a.getReal([3, 4]) == [0.0, 0.0] and a.getInteger([5, 6]) == [0, 0]
    a.freeInstance()
    b.terminate()
    b.freeInstance()
    assert not alloc.live, f"{len(alloc.live)} blocks not freed"


@pytest.mark.parametrize("precision", ["float", "fixed32"])
@pytest.mark.parametrize("seconds", [2.0, pytest.param(ROAD_S, marks=pytest.mark.slow)])
def test_fmpy_simulation_bit_identical_to_sil_on_class_c_road(precision, seconds):
    require_fmpy()
    seq = road_sequence()
    seq = seq[: int(round(seconds / fmu(precision).step_size))]
    res = simulate_fmu_on(precision, seq)
    ref = sil_float(seq) if precision == "float" else sil_fixed(precision, seq)
    assert np.max(np.abs(ref["voltage"])) > 1.0 and np.max(np.abs(ref["i_ref"])) > 0.1  # the road excites it
    assert res["time"][-1] == pytest.approx(seconds, abs=1e-9)
    for name in ("voltage", "i_ref", "status", "faults"):
        got, want = res[name][1:], ref[name]
        bad = np.flatnonzero(got != want)
        assert bad.size == 0, (f"{name}: {bad.size} of {len(want)} samples differ, first at "
                               f"{bad[0]}: {got[bad[0]]!r} vs {want[bad[0]]!r}")
    # the comparison is sharp: the other precision's C differs from this one on this road
    other = sil_fixed("fixed32", seq) if precision == "float" else sil_float(seq)
    assert np.any(other["voltage"] != res["voltage"][1:])
