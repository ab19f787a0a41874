"""`gen-controller` (generate), `emit` and `check`: outputs, staleness of generated/, one-line errors
with exit 2 that leave an existing output folder untouched."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main as _main


def main(argv: list[str]) -> int:
    """The process's exit code: argparse exits (SystemExit) on a value outside an option's choices."""
    try:
        return _main(argv)
    except SystemExit as exc:
        return exc.code
from codegen.emit import build, default_emissions, diff_tree, tree_files
from codegen.fsutil import stamp_bytes
from codegen import params as P

ROOT = Path(__file__).resolve().parent.parent


def _snapshot(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in d.rglob("*") if p.is_file()}


def test_generated_is_up_to_date():
    """generated/ equals what the code renders from the packaged designs (fails when templates,
    discretization or emission change without regenerating: run `gen-controller`)."""
    ems = default_emissions()
    assert all("design_file" in em.discrete.design.solver for em in ems.values())
    diffs = diff_tree(ROOT / "generated", tree_files(ems))
    assert not diffs, f"generated/ is stale ({len(diffs)} differences, e.g. {diffs[:3]}): run gen-controller"


def test_packaged_designs_match_a_fresh_synthesis():
    """The synthesis side of staleness: a fresh LMI solution reaches each packaged gamma, and its
    verified closed-loop norm (computed from the controller) agrees with the packaged one's."""
    from codegen.designs import packaged_designs
    from codegen.synthesis import synthesize_cached
    params = P.load(None)
    rec = packaged_designs(params)
    assert sorted(rec) == ["S1", "S2", "S3"]
    for s, d in rec.items():
        fresh = synthesize_cached(params, s, "paper")
        # a fresh synthesis vs the packaged design: clarabel's 1e-8 gap and this machine's BLAS; gamma is
        # unique at the optimum; 1e-5 = check's GAMMA_RTOL
        assert abs(fresh.gamma - d.gamma) <= 1e-5 * d.gamma, (s, fresh.gamma, d.gamma)
        hf, hr = fresh.verification.hinf_norm, d.verification.hinf_norm
        assert abs(hf - hr) <= 1e-4 * hr and hr <= d.gamma * (1 + params.design.hinf_tolerance), (s, hf, hr)


def test_generated_is_never_read(tmp_path, monkeypatch):
    """generated/ is output only: a corrupted (or missing) folder changes nothing that later
    commands render; `generate` writes the packaged designs' rendering over it."""
    gen = tmp_path / "generated"
    shutil.copytree(ROOT / "generated", gen)
    m = gen / "S1" / "manifest.json"
    doc = json.loads(m.read_text())
    doc["controller"]["A"][0][0] *= 2.0                 # a design that would no longer verify
    m.write_text(json.dumps(doc))
    monkeypatch.chdir(tmp_path)
    assert main(["emit", "--scheme", "S1", "--out", str(tmp_path / "e")]) == 0
    assert _snapshot(tmp_path / "e") == _snapshot(ROOT / "generated" / "S1")
    assert main([]) == 0
    assert _snapshot(gen) == _snapshot(ROOT / "generated")


@pytest.mark.parametrize("scheme,precision", [("S3", "float"), ("S2", "fixed16")])
def test_emit_is_byte_identical_with_another_blas_kernel(tmp_path, scheme, precision):
    """`emit` on the built-in inputs renders the packaged design: the same bytes whatever CPU
    kernel OpenBLAS picks (S3's fresh optimum moves by 20-40 % between kernels; fixed16 S2 came
    out unstable with another kernel's controller)."""
    import os
    import platform
    kernel = {"x86_64": "Nehalem", "aarch64": "ARMV8"}.get(platform.machine())
    assert kernel, f"no second OpenBLAS kernel known for {platform.machine()}: add one here"
    exe = shutil.which("gen-controller")
    assert exe, "gen-controller not on PATH: pip install -e ."
    outs = []
    for env in ({}, {"OPENBLAS_CORETYPE": kernel}):
        out = tmp_path / f"o{len(outs)}"
        proc = subprocess.run([exe, "emit", "--scheme", scheme, "--precision", precision, "--out", str(out)],
                              capture_output=True, text=True, env={**os.environ, **env})
        assert proc.returncode == 0, proc.stderr
        outs.append(_snapshot(out))
    assert outs[0] == outs[1]


def test_check_passes_with_another_blas_kernel():
    """Byte-reproducible across machines: with OpenBLAS forced to another CPU kernel (which
    moves the LMI optimum's controller by 1e-4, S3's by 20-40 %), `check` still passes."""
    import platform
    kernel = {"x86_64": "Nehalem", "aarch64": "ARMV8"}.get(platform.machine())
    assert kernel, f"no second OpenBLAS kernel known for {platform.machine()}: add one here"
    exe = shutil.which("gen-controller")
    assert exe, "gen-controller not on PATH: pip install -e ."
    env = {**__import__("os").environ, "OPENBLAS_CORETYPE": kernel}
    proc = subprocess.run([exe, "check", "--dir", str(ROOT / "generated")], capture_output=True, text=True,
                          env=env, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr


def test_check_command(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    assert main(["check"]) == 0
    stale = tmp_path / "generated"
    shutil.copytree(ROOT / "generated", stale)
    p = stale / "S2" / "regen_s2_upper.c"
    p.write_bytes(p.read_bytes().replace(b"s->faults = 0u;", b"s->faults = 1u;"))
    (stale / "S1" / "stray.txt").write_text("x")
    capsys.readouterr()
    assert main(["check", "--dir", str(stale)]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "changed S2/regen_s2_upper.c" in err and "extra S1/stray.txt" in err


def test_no_argument_writes_the_default_designs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([]) == 0                           # empty folder: the packaged designs
    assert capsys.readouterr().out.count("packaged design") == 3
    assert sorted(p.name for p in (tmp_path / "generated").iterdir()) == [".gen-controller-output", "S1", "S2", "S3"]
    m = json.loads((tmp_path / "generated" / "S3" / "manifest.json").read_text())
    assert (m["scheme"], m["mode"], m["precision"]) == ("S3", "paper", "float")
    assert _snapshot(tmp_path / "generated") == _snapshot(ROOT / "generated")
    assert main(["check"]) == 0


def test_resynthesize_writes_a_fresh_synthesis_and_changes_nothing_later(tmp_path, monkeypatch, capsys):
    """`--resynthesize` renders this machine's own LMI solution (same gamma as the packaged one);
    later commands still render the packaged designs (output never becomes input)."""
    from codegen.synthesis import synthesize_cached
    monkeypatch.chdir(tmp_path)
    assert main(["generate", "--resynthesize", "--out", "fresh"]) == 0
    assert capsys.readouterr().out.count("synthesized") == 3
    for s in ("S1", "S2", "S3"):
        m = json.loads((tmp_path / "fresh" / s / "manifest.json").read_text())
        d = synthesize_cached(P.load(None), s, "paper")
        # same LMI on this machine twice (cached vs CLI run): identical up to BLAS summation order, ~1e-12;
        # 1e-9 = 1000 x
        np.testing.assert_allclose(np.array(m["controller"]["A"]), d.controller.A, rtol=1e-9, atol=1e-9)
    assert main(["generate"]) == 0
    assert _snapshot(tmp_path / "generated") == _snapshot(ROOT / "generated")


def test_regenerating_the_committed_folder_is_byte_identical(tmp_path, monkeypatch):
    shutil.copytree(ROOT / "generated", tmp_path / "generated")
    monkeypatch.chdir(tmp_path)
    assert main([]) == 0
    assert _snapshot(tmp_path / "generated") == _snapshot(ROOT / "generated")


def test_check_dir_missing_is_a_dir_error(tmp_path, capsys):
    """Defect 11: `check --dir` on a folder that does not exist is a --dir error (exit 2, one
    line), not "stale"; a file is refused the same way."""
    for bad in (tmp_path / "nonexistent", tmp_path / "file"):
        if bad.name == "file":
            bad.write_text("x")
        capsys.readouterr()
        assert main(["check", "--dir", str(bad)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--dir" in err and str(bad) in err and "stale" not in err, err


def test_console_script_runs(tmp_path):
    exe = shutil.which("gen-controller")
    assert exe, "gen-controller not on PATH: pip install -e ."
    proc = subprocess.run([exe, "emit", "--scheme", "S1", "--method", "zoh", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "o" / "manifest.json").read_text())["method"] == "zoh"


def test_emit_options(tmp_path):
    out = tmp_path / "s2"
    assert main(["emit", "--scheme", "S2", "--method", "tustin", "--rate-upper", "2000", "--rate-lower",
                 "20000", "--precision", "double", "--delay", "--out", str(out)]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert (m["ts_upper"], m["ts_lower"], m["precision"], m["delay"]) == (5e-4, 5e-5, "double", True)
    assert m["ratio"] == 10 and len(m["discrete"]["Ad"]) == 5
    em = build(P.load(None), "S2", method="tustin", rate_upper=2000.0, rate_lower=20000.0,
               precision="double", delay=True)
    assert _snapshot(out) == {**em.files, ".gen-controller-output": stamp_bytes("emit")}


def _existing(tmp_path) -> Path:
    """An earlier output folder (it has the stamp) that a failed emission must leave as it is."""
    out = tmp_path / "keep"
    out.mkdir()
    (out / ".gen-controller-output").write_bytes(stamp_bytes("emit"))
    (out / "manifest.json").write_text("{}")
    (out / "mine.txt").write_text("precious")
    return out


@pytest.mark.parametrize("argv,field", [
    (["--method", "euler"], "--method"),
    (["--rate-upper", "0"], "--rate-upper"),
    (["--rate-upper", "-100"], "--rate-upper"),
    (["--rate-upper", "nan"], "--rate-upper"),
    (["--rate-upper", "250", "--rate-lower", "10000"], "--rate-upper"),  # < 2 x fastest pole (~187 Hz)
    (["--rate-lower", "200"], "--rate-lower = 200.0"),                  # below the upper rate
    (["--rate-upper", "2000", "--rate-lower", "1000"], "--rate-lower = 1000.0: allowed >= --rate-upper"),
    (["--rate-lower", "15500"], "--rate-lower = 15500.0"),              # not a multiple of the upper rate
    (["--prewarp", "600"], "--prewarp = 600.0"),                        # above the upper Nyquist rate
    (["--precision", "quad"], "--precision"),
    (["--scheme", "S9"], "--scheme"),
])
def test_bad_option_one_line_exit_2_output_untouched(tmp_path, capsys, argv, field):
    out = _existing(tmp_path)
    before = _snapshot(out)
    args = ["emit", "--scheme", "S1", "--out", str(out)]
    args = args + argv if "--scheme" not in argv else ["emit", *argv, "--out", str(out)]
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and field in err and "Traceback" not in err, err
    assert _snapshot(out) == before


def test_refused_discretization_exit_2_output_untouched(tmp_path, capsys):
    out = _existing(tmp_path)
    cfg = tmp_path / "strict.toml"
    cfg.write_text("[sampling]\nmax_norm_degradation = 0.0001\n")
    capsys.readouterr()
    assert main(["emit", "--scheme", "S1", "--method", "zoh", "--delay", "--config", str(cfg),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "refusing to emit" in err
    assert _snapshot(out) == {".gen-controller-output": stamp_bytes("emit"), "manifest.json": b"{}",
                              "mine.txt": b"precious"}


def test_unwritable_output_exit_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    capsys.readouterr()
    assert main(["emit", "--scheme", "S1", "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--out" in err and "\n" not in err
    assert blocker.read_text() == "not a folder"
    assert main(["generate", "--out", str(blocker / "gen")]) == 2


def test_cli_via_python_m(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "codegen", "emit", "--scheme", "S1", "--method", "rk4",
                           "--out", str(tmp_path / "x")], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "--method" in proc.stderr


@pytest.mark.parametrize("scheme,mode", [("S1", "paper"), ("S2", "hinf")])
def test_emit_flags_an_open_loop_unstable_controller(tmp_path, capsys, scheme, mode):
    out = tmp_path / "out"
    assert main(["emit", "--scheme", scheme, "--mode", mode, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    m = json.loads((out / "manifest.json").read_text())
    # independent of the discrete Ad: Tustin keeps the half-plane, so the continuous controller
    # poles (from the synthesis verification) decide
    stable = all(re < 0 for re, _ in m["continuous_verification"]["controller_poles"])
    assert m["controller_stability"]["open_loop_stable"] is stable
    assert stable is (scheme == "S1")                        # S2 hinf: a pole at +223 rad/s
    if stable:
        assert m["controller_stability"]["warning"] is None and "unstable" not in err
    else:
        assert m["controller_stability"]["max_abs_pole"] > 1.0
        assert "warning: the upper controller is open-loop unstable" in err and err.count("\n") == 1
