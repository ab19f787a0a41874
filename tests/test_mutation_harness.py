"""scripts/mutation.py stays runnable: every curated mutant applies exactly once to the current code,
the recorded killing tests name known mutants and existing test files, and a real run of one mutant
(on dask's synchronous scheduler) kills it with generated/ regenerated from the mutated code."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "mutation.py"


def _run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_every_mutant_applies_exactly_once():
    r = _run("--list")
    assert r.returncode == 0, r.stderr
    n = int(r.stdout.strip().splitlines()[-1].split()[0])
    assert n >= 40, r.stdout                       # issue 14: at least 40 curated mutants


def test_recorded_killers_name_known_mutants_and_existing_tests():
    ids = {line.split()[0] for line in _run("--list").stdout.strip().splitlines()[:-1]}
    killers = json.loads((ROOT / "scripts" / "mutation-killers.json").read_text())["killers"]
    assert set(killers) <= ids, set(killers) - ids
    for mutant, nodes in killers.items():
        for node in nodes:
            assert (ROOT / node.split("::")[0]).is_file(), (mutant, node)


@pytest.mark.slow
def test_one_mutant_is_killed_by_a_test_with_generated_regenerated(tmp_path):
    report = tmp_path / "r.json"
    r = _run("--only", "kaw-halved", "--scheduler", "synchronous", "--no-fallback", "--report", str(report))
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(report.read_text())
    (one,) = res["results"]
    assert one["killed"] and one["regenerated"] and one["stage"] in ("killer", "mapped"), one
    assert one["killer"].startswith("tests/"), one
