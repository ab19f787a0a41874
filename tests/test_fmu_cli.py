"""`gen-controller fmu`: --json result checked against the files on disk and fmpy's reading of the
FMU; bad input is one line on stderr, exit 2, nothing written or corrupted."""

from __future__ import annotations

import hashlib
import json
import zipfile

import pytest

from codegen import params as P
from test_cli_json import ROOT, assert_written, cli, run_json


def test_fmu_json_reports_what_it_wrote(tmp_path):
    out = tmp_path / "fmu"
    obj = run_json("fmu", "--scheme", "S2", "--precision", "double", "--out", str(out))
    files = assert_written(obj, out)
    assert set(files) == {"regen_s2_double.fmu", "manifest.json", ".gen-controller-output"}  # + stamp
    assert obj["command"] == "fmu" and obj["model_identifier"] == "regen_s2_double"
    assert obj["params_sha256"] == P.load(None).digest()
    assert obj["step_size_s"] == 1.0 / P.load(None).sampling.rate_lower
    fmu = out / "regen_s2_double.fmu"
    man = json.loads((out / "manifest.json").read_text())
    assert man["fmu_sha256"] == hashlib.sha256(fmu.read_bytes()).hexdigest()
    try:
        from fmpy.model_description import read_model_description
    except ImportError:
        pytest.fail("fmpy is not installed: pip install fmpy (it is in the test extra)", pytrace=False)
    md = read_model_description(str(fmu), validate=True)
    assert md.guid == obj["guid"] == man["guid"]
    assert md.coSimulation.modelIdentifier == obj["model_identifier"]
    with zipfile.ZipFile(fmu) as zf:
        assert man["entries"] == {n: hashlib.sha256(zf.read(n)).hexdigest() for n in zf.namelist()}


@pytest.mark.parametrize("args,needle", [
    (["--scheme", "S1", "--precision", "fixed64"], "--precision: invalid choice: 'fixed64'"),
    (["--scheme", "S4"], "--scheme: invalid choice: 'S4'"),
    (["--precision", "float"], "--scheme = None"),
    (["--design", str(ROOT / "codegen/data/designs/S1.json"), "--scheme", "S2"], "the --design file is for S1"),
])
def test_bad_options_are_one_line_exit_2(tmp_path, args, needle):
    out = tmp_path / "out"
    r = cli("fmu", *args, "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert r.stdout == "" and not out.exists()


def test_out_on_a_file_or_a_foreign_folder_is_refused_untouched(tmp_path):
    f = tmp_path / "afile"
    f.write_bytes(b"keep")
    r = cli("fmu", "--scheme", "S1", "--out", str(f))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--out" in r.stderr, r.stderr
    assert f.read_bytes() == b"keep"
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    r = cli("fmu", "--scheme", "S1", "--out", str(d))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not written by gen-controller" in r.stderr
    assert [p.name for p in d.iterdir()] == ["notes.txt"]
