"""The FMI 3.0 Co-Simulation FMU (``build_fmu(..., fmi_version="3.0")``, ``gen-controller fmu
--fmi-version 3``): validated by fmpy, simulated by fmpy on the 60 s class-C road, outputs
bit-identical to the SIL library of the same C.

The input sequence and the SIL references are those of test_fmu.py (the FMI 2.0 tests): the
float SIL library of S1 in the closed loop of codegen.simulate gives stroke, body velocity and
measured current at every current-loop sample; the reference outputs are codegen.sil's two-layer
step (float) or the emission's C through its SI conversions built with the SIL's flags (fixed32).
fmpy drives the FMU open loop with that sequence. The full 60 s is slow-tier; 2 s run by default.
"""

from __future__ import annotations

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

import test_fmu as fmi2tests  # the FMI 2.0 tests: input sequence and SIL references
from codegen import params as P
from codegen.cflags import STRICT
from silcommon import emission

try:
    import fmpy
    from fmpy.fmi3 import FMU3Slave
    from fmpy.model_description import read_build_description, read_model_description
    from fmpy.validation import validate_fmu
except ImportError:  # never skip: fail naming what to install
    fmpy = None

ROAD_S = fmi2tests.ROAD_S


def require_fmpy():
    if fmpy is None:
        pytest.fail("fmpy is not installed: pip install fmpy (it is in the test extra)", pytrace=False)


@functools.lru_cache(maxsize=None)
def fmu(precision: str):
    from codegen.fmu import build_fmu
    return build_fmu(emission("S1", precision), fmi_version="3.0")


_WORK = Path(tempfile.mkdtemp(prefix="regen-fmu3-tests-"))


def fmu_path(precision: str) -> Path:
    f = fmu(precision)
    p = _WORK / f.filename
    if not p.exists():
        p.write_bytes(f.data)
    return p


@pytest.mark.parametrize("precision", ["float", "double", "fixed16", "fixed32"])
def test_fmpy_validate_reports_nothing(precision):
    require_fmpy()
    path = fmu_path(precision)
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True)
    f = fmu(precision)
    dd = emission("S1", precision).discrete
    assert md.fmiVersion == "3.0" and md.guid == f.guid  # fmpy reads instantiationToken as guid
    assert md.coSimulation is not None and md.modelExchange is None and md.scheduledExecution is None
    assert md.coSimulation.modelIdentifier == f.model_identifier
    assert float(md.defaultExperiment.stepSize) == dd.ts_lower == 1.0 / P.load(None).sampling.rate_lower
    got = {v.name: (v.causality, v.type, v.unit, v.valueReference) for v in md.modelVariables}
    assert got == {"time": ("independent", "Float64", "s", 7),
                   "stroke": ("input", "Float64", "m", 0), "body_velocity": ("input", "Float64", "m/s", 1),
                   "i_meas": ("input", "Float64", "A", 2), "voltage": ("output", "Float64", "V", 3),
                   "i_ref": ("output", "Float64", "A", 4), "status": ("output", "Int32", None, 5),
                   "faults": ("output", "Int32", None, 6)}
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        assert f"binaries/x86_64-linux/{f.model_identifier}.so" in names
        assert not any(n.startswith("binaries/linux64/") for n in names)
        lic = zf.read("documentation/licenses/fmi3-headers-LICENSE.txt").decode()
        assert "2-Clause BSD License" in lic and "Modelica Association Project" in lic
        with tempfile.TemporaryDirectory() as td:
            (Path(td) / "buildDescription.xml").write_bytes(zf.read("sources/buildDescription.xml"))
            bc = read_build_description(str(Path(td) / "buildDescription.xml"), validate=True)
    assert [c.modelIdentifier for c in bc] == [f.model_identifier]
    srcs = bc[0].sourceFileSets[0].sourceFiles
    assert f"{f.model_identifier}_fmi3.c" in srcs and all(f"sources/{s}" in names for s in srcs)


def test_same_inputs_give_the_same_fmu_bytes_and_versions_differ():
    from codegen.fmu import build_fmu
    a, b = fmu("float"), build_fmu(emission("S1", "float"), fmi_version="3.0")
    assert a.data == b.data and a.guid == b.guid and a.fmi_version == "3.0"
    two = fmi2tests.fmu("float")
    assert two.guid != a.guid and two.fmi_version == "2.0"
    assert a.manifest()["fmi_version"] == "3.0" and a.manifest()["platforms"] == ["x86_64-linux"]


def test_binary_exports_every_fmi3_function():
    """Every function fmpy's copy of fmi3Functions.h declares is exported (fmpy binds them all)."""
    require_fmpy()
    if shutil.which("nm") is None:
        pytest.fail("nm not found: apt-get install binutils", pytrace=False)
    hdr = (Path(fmpy.__file__).parent / "c-code" / "fmi3Functions.h").read_text()
    wanted = set(re.findall(r"^FMI3_Export\s+\w+TYPE\s+(fmi3\w+);", hdr, re.M))
    assert len(wanted) == 75  # the 81 "FMI3_Export" lines less the 6 of its own #define
    f = fmu("fixed32")
    with tempfile.TemporaryDirectory() as td:
        so = Path(td) / "m.so"
        with zipfile.ZipFile(io.BytesIO(f.data)) as zf:
            so.write_bytes(zf.read(f"binaries/x86_64-linux/{f.model_identifier}.so"))
        defined = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True).stdout
    exported = {line.split()[-1] for line in defined.splitlines() if line.strip()}
    assert wanted <= exported, sorted(wanted - exported)


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
def test_sources_build_against_fmpy_headers(compiler):
    """sources/ builds on its own, warning-free under the strict flags, with fmpy's FMI 3.0 headers."""
    require_fmpy()
    if shutil.which(compiler) is None:
        pytest.fail(f"{compiler} not found: apt-get install {compiler}", pytrace=False)
    for precision in ("float", "fixed16"):
        f = fmu(precision)
        with tempfile.TemporaryDirectory() as td:
            with zipfile.ZipFile(io.BytesIO(f.data)) as zf:
                for n in zf.namelist():
                    if n.startswith("sources/"):
                        (Path(td) / Path(n).name).write_bytes(zf.read(n))
            srcs = sorted(p.name for p in Path(td).glob("*.c"))
            proc = subprocess.run([compiler, *STRICT, "-O2", "-fPIC", "-shared", "-I",
                                   str(Path(fmpy.__file__).parent / "c-code"), "-o", "x.so", *srcs],
                                  cwd=td, capture_output=True, text=True)
        assert proc.returncode == 0 and not proc.stderr.strip(), (precision, proc.stderr)


def _slave(precision: str, messages: list):
    f = fmu(precision)
    unzip = Path(tempfile.mkdtemp(dir=_WORK))
    with zipfile.ZipFile(io.BytesIO(f.data)) as zf:
        zf.extractall(unzip)
    md = read_model_description(str(unzip))
    s = FMU3Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=f.model_identifier,
                  instanceName="corner_fl")

    def log(env, status, category, message):
        messages.append(message.decode())

    s.instantiate(logMessage=log)
    s.enterInitializationMode(startTime=0.0)
    s.exitInitializationMode()
    return s


def test_step_sizes_nan_input_and_reset():
    """A step of m periods runs m samples (inputs held); any other step size is an error; a NaN
    input gives 0 V and status NONFINITE; reset clears state and outputs; time is reported."""
    require_fmpy()
    from fmpy.fmi1 import FMICallException
    h = fmu("float").step_size
    seq = fmi2tests.road_sequence()[:40]
    msgs: list[str] = []
    a, b = _slave("float", msgs), _slave("float", msgs)
    for k in range(10):
        b.setFloat64([0, 1, 2], list(seq[0]))
        b.doStep(k * h, h)
    a.setFloat64([0, 1, 2], list(seq[0]))
    a.doStep(0.0, 10 * h)
    assert a.getFloat64([3, 4]) == b.getFloat64([3, 4]) and a.getInt32([5, 6]) == b.getInt32([5, 6])
    ref = fmi2tests.sil_float(np.repeat(seq[:1], 10, axis=0))
    assert a.getFloat64([3, 4]) == [ref["voltage"][-1], ref["i_ref"][-1]]
    assert a.getFloat64([7]) == [10 * h]
    for bad in (1.5 * h, 0.4 * h, -h, 0.0, float("nan")):
        with pytest.raises(FMICallException):
            a.doStep(10 * h, bad)
        assert any("integer multiple" in m for m in msgs)
    a.setFloat64([0], [float("nan")])
    a.doStep(10 * h, h)
    v, _ = a.getFloat64([3, 4])
    status, faults = a.getInt32([5, 6])
    assert v == 0.0 and status & 1 and faults & 1  # NONFINITE in the upper bits
    a.reset()
    assert a.getFloat64([3, 4]) == [0.0, 0.0] and a.getInt32([5, 6]) == [0, 0]
    a.freeInstance()
    b.terminate()
    b.freeInstance()


def simulate_fmu_on(precision: str, seq: np.ndarray):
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


@pytest.mark.parametrize("precision", ["float", "fixed32"])
@pytest.mark.parametrize("seconds", [2.0, pytest.param(ROAD_S, marks=pytest.mark.slow)])
def test_fmpy_simulation_bit_identical_to_sil_on_class_c_road(precision, seconds):
    require_fmpy()
    seq = fmi2tests.road_sequence()
    seq = seq[: int(round(seconds / fmu(precision).step_size))]
    res = simulate_fmu_on(precision, seq)
    ref = fmi2tests.sil_float(seq) if precision == "float" else fmi2tests.sil_fixed(precision, seq)
    assert np.max(np.abs(ref["voltage"])) > 1.0 and np.max(np.abs(ref["i_ref"])) > 0.1  # the road excites it
    assert res["time"][-1] == pytest.approx(seconds, abs=1e-9)
    for name in ("voltage", "i_ref", "status", "faults"):
        got, want = res[name][1:], ref[name]
        bad = np.flatnonzero(got != want)
        assert bad.size == 0, (f"{name}: {bad.size} of {len(want)} samples differ, first at "
                               f"{bad[0]}: {got[bad[0]]!r} vs {want[bad[0]]!r}")
    other = fmi2tests.sil_fixed("fixed32", seq) if precision == "float" else fmi2tests.sil_float(seq)
    assert np.any(other["voltage"] != res["voltage"][1:])
