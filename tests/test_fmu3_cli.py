"""`gen-controller fmu --fmi-version 3`: the FMI 3.0 FMU on disk as --json reports it, read back by
fmpy; a bad --fmi-version is one line on stderr, exit 2, nothing written."""

from __future__ import annotations

import hashlib
import json
import zipfile

import pytest

from test_cli_json import assert_written, cli, run_json


def test_fmi3_json_reports_what_it_wrote(tmp_path):
    out = tmp_path / "fmu"
    obj = run_json("fmu", "--scheme", "S1", "--precision", "fixed16", "--fmi-version", "3", "--out", str(out))
    files = assert_written(obj, out)
    assert set(files) == {"regen_s1_fixed16.fmu", "manifest.json", ".gen-controller-output"}
    assert obj["fmi_version"] == "3.0" and obj["platforms"] == ["x86_64-linux"]
    fmu = out / "regen_s1_fixed16.fmu"
    man = json.loads((out / "manifest.json").read_text())
    assert man["fmi_version"] == "3.0" and man["fmu_sha256"] == hashlib.sha256(fmu.read_bytes()).hexdigest()
    try:
        from fmpy.model_description import read_model_description
    except ImportError:
        pytest.fail("fmpy is not installed: pip install fmpy (it is in the test extra)", pytrace=False)
    md = read_model_description(str(fmu), validate=True)
    assert md.fmiVersion == "3.0" and md.guid == obj["guid"] == man["guid"]
    with zipfile.ZipFile(fmu) as zf:
        assert "binaries/x86_64-linux/regen_s1_fixed16.so" in zf.namelist()
        assert man["entries"] == {n: hashlib.sha256(zf.read(n)).hexdigest() for n in zf.namelist()}


def test_bad_fmi_version_is_one_line_exit_2(tmp_path):
    out = tmp_path / "out"
    r = cli("fmu", "--scheme", "S1", "--fmi-version", "4", "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and "--fmi-version: invalid choice: '4'" in r.stderr, r.stderr
    assert r.stdout == "" and not out.exists()
