"""What an integrator does with an emission: CMake configure, build and install into a prefix, then
a second project finds it with ``find_package(<prefix> REQUIRED)`` and links the imported target;
a C++ translation unit includes every emitted header (``extern "C"``) and builds with
``g++ -Wall -Wextra -Werror -pedantic``; the arm-none-eabi toolchain file of each Cortex-M target
builds the same library from the same sources as ``Makefile.<target>``.

The programs' outputs are checked against the Python reference of the discrete design (float:
relative 1e-5 of the peak; fixed32: the guaranteed bound of the manifest plus the float error), not
against the C itself.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from silcommon import emission

N_STEPS = 60


def _need(tool: str, package: str) -> str:
    path = shutil.which(tool)
    assert path, f"{tool} not found: apt-get install {package} (bash scripts/setup.sh installs it)"
    return path


def _run(cmd, cwd=None) -> str:
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True)
    assert p.returncode == 0, f"{' '.join(map(str, cmd))}\n{p.stdout}\n{p.stderr}"
    return p.stdout + p.stderr


def _write(em, d: Path) -> Path:
    for name, data in em.files.items():
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_bytes(data)
    return d


def _inputs(em) -> np.ndarray:
    """(N_STEPS, 2) stroke (m), body velocity (m/s) inside the plausibility ranges; for fixed point
    exact multiples of the input resolutions (the SI conversion is then exact)."""
    k = np.arange(N_STEPS)
    r = em.discrete.ranges
    y = np.column_stack([0.3 * r.stroke * np.sin(0.37 * k), 0.2 * r.body_velocity * np.cos(0.23 * k)])
    if em.precision.startswith("fixed"):
        sig = {s["name"]: s for s in em.manifest["fixedpoint"]["signals"]}
        for j, name in enumerate(("stroke", "body_velocity")):
            res = 2.0 ** -sig[name]["frac_bits"]
            y[:, j] = np.round(y[:, j] / res) * res
    elif em.precision == "float":
        y = y.astype(np.float32).astype(float)
    return y


def _inputs_header(y: np.ndarray) -> str:
    rows = ",\n".join(f"    {{ {float(a)!r}, {float(b)!r} }}" for a, b in y)
    return f"#define N_STEPS {len(y)}\nstatic const double INPUTS[N_STEPS][2] = {{\n{rows}\n}};\n"


def _consumer_main(em, lang: str) -> str:
    """A program that runs the upper step over INPUTS and prints i_ref (A), one per line; for
    C++ it includes every header of the emission."""
    p = em.prefix
    headers = sorted(n for n in em.files if n.endswith(".h") and "/" not in n)
    inc = "".join(f'#include "{h}"\n' for h in headers)
    io = ("#include <cstdio>\n" if lang == "cxx" else "#include <stdio.h>\n")
    if em.precision.startswith("fixed"):
        step = (f"{p}_i_ref_to_si({p}_upper_step(&u, {p}_stroke_from_si(INPUTS[k][0]), "
                f"{p}_body_velocity_from_si(INPUTS[k][1])))")
        extra = (f"    {p}_ctrl_instance c;\n    {p}_ctrl_init(&c);\n"
                 f"    (void){p}_ctrl_step(&c, 0, 0, 0);\n")
    else:
        step = f"(double){p}_upper_step(&u, ({p}_real)INPUTS[k][0], ({p}_real)INPUTS[k][1])"
        extra = (f"    {p}_ctrl_instance c;\n    {p}_ctrl_init(&c);\n"
                 f"    (void){p}_ctrl_step(&c, ({p}_real)0, ({p}_real)0, ({p}_real)0);\n")
    return (io + inc + '#include "inputs.h"\n\nint main()\n{\n'
            f"    {p}_upper_instance u;\n    int k;\n    {p}_upper_init(&u);\n{extra}"
            f"    for (k = 0; k < N_STEPS; ++k) {{\n        const double i_ref = {step};\n"
            f"        std_printf(\"%.17g %u\\n\", i_ref, u.status);\n    }}\n    return 0;\n}}\n"
            ).replace("std_printf", "std::printf" if lang == "cxx" else "printf").replace(
                "int main()", "int main()" if lang == "cxx" else "int main(void)")


def _check_outputs(em, y: np.ndarray, text: str) -> None:
    rows = [ln.split() for ln in text.strip().splitlines()]
    assert len(rows) == N_STEPS, text
    out = np.array([float(r[0]) for r in rows])
    status = np.array([int(r[1]) for r in rows])
    ref = em.discrete.upper_reference()
    expect, st_ref = [], []
    for v in y:
        expect.append(ref.step(v))
        st_ref.append(ref.status)
    expect = np.array(expect)
    peak = float(np.max(np.abs(expect)))
    # not a tolerance: the inputs must move i_ref by a visible fraction (5 %) of its limit, or the comparison
    # would be vacuous
    assert peak > 0.05 * em.discrete.i_max, "the inputs must drive the controller"
    if em.precision.startswith("fixed"):
        # the guaranteed fixed-point bound, plus the double reference's own round-off
        tol = em.manifest["fixedpoint"]["checks"]["i_ref_error_bound_A"] + 1e-6 * peak
        assert np.all(status & 2 == 0)           # no RANGE: the inputs are plausible
    else:
        tol = 1e-5 * peak   # float C vs the double reference: binary32 coefficients and states (6e-8) x the loop's gain
        assert np.array_equal(status, np.array(st_ref))
    assert np.max(np.abs(out - expect)) <= tol, float(np.max(np.abs(out - expect)))


CONSUMER_CMAKE = """cmake_minimum_required(VERSION 3.13)
project(consumer LANGUAGES C CXX)
find_package({p} REQUIRED)
message(STATUS "found {p} ${{{p}_VERSION}} inputs ${{{P}_INPUTS_SHA256}}")
add_executable(consumer_c main.c)
target_link_libraries(consumer_c PRIVATE {p}::{p})
add_executable(consumer_cxx main.cpp)
target_link_libraries(consumer_cxx PRIVATE {p}::{p})
target_compile_options(consumer_c PRIVATE -Wall -Wextra -Werror -pedantic)
target_compile_options(consumer_cxx PRIVATE -Wall -Wextra -Werror -pedantic)
set_target_properties(consumer_c PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON)
set_target_properties(consumer_cxx PROPERTIES CXX_STANDARD 11 CXX_STANDARD_REQUIRED ON)
"""


def _archive_members(ar: str, lib: Path) -> set[str]:
    """Source stems of the objects in a static library (CMake names them x.c.o / x.c.obj)."""
    names = _run([ar, "t", lib]).split()
    return {re.sub(r"(\.c)?\.o(bj)?$", "", n) for n in names}


@pytest.mark.parametrize("precision", ["float", "fixed32"])
def test_install_and_find_package(tmp_path, precision):
    cmake = _need("cmake", "cmake")
    _need("g++", "g++")
    make = _need("make", "make")
    em = emission("S1", precision)
    p = em.prefix
    src = _write(em, tmp_path / "src")
    prefix = tmp_path / "prefix"
    _run([cmake, "-S", src, "-B", tmp_path / "build", f"-DCMAKE_INSTALL_PREFIX={prefix}"])
    _run([cmake, "--build", tmp_path / "build"])
    _run([cmake, "--install", tmp_path / "build"])
    # what was installed: the library, every header, the package config and its version file
    libs = list(prefix.glob(f"lib*/lib{p}.a"))
    assert len(libs) == 1, sorted(str(x) for x in prefix.rglob("*"))
    headers = sorted(n for n in em.files if n.endswith(".h") and "/" not in n)
    assert sorted(x.name for x in (prefix / "include" / p).iterdir()) == headers
    cfg = libs[0].parent / "cmake" / p
    for name in (f"{p}Config.cmake", f"{p}ConfigVersion.cmake", f"{p}Targets.cmake"):
        assert (cfg / name).is_file(), name
    # the Makefile builds the same library name from the same sources
    _run([make, "-C", src])
    assert _archive_members("ar", src / f"lib{p}.a") == _archive_members("ar", libs[0])
    assert _archive_members("ar", libs[0]) == {n[:-2] for n in em.files if n.endswith(".c") and "/" not in n}

    # a second project, against the install prefix only (the source tree is removed)
    shutil.rmtree(src)
    shutil.rmtree(tmp_path / "build")
    app = tmp_path / "app"
    app.mkdir()
    y = _inputs(em)
    (app / "inputs.h").write_text(_inputs_header(y))
    (app / "main.c").write_text(_consumer_main(em, "c"))
    (app / "main.cpp").write_text(_consumer_main(em, "cxx"))
    (app / "CMakeLists.txt").write_text(CONSUMER_CMAKE.format(p=p, P=p.upper()))
    log = _run([cmake, "-S", app, "-B", app / "build", f"-DCMAKE_PREFIX_PATH={prefix}",
                "-DCMAKE_CXX_COMPILER=g++", "-DCMAKE_C_COMPILER=gcc"])
    digest = json.loads(em.files["manifest.json"])["inputs_sha256"]
    assert f"found {p} " in log and digest in log, log
    _run([cmake, "--build", app / "build"])
    for exe in ("consumer_c", "consumer_cxx"):
        _check_outputs(em, y, _run([app / "build" / exe]))
    # the version file: the generator's version is accepted, another major version is refused
    from codegen import __version__
    for version, ok in ((__version__, True), (f"{int(__version__.split('.')[0]) + 1}.0", False)):
        other = tmp_path / f"v{version}"
        other.mkdir()
        (other / "CMakeLists.txt").write_text(f"cmake_minimum_required(VERSION 3.13)\nproject(v C)\n"
                                              f"find_package({p} {version} REQUIRED)\n")
        r = subprocess.run([cmake, "-S", str(other), "-B", str(other / "b"), f"-DCMAKE_PREFIX_PATH={prefix}"],
                           capture_output=True, text=True)
        assert (r.returncode == 0) == ok, (version, r.stdout + r.stderr)


@pytest.mark.parametrize("precision", ["float", "double", "fixed16", "fixed32"])
def test_cxx_consumer_strict_gxx(tmp_path, precision):
    """g++ -Wall -Wextra -Werror -pedantic on a C++ file including every header of the emission,
    linked against lib<prefix>.a built by the emitted Makefile."""
    gxx = _need("g++", "g++")
    make = _need("make", "make")
    em = emission("S1", precision)
    src = _write(em, tmp_path)
    _run([make, "-C", src])
    y = _inputs(em)
    (tmp_path / "inputs.h").write_text(_inputs_header(y))
    (tmp_path / "main.cpp").write_text(_consumer_main(em, "cxx"))
    out = _run([gxx, "-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", tmp_path,
                tmp_path / "main.cpp", "-L", tmp_path, f"-l{em.prefix}", "-o", tmp_path / "app"])
    assert "warning" not in out
    _check_outputs(em, y, _run([tmp_path / "app"]))


def test_can_headers_in_cxx(tmp_path):
    """The CAN frame and node headers compile as C++ with g++ -Wall -Wextra -Werror -pedantic, and
    their functions have C linkage (the objects built by gcc link into the C++ program)."""
    gxx = _need("g++", "g++")
    gcc = _need("gcc", "gcc")
    from codegen import params as P
    from codegen.canbus.dbc import network
    from codegen.canbus.nodes import node_sources
    em = emission("S1", "float")
    files = node_sources(network(P.load(None)), em)
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    headers = sorted(n for n in files if n.endswith(".h") and not n.startswith(em.prefix))
    assert {"susp_can.h", "susp_nodes.h", "susp_hil.h", "can_socket.h"} <= set(headers), headers
    body = "".join(f'#include "{h}"\n' for h in headers)
    # CRC-8/SAE-J1850 of "123456789" is 0x4B (the catalogue's check value)
    (tmp_path / "t.cpp").write_text(
        body + "int main()\n{\n    const uint8_t msg[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};\n"
        "    return susp_can_crc8_sae_j1850(msg, sizeof msg) == 0x4Bu ? 0 : 1;\n}\n")
    objs = []
    for c in ("susp_can.c",):
        o = tmp_path / (c[:-2] + ".o")
        _run([gcc, "-std=c99", "-O2", "-c", "-I", tmp_path, tmp_path / c, "-o", o])
        objs.append(o)
    _run([gxx, "-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", tmp_path,
          tmp_path / "t.cpp", *objs, "-o", tmp_path / "t"])
    _run([tmp_path / "t"])


TOOLCHAIN_CASES = [("cortex-m4f", "float"), ("cortex-m0", "fixed32"), ("cortex-m0", "float")]


@pytest.mark.parametrize("target, precision", TOOLCHAIN_CASES)
def test_toolchain_file_builds_like_the_makefile(tmp_path, target, precision):
    cmake = _need("cmake", "cmake")
    make = _need("make", "make")
    _need("arm-none-eabi-gcc", "gcc-arm-none-eabi libnewlib-arm-none-eabi")
    ar = _need("arm-none-eabi-ar", "gcc-arm-none-eabi")
    readelf = _need("arm-none-eabi-readelf", "gcc-arm-none-eabi")
    from codegen import params as P
    from codegen.emit import build
    em = build(P.load(None), "S1", precision=precision, target=target)
    p = em.prefix
    src = _write(em, tmp_path / "src")
    tc = src / f"arm-none-eabi-{target}.cmake"
    assert tc.is_file()
    b = tmp_path / "build"
    _run([cmake, "-S", src, "-B", b, f"-DCMAKE_TOOLCHAIN_FILE={tc}", "-DCMAKE_EXPORT_COMPILE_COMMANDS=ON"])
    _run([cmake, "--build", b])
    _run([make, "-C", src, "-f", f"Makefile.{target}"])
    cm_lib, mk_lib = b / f"lib{p}.a", src / f"lib{p}.a"
    assert cm_lib.is_file() and mk_lib.is_file()
    # same members; on the M0 neither build compiles the floating-point SI conversions
    members = _archive_members(ar, cm_lib)
    assert members == _archive_members(ar, mk_lib)
    sources = {n[:-2] for n in em.files if n.endswith(".c") and "/" not in n} - {"startup", "semihost"}
    expect = {s for s in sources if not (target == "cortex-m0" and s.endswith("_si"))}
    assert members == expect
    if precision.startswith("fixed") and target == "cortex-m0":
        assert f"{p}_si" not in members and f"{p}_si" in sources
    # the same CPU/FPU and optimisation flags as Makefile.<target>
    mk_flags = re.search(r"^CFLAGS = (.*)$", em.files[f"Makefile.{target}"].decode(), re.M).group(1).split()
    for cmd in json.loads((b / "compile_commands.json").read_text()):
        flags = cmd["command"].split()
        assert Path(flags[0]).name == "arm-none-eabi-gcc"
        assert set(mk_flags) <= set(flags), sorted(set(mk_flags) - set(flags))
    # and the objects really are for that core (attributes written by the assembler)
    attrs = _run([readelf, "-A", cm_lib])
    if target == "cortex-m4f":
        assert "Tag_CPU_arch: v7E-M" in attrs and "Tag_ABI_VFP_args: VFP registers" in attrs, attrs
    else:
        assert "Tag_CPU_arch: v6S-M" in attrs and "VFP registers" not in attrs, attrs
