"""Packaging conventions: one version, the licence, PEP 561 marker and the design notes in the wheel."""

from __future__ import annotations

import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

import codegen

ROOT = Path(__file__).resolve().parents[1]
DIST = "regen-suspension-codegen"


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def build_wheel(tmp: Path) -> Path:
    """A wheel of this source tree, built from a copy (the checkout gets no build/ or egg-info).

    The copy holds what pyproject.toml names: codegen, every package-dir source, readme and
    license files.
    """
    cfg = _pyproject()
    st = cfg["tool"]["setuptools"]
    src = tmp / "src"
    src.mkdir()
    names = ["pyproject.toml", cfg["project"]["readme"], *st.get("license-files", [])]
    for name in names:
        shutil.copy(ROOT / name, src / name)
    dirs = {"codegen", *st.get("package-dir", {}).values()}
    for d in sorted(dirs):
        shutil.copytree(ROOT / d, src / d, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    out = tmp / "wheel"
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                           "-w", str(out), str(src)], capture_output=True, text=True)
    assert proc.returncode == 0, ("pip wheel failed (needs setuptools and the 'wheel' package: "
                                  "pip install -e .[test]): " + proc.stderr[-2000:])
    return next(out.glob("*.whl"))


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    return build_wheel(tmp_path_factory.mktemp("pkg"))


def _metadata(whl: Path) -> str:
    with zipfile.ZipFile(whl) as z:
        name = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        return z.read(name).decode()


def test_version_is_defined_once_in_codegen():
    cfg = _pyproject()
    assert "version" not in cfg["project"], "pyproject.toml must not repeat the version"
    assert "version" in cfg["project"].get("dynamic", [])
    assert cfg["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "codegen.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+([.-]?\w+)?", codegen.__version__), codegen.__version__
    # no second definition anywhere in the package
    defs = [p.relative_to(ROOT).as_posix() for p in (ROOT / "codegen").rglob("*.py")
            if re.search(r"^__version__\s*=", p.read_text(encoding="utf-8"), re.M)]
    assert defs == ["codegen/__init__.py"], defs


def test_installed_metadata_version_is_codegen_version():
    installed = importlib.metadata.version(DIST)
    assert installed == codegen.__version__, (
        f"installed {DIST} metadata says {installed}, codegen.__version__ is {codegen.__version__}: "
        "reinstall (pip install -e .)")


def test_wheel_metadata_version_license_and_files(wheel):
    meta = _metadata(wheel)
    version = re.search(r"^Version: (.+)$", meta, re.M).group(1).strip()
    assert version == codegen.__version__
    assert wheel.name.startswith(f"regen_suspension_codegen-{codegen.__version__}-")
    # MIT, as a licence field (setuptools < 77) or an SPDX expression (PEP 639), and the file itself
    assert re.search(r"^(License|License-Expression): MIT$", meta, re.M), meta[:600]
    assert re.search(r"^License-File: LICENSE$", meta, re.M)
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        lic = [n for n in names if re.search(r"\.dist-info/(licenses/)?LICENSE$", n)]
        assert lic, sorted(n for n in names if ".dist-info/" in n)
        assert z.read(lic[0]) == (ROOT / "LICENSE").read_bytes()
        # PEP 561: the package declares its inline types
        assert "codegen/py.typed" in names
        assert z.read("codegen/docs/design-notes.md") == (ROOT / "docs" / "design-notes.md").read_bytes()
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License") and "regen-suspension-codegen contributors" in text
    assert "Permission is hereby granted, free of charge" in text


def test_installed_wheel_finds_its_design_notes_and_version(wheel, tmp_path):
    site = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site),
                           str(wheel)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    code = ("import codegen, codegen.docs, importlib.metadata as md, pathlib; "
            "p = codegen.docs.design_notes_path(); "
            "print(codegen.__file__); print(md.version('regen-suspension-codegen')); "
            "print(codegen.__version__); print(len(p.read_bytes())); "
            "print((pathlib.Path(codegen.__file__).parent / 'py.typed').is_file())")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-I", "-c", f"import sys; sys.path.insert(0, {str(site)!r}); {code}"],
                          capture_output=True, text=True, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    mod_file, meta_version, version, size, typed = proc.stdout.split()
    assert mod_file.startswith(str(site))
    assert meta_version == version == codegen.__version__
    assert int(size) == (ROOT / "docs" / "design-notes.md").stat().st_size
    assert typed == "True"
