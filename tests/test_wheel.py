"""The installed tool is the checked-out tool: a wheel carries everything the package reads at run
time (templates, packaged designs, the design schema, the simulation kernel's C), and installed in a
fresh venv it writes ``generated/`` byte-identical to the repository's on any OpenBLAS kernel."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of this source tree (pyproject, README, codegen, templates)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        if (ROOT / name).is_file():
            shutil.copy(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "codegen", src / "codegen", ignore=ignore)
    shutil.copytree(ROOT / "templates", src / "templates", ignore=ignore)
    if (ROOT / "docs").is_dir():
        shutil.copytree(ROOT / "docs", src / "docs", ignore=ignore)
    out = tmp / "dist"
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                           "-w", str(out), str(src)], capture_output=True, text=True)
    assert proc.returncode == 0, ("pip wheel failed (needs the 'wheel' package: pip install -e .[test]): "
                                  + proc.stderr[-2000:])
    return next(out.glob("*.whl"))


def _snapshot(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_wheel_contains_everything_read_at_run_time(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for tpl in (ROOT / "templates").rglob("*.j2"):
        rel = tpl.relative_to(ROOT / "templates").as_posix()
        assert f"codegen/templates/{rel}" in names, rel
    # every package of the source tree (a new one must be listed in pyproject.toml)
    for init in (ROOT / "codegen").rglob("__init__.py"):
        rel = init.relative_to(ROOT).as_posix()
        assert rel in names, f"{rel} missing from the wheel: add the package to [tool.setuptools] packages"
    # package data: the design schema, the packaged designs, the kernel and target C
    data = [p for p in (ROOT / "codegen").rglob("*")
            if p.is_file() and p.suffix in (".json", ".c", ".h", ".in") and "__pycache__" not in p.parts]
    assert {"design.schema.json", "S1.json", "S2.json", "S3.json", "sim_kernel.c", "startup.c"} <= {
        p.name for p in data}
    for p in data:
        rel = p.relative_to(ROOT).as_posix()
        assert rel in names, f"{rel} missing from the wheel: add it to [tool.setuptools.package-data]"


def test_installed_wheel_renders_what_the_checkout_renders(wheel, tmp_path):
    """A non-editable install (pip --target) loads its own templates and packaged designs and
    renders S1 exactly as this source tree does."""
    from codegen import params as P
    from codegen.emit import build
    site = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site),
                           str(wheel)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    code = ("import codegen, codegen.emit, codegen.templating, codegen.designs, json, hashlib; "
            "from codegen import params as P; em = codegen.emit.build(P.load(None), 'S1'); "
            "print(json.dumps([codegen.__file__, str(codegen.templating.template_dir()), "
            "str(codegen.designs.packaged_design_path('S1')), "
            "{k: hashlib.sha256(v).hexdigest() for k, v in em.files.items()}]))")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                          env={**env, "PYTHONPATH": str(site)})
    assert proc.returncode == 0, proc.stderr[-2000:]
    mod_file, tdir, design_file, digests = json.loads(proc.stdout.strip().splitlines()[-1])
    assert mod_file.startswith(str(site)) and tdir.startswith(str(site)) and design_file.startswith(str(site))
    ours = build(P.load(None), "S1")
    assert digests == {k: hashlib.sha256(v).hexdigest() for k, v in ours.files.items()}


@pytest.mark.slow
def test_wheel_in_a_fresh_venv_writes_generated_byte_identical_on_two_blas_kernels(wheel, tmp_path):
    """Acceptance (issue 12): the wheel installed in a fresh venv, `gen-controller` run in an empty
    folder under OPENBLAS_CORETYPE=Prescott and =Haswell, writes generated/ byte for byte as the
    repository has it (the packaged designs, not a fresh synthesis, are rendered)."""
    assert platform.machine() in ("x86_64", "AMD64"), (
        f"OPENBLAS_CORETYPE Prescott/Haswell are x86-64 kernels; this is {platform.machine()}")
    venv = tmp_path / "venv"
    # the venv sees the installed dependencies (numpy, scipy, cvxpy ...) but gets its own codegen
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    py = bindir / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    proc = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = subprocess.run([str(py), "-c", "import codegen, codegen.templating as t; "
                           "print(codegen.__file__); print(t.template_dir())"],
                          capture_output=True, text=True, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    mod_file, tdir = proc.stdout.split()
    # the wheel's codegen is the one imported, not the editable install of the checkout
    assert Path(mod_file).resolve().is_relative_to(venv.resolve()), mod_file
    assert Path(tdir).resolve().is_relative_to(venv.resolve()), tdir
    exe = bindir / "gen-controller"
    assert exe.is_file(), "the wheel installs no gen-controller script"
    expected = _snapshot(ROOT / "generated")
    cores = []
    for kernel in ("Prescott", "Haswell"):
        run = tmp_path / kernel
        run.mkdir()
        # OPENBLAS_VERBOSE=2: OpenBLAS prints the core it uses (proof that the kernels differ)
        proc = subprocess.run([str(exe)], capture_output=True, text=True, cwd=run,
                              env={**env, "OPENBLAS_CORETYPE": kernel, "OPENBLAS_VERBOSE": "2"})
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert proc.stdout.count("packaged design") == 3, proc.stdout
        cores.append(sorted({ln for ln in proc.stderr.splitlines() if ln.startswith("Core: ")}))
        got = _snapshot(run / "generated")
        differ = sorted(k for k in set(got) | set(expected) if got.get(k) != expected.get(k))
        assert not differ, f"{kernel}: generated/ differs from the repository's in {differ[:5]}"
    assert cores[0] and cores[1] and cores[0] != cores[1], f"OpenBLAS used the same core twice: {cores}"
