"""`gen-controller simulate`: JSON keys, CSV output, one-line errors with exit code 2."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from codegen.cli import main as _main


def main(argv: list[str]) -> int:
    """The process's exit code: argparse exits (SystemExit) on a value outside an option's choices."""
    try:
        return _main(argv)
    except SystemExit as exc:
        return exc.code

JSON_KEYS = {"scheme", "road", "peak_body_acc", "rms_body_acc", "rms_body_acc_wk", "peak_stroke_ratio",
             "peak_tyre_load_ratio", "peak_force_ratio", "avg_power_regen_w", "avg_power_eq25_w",
             "constraints_ok"}


def test_json_output(capsys):
    assert main(["simulate", "--scheme", "S1", "--duration", "1.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert JSON_KEYS <= set(out)
    assert out["scheme"] == "S1" and out["road"] == "bump" and out["mode"] == "paper"
    assert out["constraints_ok"] is True


def test_table_and_csv(tmp_path, capsys):
    f = tmp_path / "series.csv"
    assert main(["simulate", "--scheme", "passive-short", "--road", "iso8608", "--class", "B",
                 "--speed", "50", "--duration", "0.5", "--seed", "3", "--csv", str(f), "--csv-every", "5"]) == 0
    text = capsys.readouterr().out
    assert "iso8608-B" in text and "avg_power_regen_w" in text
    with open(f) as fh:
        rows = list(csv.reader(fh))
    assert rows[0][0] == "t_s" and "body_acc_m_s2" in rows[0]
    t = np.array([float(r[0]) for r in rows[1:]])
    # the CSV's %.10g: 5e-10 relative, inside approx's default rel 1e-6
    assert len(t) == 5000 // 5 + 1 and t[1] == pytest.approx(5e-4)


@pytest.mark.parametrize("argv, field", [
    (["--road", "iso8608", "--class", "Z"], "--class"),
    (["--road", "iso8608", "--speed", "-10"], "--speed"),
    (["--duration", "0"], "--duration"),
    (["--road", "gravel"], "--road"),
    (["--mode", "printed"], "--mode"),
    (["--road", "iso8608", "--duration", "1e9"], "--duration"),
    (["--road", "bump", "--seed", "3"], "--seed"),
    (["--road", "step", "--class", "C"], "--class"),
    (["--csv", "/"], "--csv"),
])
def test_bad_input_one_line_exit_2(capsys, argv, field):
    assert main(["simulate", "--scheme", "S1", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err and "Traceback" not in err


def test_bad_scheme(capsys):
    assert main(["simulate", "--scheme", "S9"]) == 2
    assert "--scheme" in capsys.readouterr().err


def test_missing_design_exit_2_subprocess():
    """Rigorous at the paper's bump energy is infeasible (docs/design-notes.md#energy-to-peak-guarantee): no design, one line, exit 2."""
    p = subprocess.run([sys.executable, "-m", "codegen", "simulate", "--scheme", "S1", "--mode", "rigorous",
                        "--duration", "0.5"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "infeasible" in p.stderr and "Traceback" not in p.stderr
    assert p.stdout == ""


def test_passive_refuses_design_options(capsys):
    assert main(["simulate", "--scheme", "passive", "--mode", "rigorous"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--mode" in err
    assert main(["simulate", "--scheme", "passive-short", "--design-envelope"]) == 2
    assert "--design-envelope" in capsys.readouterr().err
