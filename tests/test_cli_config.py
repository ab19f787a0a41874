"""`gen-controller config show|schema`: the TOML loads back into the same parameters; the JSON
Schema, checked with the independent `jsonschema` validator, accepts the defaults and rejects what
the loader rejects."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from codegen import params as P
from codegen.errors import ConfigError

try:
    import jsonschema
except ImportError:  # pragma: no cover - the test extra installs it
    jsonschema = None

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "heavier_car.toml"


def cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True, env=env,
                          timeout=120, stdin=subprocess.DEVNULL)


def _validator():
    if jsonschema is None:
        pytest.fail("the jsonschema package is missing: pip install 'jsonschema>=4.18' (test extra)",
                    pytrace=False)
    r = cli("config", "schema")
    assert r.returncode == 0, r.stderr
    schema = json.loads(r.stdout)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _leaves(obj, prefix=""):
    """(dotted path, field, value) of every leaf field of a Params."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        path = f"{prefix}.{f.name}" if prefix else f.name
        if dataclasses.is_dataclass(v):
            yield from _leaves(v, path)
        else:
            yield path, f, v


@pytest.mark.parametrize("config", [None, EXAMPLE], ids=["default", "heavier_car"])
def test_show_loads_back_to_the_same_params(config):
    r = cli("config", "show", *(["--config", str(config)] if config else []))
    assert r.returncode == 0, r.stderr
    data = tomllib.loads(r.stdout)                       # valid TOML
    want = P.load(config)
    assert P.from_dict(data).digest() == want.digest()
    # every section is there, every field either set or shown as unset with its unit
    for path, f, value in _leaves(want):
        sec, name = path.rsplit(".", 1)
        table = data
        for part in sec.split("."):
            table = table[part]
        if value is None:
            assert name not in table and f"# {name} = <unset>" in r.stdout
        else:
            assert table[name] == (list(value) if isinstance(value, tuple) else value), path  # TOML arrays: lists
        unit = f.metadata.get("unit")
        if unit and unit != "-" and value is not None:
            line = next(ln for ln in r.stdout.splitlines() if ln.startswith(f"{name} = "))
            assert f"# {unit}" in line, line


def test_show_names_the_file_it_cannot_read(tmp_path):
    r = cli("config", "show", "--config", str(tmp_path / "none.toml"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--config" in r.stderr and r.stdout == ""


def test_schema_accepts_the_defaults_and_the_example():
    v = _validator()
    default_toml = tomllib.loads(cli("config", "show").stdout)
    v.validate(default_toml)
    v.validate(tomllib.loads(EXAMPLE.read_text()))
    v.validate(json.loads(json.dumps(P.load(None).to_dict())))   # with the unset fields as null
    v.validate({})                                               # every key is optional


def _bad_values(meta):
    kind = meta["kind"]
    if kind in ("num", "optnum"):
        out = [meta["hi"] * 1.5 + 1.0, "1.0", True]
        out.append(meta["lo"] if meta.get("lo_open") else meta["lo"] - max(1e-3, abs(meta["lo"]) * 0.5))
        return out
    if kind == "int":
        return [meta["hi"] + 1, meta["lo"] - 1, 1.5, "3"]
    if kind == "choice":
        return ["no-such-choice", 1]
    return ["yes", 1]


def test_schema_and_loader_reject_the_same_out_of_range_values():
    """For every field, values outside its range/choices: the loader raises ConfigError naming the
    field, and the independent validator rejects the same document."""
    v = _validator()
    n = 0
    for path, f, _ in _leaves(P.Params()):
        *secs, name = path.split(".")
        for bad in _bad_values(dict(f.metadata)):
            doc = cur = {}
            for s in secs:
                cur = cur.setdefault(s, {})
            cur[name] = bad
            with pytest.raises(ConfigError) as exc:
                P.from_dict(doc)
            assert exc.value.field == path
            assert not v.is_valid(doc), (path, bad)
            n += 1
    assert n > 150
    assert not v.is_valid({"vehicle": {"mass": 300.0}})          # unknown key
    assert not v.is_valid({"tyres": {}})                         # unknown section
    assert not v.is_valid({"vehicle": {"ms": 1e9}})
