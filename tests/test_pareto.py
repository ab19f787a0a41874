"""codegen.pareto without the solver: interpolation on the front, the acceptance summary, the CSV."""

from __future__ import annotations

import csv
import io

import pytest

from codegen import pareto


def _front():
    pt = lambda pw, wk, **kw: {"avg_power_regen_w": pw, "rms_body_acc_wk": wk, "rms_body_acc": wk * 1.2,
                               "avg_power_regen_w_predicted": pw + 1, "rms_body_acc_wk_predicted": wk,
                               "peak_stroke_ratio_bump": 0.8, "constraints_ok_bump": True,
                               "voltage_saturation_fraction": 0.01, "rms_stroke_m": 0.01,
                               "weights": {"min_power_w": None if pw < 0 else pw, "energy_weight": 0.0},
                               "controller_order": {"before": 8, "after": 6}, **kw}
    return {"points": [pt(-2.0, 0.60), pt(0.5, 0.61), pt(5.0, 0.65), pt(11.0, 0.72), pt(12.0, 0.80),
                       pt(3.0, 0.70)],  # the last one is dominated (worse and less power than 5 W)
            "passive": {"passive": {"rms_body_acc_wk": 0.644, "avg_power_regen_w": 0.0}},
            "paper": {"S1": {"rms_body_acc_wk": 0.747, "avg_power_regen_w": 10.9}}}


def test_wk_on_front_interpolates_the_non_dominated_points():
    f = _front()
    # linear interpolation written here on exact decimal inputs: round-off only (default rel 1e-6)
    assert pareto.wk_on_front(f, 8.0) == pytest.approx(0.65 + (0.72 - 0.65) * 3.0 / 6.0)
    assert pareto.wk_on_front(f, 3.0) == pytest.approx(0.61 + (0.65 - 0.61) * 2.5 / 4.5)  # not 0.70
    assert pareto.wk_on_front(f, 20.0) is None and pareto.wk_on_front(f, -5.0) is None


def test_summary_numbers():
    s = pareto.summary(_front())
    assert s["best"]["rms_body_acc_wk"] == 0.60
    # the same ratio computed here: round-off only (default rel 1e-6)
    assert s["best_vs_passive"] == pytest.approx(0.60 / 0.644 - 1)
    assert s["at_s1_power"]["rms_body_acc_wk"] == 0.72            # best with >= 10.9 W
    assert s["at_s1_power_vs_s1"] == pytest.approx(0.72 / 0.747 - 1)
    assert s["at_zero_power"]["rms_body_acc_wk"] == 0.61          # best with >= 0 W
    assert s["at_zero_power_vs_passive"] == pytest.approx(0.61 / 0.644 - 1)


def test_paper_level_replaces_the_nearest_interior_level_only():
    """with_paper_level: the interior level nearest the paper power moves onto it; the ends, the
    count and a front without interior levels or with the paper power outside stay as they are."""
    d = [None, 2.0, 4.0, 6.0, 8.0]
    assert pareto.with_paper_level(d, 0.0, 4.6) == [None, 2.0, 4.6, 6.0, 8.0]
    assert pareto.with_paper_level(d, 0.0, 7.9) == [None, 2.0, 4.0, 7.9, 8.0]
    assert pareto.with_paper_level(d, 0.0, 0.5) == [None, 0.5, 4.0, 6.0, 8.0]
    assert pareto.with_paper_level(d, 0.0, 8.5) == d and pareto.with_paper_level(d, 1.0, 0.5) == d
    assert pareto.with_paper_level([None, 8.0], 0.0, 4.0) == [None, 8.0]
    assert pareto.with_paper_level([3.0, 5.0, 8.0], 0.0, 4.0) == [3.0, 4.0, 8.0]


def test_csv_has_one_row_per_point():
    rows = list(csv.DictReader(io.StringIO(pareto.csv_text(_front()))))
    assert len(rows) == 6 and tuple(rows[0]) == pareto.CSV_COLUMNS
    assert rows[0]["min_power_w"] == "" and float(rows[2]["min_power_w"]) == 5.0
    assert rows[3]["controller_order"] == "6"


def test_points_and_power_demands_refused_before_any_design():
    from codegen import params as P
    from codegen.errors import ConfigError
    prm = P.load(None)
    with pytest.raises(ConfigError, match="--points"):
        pareto.sweep(prm, points=0)
    with pytest.raises(ConfigError, match="--min-power"):
        pareto.sweep(prm, points=3, min_power=42.2)  # above ku q / 2 = 42.11 W
    with pytest.raises(ConfigError, match="--class"):
        pareto.road_params(prm, iso_class="Z")


def test_limit_entry_bounds_the_front_and_is_reported():
    """The front's ``limit`` entry (codegen.limits, docs/design-notes.md#comfort-limit): the bounds at
    the front's voltage budget and at the 5 % Gaussian RMS, for the best comfort and at S1's power,
    the curve over the front's power range; strict JSON; the report sentence and the figure use it."""
    import json
    import math
    from statistics import NormalDist

    from codegen import limits
    from codegen import params as P
    prm = P.load(None)
    f = _front()
    f["paper"]["S2"] = f["paper"]["S3"] = f["paper"]["S1"]
    f["passive"]["passive-short"] = f["passive"]["passive"]
    f["bounds"] = {"voltage_rms_max_v": 22.0}
    f["road"] = {"iso_class": "C", "speed_kmh": 30.0, "duration_s": 60.0, "seed": 0, "power_input_w": 42.11}
    lim = pareto.limit_entry(prm, f)
    json.dumps(lim, allow_nan=False)
    u5 = 48.0 / NormalDist().inv_cdf(1 - 0.05 / 2)
    # the Gaussian RMS by the standard library's quantile: round-off only (1e-12)
    assert lim["gaussian_rms_v"] == pytest.approx(u5, rel=1e-12)
    direct = limits.comfort_limit(prm, voltage_rms_max=22.0, min_power_w=10.9)["rms_body_acc_wk_bound"]
    # warm-started curve vs a cold single solve: the searches' tolerance (tests/test_limits.py BOUND_REL)
    assert lim["at_s1_power"]["at_budget"]["rms_body_acc_wk_bound"] == pytest.approx(direct, rel=1e-9)
    g = lim["best_comfort"]["at_gaussian"]["rms_body_acc_wk_bound"]
    pas = lim["passive_rms_body_acc_wk_model"]
    assert g < lim["best_comfort"]["at_budget"]["rms_body_acc_wk_bound"] < pas  # more voltage helps
    assert g > 0.75 * pas  # the issue's -25 % is beyond any linear controller saturating <= 5 % (0.567)
    c = lim["curve"]
    assert len(c["power_w"]) == pareto.LIMIT_CURVE_LEVELS and c["power_w"][0] == -2.0 and c["power_w"][-1] == 12.0
    ys = c["rms_body_acc_wk_bound"]
    assert all(a < b for a, b in zip(ys, ys[1:]))  # more power demanded, worse comfort
    f["limit"] = lim
    text = pareto.markdown(f)
    line = next(s for s in text.splitlines() if s.startswith("- Limit"))
    assert f"{g:.3f} m/s^2" in line and "24.5 V" in line and "#comfort-limit" in line
    assert pareto.figure_png(f)[:8] == b"\x89PNG\r\n\x1a\n"
    assert math.isfinite(lim["at_s1_power"]["at_gaussian"]["rms_body_acc_wk_bound"])


def test_limit_entry_without_a_voltage_budget():
    """design.comfort.voltage_rms_max unset: the budget clause is left out of the sentence, the curve
    is the current-input (no budget) bound, lower than with the 5 % Gaussian budget."""
    from codegen import params as P
    f = _front()
    f["paper"]["S2"] = f["paper"]["S3"] = f["paper"]["S1"]
    f["bounds"] = {"voltage_rms_max_v": None}
    f["road"] = {"iso_class": "C", "speed_kmh": 30.0, "duration_s": 60.0, "seed": 0, "power_input_w": 42.11}
    lim = pareto.limit_entry(P.load(None), f)
    assert lim["best_comfort"]["at_budget"]["rms_body_acc_wk_bound"] == 0.0  # the unconstrained infimum
    s1 = lim["at_s1_power"]
    assert s1["at_budget"]["rms_body_acc_wk_bound"] < s1["at_gaussian"]["rms_body_acc_wk_bound"]
    f["limit"] = lim
    line = next(s for s in pareto.markdown(f).splitlines() if s.startswith("- Limit"))
    assert "front's" not in line and "no voltage budget" in line


def _cli(*args, cwd=None):
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=300)


def test_unreachable_scheduler_is_one_line_exit_2(tmp_path):
    r = _cli("pareto", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "--scheduler" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_front_is_the_same_in_process_and_on_two_workers():
    """The same tasks in this process, on a 2-process LocalCluster and on an existing scheduler:
    the same front byte for byte; the first point is the best-comfort bound, the others at the
    evenly spaced power demands."""
    import json

    from dask.distributed import LocalCluster

    from codegen import params as P
    prm = pareto.road_params(P.load(None), duration=2.0)
    t1, t2 = {}, {}
    one = pareto.sweep(prm, points=3, workers=1, timing=t1)
    two = pareto.sweep(prm, points=3, workers=2, timing=t2)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cl:
        three = pareto.sweep(prm, points=3, scheduler=cl.scheduler_address)
    text = [json.dumps(pareto._finite(f), sort_keys=True) for f in (one, two, three)]
    assert text[0] == text[1] == text[2]
    b = one["bounds"]
    p_lo, p_hi = b["best_comfort_power_w_predicted"], b["most_power_w_predicted"]
    demands = [p["weights"]["min_power_w"] for p in one["points"]]
    assert demands[0] is None and one["points"][0]["avg_power_regen_w_predicted"] == p_lo
    want = [p_lo + pareto.TOP * (p_hi - p_lo) * j / 2 for j in (1, 2)]
    # the interior level nearest S1 paper mode's simulated power moved onto it (module docstring)
    p_s1 = one["paper"]["S1"]["avg_power_regen_w"]
    moved = p_lo < p_s1 < want[-1]
    if moved:
        want[0] = p_s1
    # the levels computed here by the docstring's formula: round-off only (default rel 1e-6)
    assert sorted(demands[1:]) == pytest.approx(sorted(want))
    # the point at S1's power, and only it, is designed with fill_voltage_budget (PAPER_LEVEL_FILL)
    fills = [p["weights"]["fill_voltage_budget"] for p in one["points"]]
    assert fills == [moved and p["weights"]["min_power_w"] == p_s1 for p in one["points"]]
    for tm in (t1, t2):
        # two bounds (the first is the first point), the other points, four references
        assert [len(tm["tasks"][k]) for k in ("bound", "point", "reference")] == [2, 2, 4]
        assert tm["total"] >= tm["bounds"] + tm["points"] > 0
    assert t1["start"] == 0.0 and t2["start"] > 0.0


def test_a_failed_point_is_reported_and_left_out(monkeypatch):
    """One point whose design fails (here: every demanded point, forced) leaves the front with the
    others and a ``failed_points`` entry naming its demand and the one-line error; the bounds and
    the references still run."""
    from codegen import params as P
    from codegen.errors import InfeasibleDesign
    real = pareto._point

    def failing(params, scheme, min_power, road, bump_road):
        if min_power is not None:
            raise InfeasibleDesign(f"S1 comfort: forced failure at {min_power:.3f} W")
        return real(params, scheme, min_power, road, bump_road)

    monkeypatch.setattr(pareto, "_point", failing)
    front = pareto.sweep(pareto.road_params(P.load(None), duration=1.0), points=3)
    assert len(front["points"]) == 1 and front["points"][0]["weights"]["min_power_w"] is None
    assert [f["failed"] for f in front["failed_points"]] == [True, True]
    for f in front["failed_points"]:
        assert f["error"] == f"S1 comfort: forced failure at {f['min_power_w']:.3f} W"
    assert set(front["paper"]) == {"S1", "S2", "S3"} and "limit" in front


def test_a_failed_limit_leaves_the_verified_front(tmp_path, monkeypatch, capsys):
    """The limit is a reference beside the front: when its multiplier search fails (forced here),
    the verified points are still written, with the limit left out and a warning naming it."""
    import json

    from codegen import limits
    from codegen.cli import main

    def failing(*a, **k):
        raise limits.LimitError("performance limit: forced failure")
    monkeypatch.setattr(limits, "comfort_limit_curve", failing)
    out = tmp_path / "front"
    assert main(["pareto", "--points", "2", "--duration", "2", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "comfort limit" in err and "forced failure" in err, err
    front = json.loads((out / "pareto.json").read_text())
    assert front["limit"] is None and "forced failure" in front["limit_error"]
    assert len(front["points"]) == 2 and (out / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
