"""Design files (codegen.designs): format, round trip, the packaged designs, and one-line refusals
naming the file and the field (defect 12: a hand-edited controller that no longer verifies)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from codegen import designs as D
from codegen import params as P
from codegen.cli import main
from codegen.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
SCHEMA = json.loads((ROOT / "codegen" / "data" / "design.schema.json").read_text())


def _snapshot(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in d.rglob("*") if p.is_file()}


def _edited(tmp_path, edit, name="edited.json") -> Path:
    doc = json.loads(D.packaged_design_path("S1").read_text())
    edit(doc)
    out = tmp_path / name
    out.write_text(json.dumps(doc))
    return out


def _refused(capsys, argv) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_packaged_designs_are_the_recorded_controllers(scheme):
    """Each packaged design holds exactly the controller and gamma the committed manifest of
    generated/ records, is valid against the shipped schema, and is stamped with the sha256 of the
    built-in synthesis inputs (computed here from the parameter sections directly)."""
    doc = json.loads(D.packaged_design_path(scheme).read_text())
    jsonschema.validate(doc, SCHEMA)
    man = json.loads((ROOT / "generated" / scheme / "manifest.json").read_text())
    assert {k: doc["controller"][k] for k in "ABCD"} == man["controller"]
    assert doc["gamma"] == man["gamma"] and (doc["scheme"], doc["mode"]) == (scheme, "paper")
    prm = P.load(None)
    sections = {k: asdict(getattr(prm, k)) for k in ("vehicle", "motor", "limits", "bump", "design")}
    del sections["design"]["mode"]               # the default mode is not an input of a given mode's LMIs
    del sections["design"]["comfort"]            # read by --mode comfort only
    assert sections["design"]["supply"]["enabled"] is False
    del sections["design"]["supply"]             # off: the supply-aware LMIs are not part of the synthesis
    blob = json.dumps(sections, sort_keys=True, separators=(",", ":"))
    assert doc["synthesis_inputs_sha256"] == hashlib.sha256(blob.encode()).hexdigest()
    # rho recomputed from the same decimal inputs: a few ulps
    assert doc["rho_m2_s"] == pytest.approx(prm.rho, rel=1e-12)
    # the recorded verification summary is that of the controller (independent closed loop here)
    from codegen.plant import plant
    from codegen.synthesis import StateSpace
    from codegen.synthesis.verify import closed_loop
    k = StateSpace(*(np.array(man["controller"][n]) for n in "ABCD"))
    cl = closed_loop(plant(prm, scheme), k)
    # eigenvalues of the same closed loop from repr floats: cond of the slowest pole ~1e3 -> ~1e-13; 1e-9 is
    # slack
    assert max(np.linalg.eigvals(cl.A).real) == pytest.approx(doc["verification"]["max_closed_loop_pole_real"],
                                                             rel=1e-9)
    assert doc["verification"]["hinf_norm"] <= doc["gamma"] * (1 + prm.design.hinf_tolerance)


def test_save_and_load_round_trip_at_full_precision(tmp_path):
    from codegen.synthesis import synthesize_cached
    prm = P.load(None)
    d = synthesize_cached(prm, "S2", "hinf")
    path = D.save_design(d, tmp_path / "s2.json")
    doc = json.loads(path.read_text())
    jsonschema.validate(doc, SCHEMA)
    assert doc["format_version"] == D.FORMAT_VERSION and doc["mode"] == "hinf"
    back = D.load_design(path, prm)
    for n in "ABCD":  # repr floats: bit for bit
        assert np.array_equal(getattr(back.controller, n), getattr(d.controller, n)), n
    # the norm from the round-tripped (bit-identical) controller: the same bisection to a few ulps
    assert back.gamma == d.gamma and back.verification.hinf_norm == pytest.approx(d.verification.hinf_norm,
                                                                                  rel=1e-12)
    # the file is valid for other sampling / road / sensor settings (they do not enter the LMIs)
    other = P.override(prm, "sampling", rate_upper=2000.0, rate_lower=20000.0)
    assert D.load_design(path, other).params is other


def test_design_envelope_round_trip(tmp_path):
    """A rigorous design at its envelope keeps its own rho and envelope through the file."""
    from codegen.synthesis import synthesize_cached
    prm = P.load(None)
    d = synthesize_cached(prm, "S1", "rigorous", True)
    back = D.load_design(D.save_design(d, tmp_path / "r.json"), prm)
    assert back.rho == d.rho < prm.rho and back.envelope == d.envelope and back.mode == "rigorous"


def test_hand_edited_controller_that_no_longer_verifies_names_the_file(tmp_path, capsys):
    """Defect 12: the error names the design file and the field, in one line, exit 2."""
    def edit(doc):
        doc["controller"]["D"][0][0] *= 40.0
        del doc["verification"]
    path = _edited(tmp_path, edit)
    out = tmp_path / "out"
    err = _refused(capsys, ["emit", "--design", str(path), "--out", str(out)])
    assert str(path) in err and "controller" in err and "does not verify" in err, err
    assert not out.exists()
    err = _refused(capsys, ["simulate", "--scheme", "S1", "--design", str(path)])
    assert str(path) in err and "controller" in err


def test_stale_verification_summary_is_refused(tmp_path, capsys):
    def edit(doc):
        doc["controller"]["A"][0][0] *= 1.001      # still verifies, but the summary is now stale
    path = _edited(tmp_path, edit)
    err = _refused(capsys, ["emit", "--design", str(path), "--out", str(tmp_path / "o")])
    assert str(path) in err and "verification." in err


@pytest.mark.parametrize("edit,field", [
    (lambda d: d.pop("gamma"), "'gamma' is a required property"),
    (lambda d: d["controller"]["A"][0].__setitem__(1, "x"), "controller.A[0][1]"),
    (lambda d: d["controller"]["B"][0].append(1.0), "controller.B[0]"),
    (lambda d: d["controller"]["A"].pop(), "controller.A"),          # 3 x 4: not square
    (lambda d: d.__setitem__("format_version", 2), "format_version"),
    (lambda d: d.__setitem__("scheme", "S9"), "scheme"),
    (lambda d: d.__setitem__("extra", 1), "extra"),
    (lambda d: d.__setitem__("synthesis_inputs_sha256", "0" * 64), "synthesis_inputs_sha256"),
    (lambda d: d.__setitem__("rho_m2_s", 0.5), "rho_m2_s"),
])
def test_malformed_design_file_one_line_naming_file_and_field(tmp_path, capsys, edit, field):
    path = _edited(tmp_path, edit)
    err = _refused(capsys, ["emit", "--design", str(path), "--out", str(tmp_path / "o")])
    assert str(path) in err and field in err, err


def test_design_for_other_synthesis_inputs_names_the_differing_field(tmp_path, capsys):
    cfg = tmp_path / "heavy.toml"
    cfg.write_text("[vehicle]\nms = 350.0\n")
    path = D.packaged_design_path("S1")
    err = _refused(capsys, ["emit", "--design", str(path), "--config", str(cfg), "--out", str(tmp_path / "o")])
    assert str(path) in err and "vehicle.ms" in err and "350" in err and "320" in err, err


@pytest.mark.parametrize("content", [b"{not json", b'{"gamma": NaN}', b"\xff\xfe", b"[" * 100000])
def test_unreadable_design_file(tmp_path, capsys, content):
    path = tmp_path / "bad.json"
    path.write_bytes(content)
    err = _refused(capsys, ["emit", "--design", str(path), "--out", str(tmp_path / "o")])
    assert str(path) in err


def test_design_path_errors_name_the_option(tmp_path, capsys):
    for bad in (tmp_path / "missing.json", tmp_path):
        err = _refused(capsys, ["emit", "--design", str(bad), "--out", str(tmp_path / "o")])
        assert "--design" in err and str(bad) in err


def test_design_and_scheme_must_agree(tmp_path, capsys):
    err = _refused(capsys, ["emit", "--scheme", "S2", "--design", str(D.packaged_design_path("S1")),
                            "--out", str(tmp_path / "o")])
    assert "--scheme" in err and "S1" in err
    err = _refused(capsys, ["emit", "--out", str(tmp_path / "o")])
    assert "--scheme" in err


def test_emit_with_the_packaged_design_is_generated(tmp_path):
    out = tmp_path / "s3"
    assert main(["emit", "--design", str(D.packaged_design_path("S3")), "--out", str(out)]) == 0
    assert _snapshot(out) == _snapshot(ROOT / "generated" / "S3")


def test_synth_save_then_emit_and_simulate_with_the_file(tmp_path, capsys):
    """`synth --save` writes what `emit --design` renders: the same bytes as emitting the same mode
    directly (same machine, same solver), and `simulate --design` the same metrics."""
    f = tmp_path / "s1-hinf.json"
    assert main(["synth", "--scheme", "S1", "--mode", "hinf", "--save", str(f)]) == 0
    assert D.read_document(f)["mode"] == "hinf"
    g = tmp_path / "again.json"                  # same design, same file (no timings, no paths)
    assert main(["synth", "--scheme", "S1", "--mode", "hinf", "--save", str(g)]) == 0
    assert g.read_bytes() == f.read_bytes()
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["emit", "--design", str(f), "--out", str(a)]) == 0
    assert main(["emit", "--scheme", "S1", "--mode", "hinf", "--out", str(b)]) == 0
    assert _snapshot(a) == _snapshot(b)
    capsys.readouterr()
    assert main(["simulate", "--scheme", "S1", "--design", str(f), "--json", "--duration", "0.5"]) == 0
    m1 = json.loads(capsys.readouterr().out)
    assert main(["simulate", "--scheme", "S1", "--mode", "hinf", "--json", "--duration", "0.5"]) == 0
    m2 = json.loads(capsys.readouterr().out)
    for m in (m1, m2):  # wall-clock timings differ between runs; every result field must not
        m.pop("timings_s")
    assert m1 == m2 and m1["mode"] == "hinf"


def test_synth_save_refuses_a_bad_path_before_solving(tmp_path, capsys):
    err = _refused(capsys, ["synth", "--scheme", "S1", "--save", str(tmp_path)])
    assert "--save" in err
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    err = _refused(capsys, ["synth", "--scheme", "S1", "--save", str(blocker / "x.json")])
    assert "--save" in err and "Guarantee" not in capsys.readouterr().out
    assert blocker.read_text() == "not a folder"


def test_report_refuses_a_design_no_case_uses(tmp_path, capsys):
    from codegen.synthesis import synthesize_cached
    f = D.save_design(synthesize_cached(P.load(None), "S1", "hinf"), tmp_path / "h.json")
    err = _refused(capsys, ["report", "--design", str(f), "--out", str(tmp_path / "r")])
    assert "--design" in err and "no report case" in err and not (tmp_path / "r").exists()


def test_design_for_uses_the_packaged_design_only_for_the_builtin_inputs():
    prm = P.load(None)
    d = D.design_for(prm, "S1")
    assert d.solver["design_file"].endswith("S1.json")
    # sampling does not enter the synthesis: still the packaged design
    assert "design_file" in D.design_for(P.override(prm, "sampling", rate_upper=500.0), "S1").solver
    # the configured default mode is no synthesis input: `--mode paper` with mode = "hinf" configured
    assert "design_file" in D.design_for(P.override(prm, "design", mode="hinf"), "S1", "paper").solver
    # other synthesis inputs: a fresh synthesis
    assert "design_file" not in D.design_for(P.override(prm, "vehicle", ms=330.0), "S1").solver
    with pytest.raises(ConfigError):
        D.packaged_designs(P.override(prm, "vehicle", ms=330.0))


def test_restamp_keeps_controller_and_is_a_fixed_point_on_the_packaged_designs(tmp_path):
    import shutil
    for s in D.DEFAULT_SCHEMES:
        f = tmp_path / f"{s}.json"
        shutil.copy(D.packaged_design_path(s), f)
        D.restamp(f, P.load(None))
        assert f.read_bytes() == D.packaged_design_path(s).read_bytes()
    # for other synthesis inputs the stamp changes, the controller stays (and must still verify)
    other = P.override(P.load(None), "design", hinf_tolerance=0.002)
    D.restamp(tmp_path / "S1.json", other)
    doc = json.loads((tmp_path / "S1.json").read_text())
    assert doc["synthesis_inputs_sha256"] == D.synthesis_digest(other) != D.synthesis_digest(P.load(None))
    assert doc["controller"] == json.loads(D.packaged_design_path("S1").read_text())["controller"]


def test_can_demo_checks_its_design_file_before_any_bus(tmp_path, capsys):
    def edit(doc):
        doc["controller"]["D"][0][0] *= 40.0
        del doc["verification"]
    path = _edited(tmp_path, edit)
    out = tmp_path / "demo"
    err = _refused(capsys, ["can-demo", "--scheme", "S1", "--design", str(path), "--out", str(out)])
    assert str(path) in err and "does not verify" in err and not out.exists()
    err = _refused(capsys, ["can-demo", "--scheme", "S2", "--design", str(D.packaged_design_path("S1")),
                            "--out", str(out)])
    assert "--scheme" in err and "S1" in err and not out.exists()
