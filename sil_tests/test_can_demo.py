"""`gen-controller can-demo`: outputs, and one-line errors for bad options."""

from __future__ import annotations

import json
import subprocess
import sys

import can
import pytest

from codegen.canbus import vcan


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "codegen", "can-demo", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


@pytest.mark.parametrize("args, field", [(["--scheme", "S9"], "--scheme"), (["--road", "moon"], "--road")])
def test_bad_option_is_one_line_exit_2(tmp_path, args, field):
    r = _cli(*args, "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and field in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.vcan
def test_demo_writes_log_csv_plot_and_summary(tmp_path):
    reason = vcan.unavailable_reason()
    if reason:
        pytest.fail(reason, pytrace=False)
    out = tmp_path / "demo"
    r = _cli("--scheme", "S1", "--road", "bump", "--duration", "1.0", "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / ".gen-controller-output").is_file()             # the folder is stamped as ours
    names = {p.name for p in out.iterdir()} - {".gen-controller-output"}
    assert names == {"bus.log", "bus.csv", "bus.png", "summary.txt", "summary.json", "suspension.dbc",
                     "harness.dbc"}
    msgs = list(can.LogReader(str(out / "bus.log")))          # python-can reads the candump log
    assert sum(m.arbitration_id == 0x111 for m in msgs) == 1000
    rows = (out / "bus.csv").read_text().splitlines()
    assert len(rows) == len(msgs) + 1 and rows[0].startswith("timestamp_s,interface,id,message")
    js = json.loads((out / "summary.json").read_text())
    assert js["identical_to_quantised_sil"] is True
    m = js["metrics"]["peak_body_acc"]
    assert m["bus"] == m["sil_quantised"]
    assert (out / "bus.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
