"""Campaigns: the same cases give the same results on a LocalCluster and in dask's synchronous
scheduler; a printed worst case reproduces alone; bad input is one line, exit 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from codegen import campaign as C
from codegen import params as P
from codegen.emit import build

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def cases():
    prm = P.load(None)
    spec = C.load_spec(None, cases=20, seed=7, duration_s=1.0)
    return C.make_cases(spec, prm, build(prm, "S1", precision="float"))


def test_local_cluster_and_synchronous_give_identical_results(cases):
    sync = C.run_cases(cases, scheduler="synchronous")
    dist = C.run_cases(cases, workers=2)
    assert [r["index"] for r in dist] == list(range(20))
    assert sync == dist                              # bit for bit, every column
    kinds = {r["kind"] for r in sync}
    assert kinds == {"bump", "road"}                 # both kinds drawn
    assert all(np.isfinite(r["rms_body_acc_wk"]) and r["rms_body_acc_wk"] > 0 for r in sync)
    # pass/fail is the constraint ratios' verdict
    for r in sync:
        assert r["passed"] == (max(r["peak_stroke_ratio"], r["peak_tyre_load_ratio"], r["peak_force_ratio"]) <= 1
                               and r["upper_faults"] == 0 and r["finite"])


def test_case_is_self_contained_and_seeded(cases):
    one = C.make_cases(C.load_spec(None, cases=20, seed=7, duration_s=1.0), P.load(None),
                       build(P.load(None), "S1", precision="float"), only=13)
    assert one[0] == cases[13]
    assert C.run_case(one[0]) == C.run_case(cases[13])
    other = C.make_cases(C.load_spec(None, cases=20, seed=8, duration_s=1.0), P.load(None),
                         build(P.load(None), "S1", precision="float"), only=13)
    assert other[0]["road_seed"] != cases[13]["road_seed"]


def test_noise_changes_the_result(cases):
    c = dict(cases[0], kind="road", noise_stroke_m=0.0, noise_velocity_m_s=0.0, offset_stroke_m=0.0,
             offset_velocity_m_s=0.0, noise_current_a=0.0, dropout_prob=0.0)
    noisy = dict(c, offset_stroke_m=0.005)
    assert C.run_case(c)["rms_body_acc_wk"] != C.run_case(noisy)["rms_body_acc_wk"]


def test_cli_json_results_and_reproduce(tmp_path):
    spec = tmp_path / "c.toml"
    spec.write_text("[campaign]\nduration_s = 0.5\ncases = 4\n")
    r = _cli("campaign", str(spec), "--scheduler", "synchronous", "--out", str(tmp_path / "o"), "--json")
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj["cases"] == 4 and obj["passed"] + obj["failed"] == 4
    table = pq.read_table(obj["results"]).to_pylist()
    assert len(table) == 4 and sum(t["passed"] for t in table) == obj["passed"]
    w = obj["worst"][0]
    cmd = w["reproduce"].split()[1:] + ["--json", "--out", str(tmp_path / "r")]
    r2 = _cli(*cmd)
    assert r2.returncode == 0, r2.stderr
    again = json.loads(r2.stdout)["worst"][0]
    assert again["index"] == w["index"] and again["peak_stroke_ratio"] == w["peak_stroke_ratio"]


@pytest.mark.parametrize("args,field", [
    (["--scheduler", "tcp://127.0.0.1:9"], "tcp://127.0.0.1:9"),
    (["--workers", "0"], "--workers"),
    (["--cases", "0"], "campaign.cases"),
])
def test_bad_input_one_line_exit_2(tmp_path, args, field):
    r = _cli("campaign", "--out", str(tmp_path / "o"), *args)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and field in r.stderr, r.stderr
