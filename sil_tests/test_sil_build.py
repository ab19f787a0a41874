"""The emitted C builds cleanly: strict flags with gcc and clang (every default design, float and
double), for Cortex-M4F and M0 with arm-none-eabi-gcc, and through the emitted Makefile and
CMakeLists.txt into a static library."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from codegen import sil
from silcommon import COMPILERS, SCHEMES, emission


def _need(tool: str, package: str) -> str:
    path = shutil.which(tool)
    assert path, f"{tool} not found: install {package} (scripts/setup.sh does)"
    return path


@pytest.mark.parametrize("compiler", COMPILERS)
@pytest.mark.parametrize("precision", ["float", "double"])
def test_strict_flags_no_diagnostic(precision, compiler):
    for scheme in SCHEMES:
        for opt in ("-O0", "-O2", "-Os"):
            sil.compile_library(emission(scheme, precision).files, compiler, opt=opt)  # SilError on any output


@pytest.mark.parametrize("cpu,fpu", [("cortex-m4", ["-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]),
                                     ("cortex-m0", ["-mfloat-abi=soft"])])
def test_compiles_for_cortex_m(tmp_path, cpu, fpu):
    cc = _need("arm-none-eabi-gcc", "gcc-arm-none-eabi and libnewlib-arm-none-eabi")
    em = emission("S1", "float")
    for name, data in em.files.items():
        (tmp_path / name).write_bytes(data)
    srcs = sorted(n for n in em.files if n.endswith(".c"))
    cmd = [cc, *sil.STRICT_FLAGS, "-O2", f"-mcpu={cpu}", "-mthumb", *fpu, "-c", *srcs]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr


def test_makefile_and_cmake_build_static_library(tmp_path):
    make = _need("make", "make")
    cmake = _need("cmake", "cmake")
    em = emission("S2", "float")
    src = tmp_path / "src"
    src.mkdir()
    for name, data in em.files.items():
        (src / name).write_bytes(data)
    p = subprocess.run([make, "-C", str(src)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert (src / "libregen_s2.a").is_file()
    nm = subprocess.run(["nm", str(src / "libregen_s2.a")], capture_output=True, text=True).stdout
    for fn in ("regen_s2_upper_step", "regen_s2_current_step", "regen_s2_ctrl_step", "regen_s2_ctrl_init"):
        assert f"T {fn}" in nm
    b = tmp_path / "build"
    p = subprocess.run([cmake, "-S", str(src), "-B", str(b)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    p = subprocess.run([cmake, "--build", str(b)], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (b / "libregen_s2.a").is_file()


def test_readme_example_compiles_and_links(tmp_path):
    """The integration snippet of the emitted README.md is valid C against the emitted library."""
    import re
    em = emission("S1", "float")
    for name, data in em.files.items():
        (tmp_path / name).write_bytes(data)
    snippet = re.search(r"```c\n(.*?)```", em.files["README.md"].decode(), re.S).group(1)
    (tmp_path / "example.c").write_text(snippet + "\nint main(void)\n{\n    control_init();\n"
                                        "    return control_isr(0.0f, 0.0f, 0.0f) == 0.0f ? 0 : 1;\n}\n")
    srcs = sorted(n for n in em.files if n.endswith(".c")) + ["example.c"]
    p = subprocess.run(["gcc", *sil.STRICT_FLAGS, "-O2", "-o", "example", *srcs], cwd=tmp_path,
                       capture_output=True, text=True)
    assert p.returncode == 0 and not p.stderr.strip(), p.stderr
    assert subprocess.run([str(tmp_path / "example")]).returncode == 0
