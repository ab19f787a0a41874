"""`--json` on every subcommand: one strict JSON object on stdout, run as a real process.

Each command runs as ``python -m codegen`` with PYTHONPATH set to this checkout. Its stdout must
hold exactly one JSON object that parses in strict mode (a NaN or Infinity token fails the test),
and what it reports is checked against something independent: the sha256 of each written file
against hashlib on the file on disk, the list of files against the folder, check's staleness
against a byte altered in a copy of generated/, the params digest against codegen.params.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from codegen import params as P

ROOT = Path(__file__).resolve().parents[1]
RESERVED = {"command", "written", "warnings", "timings_s"}


def _reject(token: str):
    raise AssertionError(f"non-strict JSON token {token} on stdout")


def strict_json(text: str) -> dict:
    """Exactly one JSON object in ``text`` (whitespace around it only), strictly parsed."""
    dec = json.JSONDecoder(parse_constant=_reject)
    obj, end = dec.raw_decode(text.lstrip())
    assert text.lstrip()[end:].strip() == "", f"more than one JSON value on stdout: {text[end:][:200]!r}"
    assert isinstance(obj, dict), f"stdout holds a {type(obj).__name__}, not an object"
    return obj


def cli(*args: str, cwd: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=timeout, stdin=subprocess.DEVNULL)


def run_json(*args: str, rc: int = 0, cwd: Path | None = None) -> dict:
    r = cli(*args, "--json", cwd=cwd)
    assert r.returncode == rc, r.stderr[-3000:]
    obj = strict_json(r.stdout)
    assert RESERVED <= set(obj), sorted(obj)
    assert isinstance(obj["warnings"], list) and all(isinstance(w, str) for w in obj["warnings"])
    for w in obj["warnings"]:  # also printed on stderr
        assert w in r.stderr
    t = obj["timings_s"]
    assert t["total"] >= 0 and all(isinstance(v, float) and 0 <= v <= t["total"] + 1e-6
                                   for k, v in t.items()), t
    return obj


def assert_written(obj: dict, root: Path, cwd: Path | None = None) -> dict[str, str]:
    """Every reported file exists with that size and sha256; together they are the folder."""
    got = {}
    for w in obj["written"]:
        p = Path(w["path"])
        p = p if p.is_absolute() else (cwd or Path.cwd()) / p
        data = p.read_bytes()
        assert w["sha256"] == hashlib.sha256(data).hexdigest(), p
        assert w["bytes"] == len(data), p
        got[p.resolve().relative_to(root.resolve()).as_posix()] = w["sha256"]
    on_disk = {q.relative_to(root).as_posix() for q in root.rglob("*") if q.is_file()}
    assert set(got) == on_disk
    return got


def test_strict_parser_rejects_nan():
    with pytest.raises(AssertionError, match="NaN"):
        strict_json('{"x": NaN}')
    with pytest.raises(AssertionError, match="more than one"):
        strict_json('{"x": 1}\n{"y": 2}')


def test_config_show_and_schema_json():
    obj = run_json("config", "show", "--config", str(ROOT / "examples" / "heavier_car.toml"))
    assert obj["command"] == "config show"
    prm = P.load(ROOT / "examples" / "heavier_car.toml")
    assert obj["params_sha256"] == prm.digest()
    assert P.from_dict({k: {kk: vv for kk, vv in v.items()} for k, v in obj["config"].items()}).digest() \
        == prm.digest()
    assert obj["written"] == []
    sch = run_json("config", "schema")
    assert sch["command"] == "config schema"
    assert sch["schema"]["$schema"] == "https://json-schema.org/draft/2020-12/schema"


def test_synth_json():
    obj = run_json("synth", "--scheme", "S1")
    assert obj["command"] == "synth" and obj["scheme"] == "S1"
    assert obj["params_sha256"] == P.load(None).digest()
    assert obj["written"] == [] and "synthesis" in obj["timings_s"]
    # gamma bounds the verified norm (both reported; the bound is the LMI's)
    assert obj["hinf_norm_verified"] <= obj["gamma"] * (1 + 1e-3)
    # the reported numbers are those of the reported controller: closed loop formed here with
    # python-control's LFT, H-inf norm by SLICOT AB13DD (tol 1e-10; rel 1e-6 as in test_synthesis.py),
    # the generalized-H2 norms from a Gramian solved here, the poles as eigenvalues
    import control
    import scipy.linalg as sla
    from slycot import ab13dd

    from codegen.plant import plant
    prm = P.load(None)
    p = plant(prm, "S1")
    k = {m: np.atleast_2d(np.array(obj["controller"][m], float)) for m in "ABCD"}
    G = control.ss(p.A, np.hstack([p.B1, p.B2]), np.vstack([p.C1, p.C2, p.Cy]),
                   np.block([[p.D11, p.D12], [p.D21, p.D22], [p.Dy, np.zeros((2, 1))]]))
    cl = G.lft(control.ss(k["A"], k["B"], k["C"], k["D"]), nu=1, ny=2)
    nz = p.C1.shape[0]
    A, B, C, D = (np.asarray(m, float) for m in (cl.A, cl.B, cl.C, cl.D))
    n = A.shape[0]
    # SLICOT ab13dd's own relative accuracy 1e-10; the comparison below allows the 1e-9 bisection of
    # verify.hinf_norm x 1000
    g, _ = ab13dd("C", "I", "N", "D", n, 1, nz, A, np.eye(n), B, C[:nz], D[:nz], tol=1e-10)
    assert obj["hinf_norm_verified"] == pytest.approx(float(g), rel=1e-6)
    W = sla.solve_continuous_lyapunov(A, -B @ B.T)
    C4 = C[nz:nz + 3]
    # Lyapunov solve (Bartels-Stewart) vs the package's: both backward stable, cond(W) ~1e3 -> ~1e-12; 1e-6 is
    # the JSON's 7 digits
    assert obj["gh2_norms"] == pytest.approx(list(np.sqrt(np.diag(C4 @ W @ C4.T))), rel=1e-6)
    # one multiplication by sqrt(rho) each: a few ulps
    assert obj["peak_bounds_verified"] == pytest.approx([math.sqrt(obj["rho"]) * x for x in obj["gh2_norms"]], rel=1e-12)
    got = np.sort_complex([complex(*z) if isinstance(z, list) else complex(z) for z in obj["closed_loop_poles"]])
    assert got.size == n
    # poles of the same matrix up to eigenvalue conditioning (1e-6 relative of the largest |pole|)
    assert np.allclose(got, np.sort_complex(np.linalg.eigvals(A)), rtol=0, atol=1e-6 * np.max(np.abs(got)))


def test_synth_infeasible_json_then_one_line_error():
    """An infeasible design: the solver's findings as one object on stdout, the error on stderr."""
    obj = run_json("synth", "--scheme", "S1", "--mode", "rigorous", rc=2)
    assert obj["feasible"] is False and obj["envelope"]["rho_max"] < obj["rho"]
    # the same decimal arithmetic (Am^2 pi^2 V / 2L): a few ulps; approx's default rel 1e-6 is slack only
    assert obj["rho"] == pytest.approx(P.load(None).rho_bump)


def test_simulate_json_and_csv_sha256(tmp_path):
    f = tmp_path / "s.csv"
    obj = run_json("simulate", "--scheme", "S1", "--duration", "0.5", "--csv", str(f), "--csv-every", "2")
    assert obj["command"] == "simulate" and obj["road"] == "bump"
    assert_written(obj, tmp_path)
    rows = list(csv.reader(io.StringIO(f.read_text())))
    assert len(rows) - 1 == 5000 // 2 + 1
    # a metric recomputed from the CSV written
    col = rows[0].index("stroke_ratio")
    peak = max(abs(float(r[col])) for r in rows[1:])
    # CSV at 10 digits but every 2nd sample (--csv-every 2): the peak between kept samples is missed by ~(w
    # 2h)^2 / 8 ~ 2e-4 at 10 Hz; 1e-3
    assert peak == pytest.approx(obj["peak_stroke_ratio"], rel=1e-3)


def test_simulate_csv_to_stdout():
    r = cli("simulate", "--scheme", "passive-short", "--duration", "0.2", "--csv", "-", "--csv-every", "10")
    assert r.returncode == 0, r.stderr
    rows = list(csv.reader(io.StringIO(r.stdout)))
    assert rows[0][:2] == ["t_s", "stroke_m"] and len(rows) - 1 == 2000 // 10 + 1
    # the CSV's %.10g: 5e-10 relative, inside approx's default rel 1e-6
    assert float(rows[-1][0]) == pytest.approx(0.2)
    assert "peak_body_acc" in r.stderr          # the metrics table moved to stderr


def test_simulate_never_prints_nan():
    """The run that printed NaN for every metric: now either finite metrics (exit 0) or one line
    naming the diverged signal and its time (exit 2), never a NaN token."""
    r = cli("simulate", "--scheme", "S2", "--mode", "hinf", "--road", "iso8608", "--class", "E",
            "--speed", "60", "--duration", "20", "--json")
    assert "NaN" not in r.stdout and "Infinity" not in r.stdout
    if r.returncode == 0:
        obj = strict_json(r.stdout)
        nums = [v for v in obj.values() if isinstance(v, float) or v is None]
        assert None not in nums and all(np.isfinite(nums))
    else:
        from codegen.cli.simulate import CSV_COLUMNS
        assert r.returncode == 2 and r.stdout == ""
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
        assert "diverged" in r.stderr and " at t = " in r.stderr
        assert any(f" {c} = " in r.stderr for c in CSV_COLUMNS)


def test_check_finite_names_signal_and_time():
    """A run with one non-finite sample: the error names that signal and its sample time."""
    from codegen import road as R
    from codegen.cli.simulate import check_finite
    from codegen.errors import UserError
    from codegen.simulate import run

    prm = P.load(None)
    res = run(prm, "S1", R.bump(prm, duration=0.05), "paper")
    check_finite(res)                           # a finite run passes
    k = 123
    res.current[k + 5] = np.inf
    res.i_ref[k] = np.nan                        # the earlier one is reported
    with pytest.raises(UserError) as exc:
        check_finite(res)
    msg = str(exc.value)
    assert "i_ref_a = nan" in msg and f"t = {res.t[k]:.6g} s" in msg and "\n" not in msg


def test_nonfinite_result_becomes_null_with_warning(capsys):
    from codegen.cli.output import Run

    r = Run("x", json_mode=True)
    r.finish({"a": 1.5, "b": {"c": float("nan")}, "d": [float("-inf"), np.float64(2.0)]})
    out = capsys.readouterr()
    obj = strict_json(out.out)
    assert obj["a"] == 1.5 and obj["b"]["c"] is None and obj["d"] == [None, 2.0]
    assert any("b.c" in w for w in obj["warnings"]) and any("d[0]" in w for w in obj["warnings"])
    assert "b.c" in out.err


def test_emit_json(tmp_path):
    out = tmp_path / "e"
    obj = run_json("emit", "--scheme", "S2", "--precision", "fixed32", "--out", str(out))
    assert obj["command"] == "emit" and obj["precision"] == "fixed32" and obj["scheme"] == "S2"
    got = assert_written(obj, out)
    man = json.loads((out / "manifest.json").read_text())
    for name, sha in man["files"].items():       # the manifest's own record agrees
        assert got[name] == sha
    assert obj["params_sha256"] == man["inputs_sha256"] == P.load(None).digest()


def test_generate_json(tmp_path):
    obj = run_json("generate", "--out", "gen", cwd=tmp_path)
    assert obj["command"] == "generate" and set(obj["emissions"]) == {"S1", "S2", "S3"}
    got = assert_written(obj, tmp_path / "gen", cwd=tmp_path)
    # each scheme's files, its manifest and its ownership stamp, and the stamp of the whole tree
    assert len(got) == 1 + sum(len(json.loads((tmp_path / "gen" / s / "manifest.json").read_text())["files"]) + 2
                               for s in ("S1", "S2", "S3"))


def test_check_json_reports_real_staleness(tmp_path):
    copy = tmp_path / "generated"
    shutil.copytree(ROOT / "generated", copy)
    ok = run_json("check", "--dir", str(copy))
    assert ok["command"] == "check" and ok["status"] == "up-to-date" and ok["stale_files"] == []
    assert ok["written"] == []
    victim = copy / "S2" / "regen_s2_upper.c"
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x01               # one bit of one byte
    victim.write_bytes(bytes(data))
    stale = run_json("check", "--dir", str(copy), rc=1)
    assert stale["status"] == "stale"
    assert stale["stale_files"] == ["S2/regen_s2_upper.c"]
    assert stale["differences"] == ["changed S2/regen_s2_upper.c"]


def test_report_json(tmp_path):
    out = tmp_path / "rep"
    obj = run_json("report", "--out", str(out))
    assert obj["command"] == "report"
    assert_written(obj, out)
    assert obj["figures"] == sorted(p.name for p in out.glob("*.png"))
    on_disk = json.loads((out / "metrics.json").read_text())
    assert [r["label"] for r in obj["metrics"]["bump"]] == [r["label"] for r in on_disk["bump"]]
    assert obj["metrics"] == on_disk
    # a value, not only the keys: S1's peak stroke ratio on the bump recomputed here by simulating the
    # packaged design with the simulator's public API (same inputs; rel 1e-9 = rounding of the JSON's
    # shortest-repr floats, which round-trip exactly, plus the simulator's own determinism)
    from codegen import road, simulate
    from codegen.energy import metrics
    prm = P.load(None)
    s1 = next(r for r in obj["metrics"]["bump"] if r["label"] == "S1")
    res = simulate.run(prm, "S1", road.bump(prm, duration=s1["duration_s"]))
    m = metrics(res, prm)
    # same simulation recomputed in this process (deterministic C kernel): equal but for the JSON's repr round
    # trip
    assert s1["peak_stroke_ratio"] == pytest.approx(m["peak_stroke_ratio"], rel=1e-9)
    # and the stroke ratio is the peak stroke over hmax, recomputed from the series
    assert m["peak_stroke_ratio"] == pytest.approx(np.max(np.abs(res.states[:, 0])) / prm.limits.hmax, rel=1e-12)


def test_can_demo_json(tmp_path):
    from codegen.canbus import vcan

    reason = vcan.unavailable_reason()
    if reason:
        pytest.fail(reason, pytrace=False)
    out = tmp_path / "demo"
    obj = run_json("can-demo", "--scheme", "S1", "--road", "bump", "--duration", "1.0", "--out", str(out))
    assert obj["command"] == "can-demo"
    assert_written(obj, out)
    summary = json.loads((out / "summary.json").read_text())
    assert obj["identical_to_quantised_sil"] is summary["identical_to_quantised_sil"] is True
    assert obj["metrics"] == summary["metrics"]
    assert {"build", "bus", "reference"} <= set(obj["timings_s"])


def test_robust_json(tmp_path):
    cfg = tmp_path / "box.toml"
    cfg.write_text("[robust]\nku = 0.0\nks = 0.0\ncs = 0.0\nresistance = 0.0\n")  # ms, phi: 4 vertices
    obj = run_json("robust", "--scheme", "S1", "--config", str(cfg), "--road-duration", "0.2")
    assert obj["box"] == {"ms": [320.0, 450.0], "phi": [85.5, 94.5]}
    assert len(obj["vertices"]) == 4 and obj["written"] == []
    for w in obj["worst"]:
        assert w["worst"] == max(v[w["metric"]] for v in obj["vertices"])


def test_campaign_json(tmp_path):
    out = tmp_path / "out"
    obj = run_json("campaign", "--cases", "3", "--scheduler", "synchronous", "--out", str(out))
    assert obj["cases"] == 3 and obj["passed"] + obj["failed"] == 3
    assert obj["results"] == str(out / "results.parquet")
    assert_written(obj, out)
    assert all(w["reproduce"].startswith("gen-controller campaign") for w in obj["worst"])


def test_can_node_json(tmp_path):
    """An ECU node alone on python-can's virtual bus (the node C through ctypes): no traffic, so it
    ends at its idle timeout with exit 3, and --json prints its report as one object."""
    obj = run_json("can-node", "ecu", "--bus", "virtual", "--channel", "nobody-here", "--idle-timeout", "0.3",
                   "--build-dir", str(tmp_path / "build"), rc=3)
    assert obj["command"] == "can-node" and obj["role"] == "ecu" and obj["exit_code"] == 3
    assert obj["report"]["node"] == "SUSP_ECU" and obj["report"]["exit"] == "idle timeout"
    assert obj["report"]["cycles"] == 0 and obj["written"] == []


@pytest.mark.slow
def test_pareto_json(tmp_path):
    """Two front points on 2 s of road: the issue's object, metrics from the SIL runs, the files."""
    out = tmp_path / "front"
    obj = run_json("pareto", "--points", "2", "--duration", "2", "--out", str(out))
    assert {"road", "points", "passive", "paper"} <= set(obj)
    assert obj["road"]["iso_class"] == "C" and obj["road"]["duration_s"] == 2.0
    assert len(obj["points"]) == 2 and set(obj["paper"]) == {"S1", "S2", "S3"}
    for p in obj["points"]:
        assert {"weights", "rms_body_acc_wk", "rms_body_acc", "avg_power_regen_w", "peak_stroke_ratio_bump",
                "constraints_ok_bump", "voltage_saturation_fraction", "controller"} <= set(p)
        assert set(p["controller"]) == {"A", "B", "C", "D"}
    # sorted by recovered power; the second point is the high-power end
    assert obj["points"][0]["avg_power_regen_w_predicted"] < obj["points"][1]["avg_power_regen_w_predicted"]
    files = assert_written(obj, out)
    assert {"pareto.json", "pareto.csv", "pareto.png"} <= set(files)
    assert json.loads((out / "pareto.json").read_text())["points"] == obj["points"]


def test_every_subcommand_has_json():
    """No subcommand without --json (a new one must add it, and a test above)."""
    import argparse

    from codegen.cli import build_parser

    def leaves(parser, prefix=""):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            yield prefix, parser
        for a in subs:
            for name, p in a.choices.items():
                yield from leaves(p, f"{prefix} {name}".strip())

    names = []
    for name, p in leaves(build_parser()):
        names.append(name)
        assert any("--json" in a.option_strings for a in p._actions), f"`{name}` has no --json option"
    tested = {"config show", "config schema", "synth", "simulate", "emit", "generate", "check", "report",
              "can-demo", "can-node", "fmu", "robust", "campaign", "pareto"}
    assert set(names) <= tested, f"subcommands without a --json test here: {set(names) - tested}"
