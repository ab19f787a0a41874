"""argparse choices for every enumeration, from the project's single source of each; defaults and
the choices shown in --help; a value outside the choices is one line on stderr, exit 2."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from codegen import params as P
from codegen.discretize import METHODS
from codegen.emit import PRECISIONS, TARGETS
from codegen.plant import SCHEMES
from codegen.realize import FORMS
from codegen.road import ISO_CLASSES, KINDS
from codegen.simulate import SCHEME_CHOICES
from codegen.synthesis.design import MODES

ROOT = Path(__file__).resolve().parents[1]

# (subcommand, option) -> the values it must accept, from the module that defines them
EXPECTED = {
    ("synth", "--scheme"): SCHEMES, ("synth", "--mode"): MODES, ("synth", "--solver"): ("clarabel", "scs"),
    ("simulate", "--scheme"): SCHEME_CHOICES,
    ("simulate", "--mode"): tuple(m for m in MODES if m != "printed"),
    ("simulate", "--road"): KINDS, ("simulate", "--class"): tuple(ISO_CLASSES),
    ("simulate", "--upper"): ("discrete", "continuous"),
    ("emit", "--scheme"): SCHEMES, ("emit", "--mode"): tuple(m for m in MODES if m != "printed"),
    ("emit", "--method"): METHODS, ("emit", "--precision"): PRECISIONS, ("emit", "--target"): TARGETS,
    ("emit", "--realization"): FORMS,
    ("can-demo", "--scheme"): SCHEMES, ("can-demo", "--road"): ("bump", "iso8608"),
}
# options that name an enumeration wherever they appear
ENUM_OPTIONS = {"--scheme", "--mode", "--method", "--precision", "--target", "--realization", "--road",
                "--class", "--solver", "--upper", "--bus", "--interface", "--format"}


def cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "codegen", *args], capture_output=True, text=True, env=env,
                          timeout=120, stdin=subprocess.DEVNULL)


def _subparsers():
    from codegen.cli import build_parser

    top = build_parser()
    (sub,) = [a for a in top._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def test_solver_choices_are_the_config_fields():
    field = {f.name: f for f in P.dataclasses.fields(P.DesignSettings)}["solver"]
    assert tuple(field.metadata["choices"]) == EXPECTED[("synth", "--solver")]


def test_every_enumeration_option_has_choices_from_its_source():
    subs = _subparsers()
    seen = set()
    for cmd, parser in subs.items():
        for a in parser._actions:
            for opt in set(a.option_strings) & ENUM_OPTIONS:
                assert a.choices is not None, f"{cmd} {opt} has no argparse choices"
                key = (cmd, opt)
                if key in EXPECTED:
                    assert tuple(a.choices) == tuple(EXPECTED[key]), key
                    seen.add(key)
    assert seen == set(EXPECTED)


@pytest.mark.parametrize("cmd", ["synth", "simulate", "emit", "can-demo", "generate", "check", "report"])
def test_help_shows_choices_and_defaults(cmd):
    r = cli(cmd, "--help")
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())   # argparse wraps lines
    for (c, opt), values in EXPECTED.items():
        if c == cmd:
            assert ", ".join(values) in text, (opt, text)
    assert "--json" in text
    for a in _subparsers()[cmd]._actions:   # an option with a default names it
        if a.default not in (None, False, argparse.SUPPRESS) and a.option_strings != ["-h", "--help"]:
            assert f"(default: {a.default}" in text or f"default ./{a.default}" in text \
                or f"default: {a.default})" in text, (a.option_strings, a.default)


def test_help_says_scs_fails_verification():
    for cmd in ("synth", "emit"):
        text = " ".join(cli(cmd, "--help").stdout.split())
        assert "scs" in text and "fail" in text and "verification" in text, cmd
    assert "fail" in " ".join(cli("synth", "--help").stdout.split()).split("--solver", 2)[-1]


@pytest.mark.parametrize("argv, opt", [
    (["synth", "--scheme", "S9"], "--scheme"),
    (["synth", "--scheme", "S1", "--solver", ""], "--solver"),
    (["emit", "--scheme", "S1", "--precision", "fixed8", "--out", "x"], "--precision"),
    (["emit", "--scheme", "S1", "--target", "avr", "--out", "x"], "--target"),
    (["simulate", "--scheme", "S1", "--road", "gravel"], "--road"),
    (["simulate", "--scheme", "S1", "--upper", "hybrid"], "--upper"),
    (["can-demo", "--road", "sweep"], "--road"),
])
def test_value_outside_choices_is_one_line_exit_2(tmp_path, argv, opt):
    r = subprocess.run([sys.executable, "-m", "codegen", *argv], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert opt in r.stderr and "invalid choice" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_parser_builds_without_the_heavy_modules():
    """Building the parser (every `gen-controller` call) imports no solver: the choices load lazily."""
    code = ("import sys; from codegen.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('cvxpy', 'scipy', 'codegen.synthesis', 'codegen.emit') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_long_invalid_choice_is_not_echoed_whole(tmp_path):
    value = "S" * 100_000   # one argument may hold at most 128 kB
    r = subprocess.run([sys.executable, "-m", "codegen", "simulate", "--scheme", value], capture_output=True,
                       text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and len(r.stderr) < 300, r.stderr[:400]
    assert "--scheme" in r.stderr and "100000 characters" in r.stderr and "'S1'" in r.stderr
