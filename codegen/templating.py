"""The one template loader and Jinja2 environment of the package.

Every rendered file (the float/double C, the fixed-point C, the CAN frame and node C, the DBC, the
build files) comes from ``templates/`` (installed as the package ``codegen.templates``) through
:func:`environment`. Template names are paths below that folder: ``upper.c.j2``,
``fixed/fixed.c.j2``, ``can/suspension.dbc.j2``.

The families differ only in whitespace control, which their templates were written for: the
float/double templates keep block lines as written, the fixed-point and CAN templates trim them
(``trim_blocks``, ``lstrip_blocks``). Those are :meth:`jinja2.Environment.overlay` s of the one
environment: same loader, undefined policy (:class:`jinja2.StrictUndefined`, a missing variable
is an error, never an empty string), filters and globals.
"""

from __future__ import annotations

import functools
import importlib
from pathlib import Path

FAMILIES = ("c", "fixed", "can", "html")


def template_dir() -> Path:
    """The templates folder of this copy of the package: ``codegen/templates`` of an installed wheel,
    the checkout's ``templates/`` next to ``codegen/``, or the package ``codegen.templates`` an
    editable install maps (checked in that order, so a checkout on ``PYTHONPATH`` renders its own
    templates even where an editable install of another checkout exists)."""
    here = Path(__file__).resolve().parent
    for cand in (here / "templates", here.parent / "templates"):
        if (cand / "upper.c.j2").is_file():
            return cand
    try:
        mod = importlib.import_module("codegen.templates")
        for p in getattr(mod, "__path__", []):
            if (Path(p) / "upper.c.j2").is_file():
                return Path(p)
    except ModuleNotFoundError:
        pass
    raise FileNotFoundError("templates not found: neither codegen/templates, ./templates nor the package "
                            "codegen.templates holds upper.c.j2 (reinstall with `pip install -e .`)")


def _lit(context, x) -> str:
    """Filter ``lit``: the number ``x`` as a C literal of the template's own arithmetic, by the
    ``lit`` function of the render context (e.g. :func:`codegen.emit.c_literal` for float)."""
    return context["lit"](x)


@functools.lru_cache(maxsize=1)
def _base():
    import jinja2
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(template_dir())),
                             undefined=jinja2.StrictUndefined, trim_blocks=False,
                             keep_trailing_newline=True, autoescape=False)
    env.filters["lit"] = jinja2.pass_context(_lit)
    return env


@functools.lru_cache(maxsize=None)
def environment(family: str = "c"):
    """The environment for a template family: "c" (float/double C, build files, README), "fixed"
    or "can" (block lines trimmed). The returned object is shared: do not modify it."""
    if family not in FAMILIES:
        raise ValueError(f"template family {family!r}: allowed one of {', '.join(FAMILIES)}")
    base = _base()
    if family == "html":  # the code-generation report: HTML-escaped substitutions
        return base.overlay(trim_blocks=True, lstrip_blocks=True, autoescape=True)
    return base if family == "c" else base.overlay(trim_blocks=True, lstrip_blocks=True)


def render(name: str, family: str = "c", **context) -> bytes:
    """Render the template ``name`` (path below ``templates/``) to UTF-8 bytes."""
    return environment(family).get_template(name).render(**context).encode()
