"""`gen-controller report`: the real report on a shortened random road, files and contents."""

from __future__ import annotations

import json
import struct

import pytest

from codegen.cli import main
from codegen.fsutil import stamp_bytes

FIGURES = ("bump_body_acc.png", "bump_stroke_ratio.png", "bump_tyre_load_ratio.png", "bump_force.png",
           "bump_current.png", "road_time.png", "road_psd.png", "powers.png", "tradeoff.png",
           "comfort_energy.png")


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", data[16:24])
    return w, h


@pytest.mark.slow
def test_report_end_to_end(tmp_path, capsys):
    cfg = tmp_path / "short.toml"
    cfg.write_text("[road]\nduration = 4.0\n")
    out = tmp_path / "rep"
    (out).mkdir()
    (out / ".gen-controller-output").write_bytes(stamp_bytes("report"))  # an earlier report (stamped):
    (out / "report.md").write_text("old")                                # replaced as a whole, atomically
    (out / "stale.txt").write_text("old")
    # the front's tasks on a 2-process LocalCluster (test_cli_json's report runs them in process)
    assert main(["report", "--config", str(cfg), "--out", str(out), "--workers", "2"]) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and cap.out == ""          # quiet when not on a terminal
    names = {p.name for p in out.iterdir()}
    assert set(FIGURES) | {"report.md", "metrics.json"} <= names and "stale.txt" not in names
    for f in FIGURES:
        w, h = _png_size((out / f).read_bytes())
        assert w >= 600 and h >= 400, f
    md = (out / "report.md").read_text()
    for needle in ("80.64", "10.07", "1.78", "eq. (25)", "docs/design-notes.md#road-roughness", "docs/design-notes.md#recovered-power-sign", "paper", "rigorous",
                   "hits the bump stop", "ISO 8608 class C", "## Comfort versus energy",
                   "docs/design-notes.md#comfort-energy-design", "against passive"):
        assert needle in md, needle
    data = json.loads((out / "metrics.json").read_text())
    labels = [r["label"] for r in data["bump"]]
    assert labels[:5] == ["passive", "passive-short", "S1", "S2", "S3"] and "S1 rigorous" in labels
    bump = {r["label"]: r for r in data["bump"]}
    assert not bump["passive"]["constraints_ok"]              # the paper's claim
    road = {r["label"]: r for r in data["road"]}
    # duration = n steps x h with h = 1e-4: a few ulps; approx's default rel 1e-6 is slack only
    assert all(r["duration_s"] == pytest.approx(4.0) for r in road.values())
    front = data["comfort_front"]
    assert len(front["points"]) == 6 and set(front["paper"]) == {"S1", "S2", "S3"}
    # rigorous designs on the bump they guarantee: the guarantee holds in simulation
    assert data["envelope"] and all(r["constraints_ok"] for r in data["envelope"])


def test_report_bad_out(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["report", "--out", str(f / "sub")]) == 2
    assert "--out" in capsys.readouterr().err


@pytest.mark.parametrize("argv, field", [(["--workers", "0"], "--workers"), (["--workers", "65"], "--workers"),
                                         (["--scheduler", "tcp://127.0.0.1:9"], "--scheduler")])
def test_report_bad_cluster_options(tmp_path, capsys, argv, field):
    """Refused in one line before any simulation; nothing written."""
    assert main(["report", "--out", str(tmp_path / "r"), *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and field in err, err
    assert not (tmp_path / "r").exists()
