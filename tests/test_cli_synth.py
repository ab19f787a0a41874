"""`gen-controller synth`: JSON contract and one-line errors with exit code 2 (real subprocesses)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_json_contract():
    r = run("synth", "--scheme", "S2", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in ("scheme", "mode", "rho", "gamma", "hinf_norm_verified", "peak_bounds_verified",
                "controller", "controller_poles", "closed_loop_poles", "solver", "current_loop", "feasible"):
        assert key in d, key
    assert d["scheme"] == "S2" and d["mode"] == "paper" and d["feasible"] is True
    assert set(d["controller"]) == {"A", "B", "C", "D"}
    assert np.array(d["controller"]["B"]).shape[1] == 2 and np.array(d["controller"]["C"]).shape[0] == 1
    assert len(d["peak_bounds_verified"]) == 3
    assert set(d["solver"]) >= {"name", "status", "solve_time_s"}
    assert set(d["current_loop"]) >= {"K", "poles"}
    assert d["hinf_norm_verified"] <= d["gamma"] * 1.001


def test_rigorous_infeasible_prints_json_then_exits_2():
    r = run("synth", "--scheme", "S1", "--mode", "rigorous", "--json")
    assert r.returncode == 2
    d = json.loads(r.stdout)
    assert d["feasible"] is False
    assert set(d["envelope"]) == {"rho_max", "bump_height_max_m", "best_peak"}
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert "envelope" in r.stderr


def test_design_envelope_option():
    r = run("synth", "--scheme", "S1", "--mode", "rigorous", "--design-envelope", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    # peaks are <= 1 up to the LMIs' margin 1e-7 and clarabel's 1e-8 feasibility tolerance; 1e-6 = 10 x
    assert max(d["peak_bounds_verified"]) <= 1 + 1e-6
    assert d["rho"] < d["envelope"]["rho_max"]


BAD_CONFIGS = [
    "[vehicle]\nms = -1\n",
    "[vehicle]\nmu = nan\n",
    "[limits]\nhmax = 80\n",
    "[vehicle]\nunknown = 1\n",
    "[motor]\nphi = \"ninety\"\n",
    "[design]\nsolver = \"mosek\"\n",
    "[current_loop]\ndamping = 0\n",
    "this is not toml",
]
BAD_OPTIONS = [
    ["synth", "--scheme", "S4"],
    ["synth", "--scheme", "S1", "--mode", "best"],
    ["synth", "--scheme", "S1", "--config", "/nonexistent/cfg.toml"],
    ["synth"],
    ["synth", "--scheme", "S1", "--solver", "cplex"],
    ["synth", "--scheme", "S1", "--mode", "printed"],
    ["synth", "--scheme", "S1", "--mode", "paper", "--design-envelope"],
]


@pytest.mark.parametrize("text", BAD_CONFIGS)
def test_bad_config_one_line_exit_2(tmp_path, text):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    r = run("synth", "--scheme", "S1", "--config", str(f))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "=" in lines[0] or "error" in lines[0]


@pytest.mark.parametrize("argv", BAD_OPTIONS)
def test_bad_option_one_line_exit_2(argv):
    r = run(*argv)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
