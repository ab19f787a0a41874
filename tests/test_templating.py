"""One template loader and one Jinja environment for the whole package (codegen.templating)."""

from __future__ import annotations

import ast
from pathlib import Path

from codegen import templating

ROOT = Path(__file__).resolve().parent.parent


def test_no_module_builds_its_own_jinja_environment_or_loader():
    """Only codegen/templating.py constructs a jinja2 Environment or loader (an ast walk of every
    module, so a call inside a function counts too)."""
    offenders = []
    for path in (ROOT / "codegen").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                name = getattr(node.func, "attr", getattr(node.func, "id", ""))
                if name in ("Environment", "FileSystemLoader", "PackageLoader", "ChoiceLoader") \
                        and path.name != "templating.py":
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} {name}")
    assert not offenders, offenders


def test_families_share_the_loader_and_differ_only_in_whitespace():
    c, fixed, can = (templating.environment(f) for f in ("c", "fixed", "can"))
    assert fixed.loader is c.loader and can.loader is c.loader
    assert (c.trim_blocks, fixed.trim_blocks, can.lstrip_blocks) == (False, True, True)
    assert fixed.undefined is c.undefined and c.filters["lit"] is fixed.filters["lit"]
    # every template of every family is reachable by its path below the one folder
    for tpl in (templating.template_dir()).rglob("*.j2"):
        name = tpl.relative_to(templating.template_dir()).as_posix()
        assert c.loader.get_source(c, name)[0] == tpl.read_text()


def test_templates_of_this_checkout_are_used():
    """A checkout on PYTHONPATH renders its own templates (not those of another editable install)."""
    assert templating.template_dir() == ROOT / "templates"
