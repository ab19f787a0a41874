"""The configuration described from the field metadata of :mod:`codegen.params`.

:func:`to_toml` writes the effective configuration (every section, defaults filled in) as TOML
with each field's unit, range and meaning as a comment; loading it back gives the same
:class:`~codegen.params.Params` (same digest). :func:`json_schema` is a JSON Schema (draft
2020-12) of a config file: types, ranges, choices, units, defaults and docs, from the same
metadata the loader validates with. The cross-field rules (``sampling.rate_lower`` an integer
multiple of ``rate_upper``, ``prewarp_hz`` below Nyquist, ``max_torque >= rated_torque``) are
stated in the schema's ``$comment``; only the loader checks them.
"""

from __future__ import annotations

import dataclasses
import inspect
from typing import Any, Iterator

from . import __version__
from . import params as P

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
CROSS_FIELD_RULES = ("sampling.rate_lower >= sampling.rate_upper and an integer multiple of it; "
                     "sampling.prewarp_hz below sampling.rate_upper / 2; "
                     "motor.max_torque >= motor.rated_torque; "
                     "every vertex of a robust.<name> interval a valid value of <name>")
# optional fields whose effective value Params derives (shown beside "unset" in the TOML)
_DERIVED = {"limits.tyre_static_load": ("tyre_static_load", "N"), "design.rho": ("rho", "m^2/s")}


def _sections(cls: type) -> Iterator[tuple[dataclasses.Field, type | None]]:
    """(field, dataclass type of a sub-section or None) for each field of ``cls``."""
    for f in dataclasses.fields(cls):
        sub = f.default_factory() if f.default_factory is not dataclasses.MISSING else None  # type: ignore[misc]
        yield f, (type(sub) if sub is not None and dataclasses.is_dataclass(sub) else None)


def _doc(cls: type) -> str:
    return " ".join((inspect.getdoc(cls) or "").split())


def _range_text(meta: dict) -> str:
    kind = meta["kind"]
    if kind in ("num", "optnum"):
        left = "(" if meta.get("lo_open") else "["
        return f"{left}{meta['lo']:g}, {meta['hi']:g}]"
    if kind == "int":
        return f"integer in [{meta['lo']}, {meta['hi']}]"
    if kind == "choice":
        return "one of " + ", ".join(meta["choices"])
    if kind == "box":
        return f"relative half-width in [0, 1) or absolute [lo, hi] in the unit of {meta['section']}.<name>"
    return "true or false"


def describe(meta: dict) -> str:
    """One line: unit, allowed values and meaning of a field, e.g. ``kg, (1, 5000]: sprung mass``."""
    unit = meta.get("unit")
    head = ", ".join(x for x in ((unit if unit and unit != "-" else ""), _range_text(meta)) if x)
    return f"{head}: {meta['doc']}" if meta.get("doc") else head


# ---- TOML --------------------------------------------------------------------------------------

def to_toml(params: P.Params, source: str | None = None) -> str:
    """The configuration ``params`` as TOML, every field present (unset optional fields as a
    comment: TOML has no null) with its unit and range as a comment."""
    import tomlkit

    doc = tomlkit.document()
    doc.add(tomlkit.comment(f"Effective configuration of regen-suspension-codegen {__version__}"
                            + (f" (from {source})" if source else " (built-in default)")))
    doc.add(tomlkit.comment(f"params digest {params.digest()}"))
    doc.add(tomlkit.comment(f"Cross-field rules: {CROSS_FIELD_RULES}."))

    def table(obj: Any, cls: type, prefix: str):
        t = tomlkit.table()
        t.add(tomlkit.comment(_doc(cls)))
        subs = []
        for f, sub in _sections(cls):
            path = f"{prefix}.{f.name}"
            if sub is not None:
                subs.append((f.name, sub))
                continue
            meta = dict(f.metadata)
            value = getattr(obj, f.name)
            if value is None:
                derived = ""
                if path in _DERIVED:
                    prop, unit = _DERIVED[path]
                    derived = f" (effective {getattr(params, prop):.6g} {unit})"
                t.add(tomlkit.comment(f"{f.name} = <unset>{derived}   # {describe(meta)}"))
                continue
            item = tomlkit.item(value)
            item.comment(describe(meta))
            t.add(f.name, item)
        for name, sub in subs:  # sub-tables after the keys: [design.pole_region]
            t.add(name, table(getattr(obj, name), sub, f"{prefix}.{name}"))
        return t

    for f, sub in _sections(P.Params):
        doc.add(tomlkit.nl())
        doc.add(f.name, table(getattr(params, f.name), sub, f.name))
    return tomlkit.dumps(doc)


# ---- JSON Schema -------------------------------------------------------------------------------

def _field_schema(meta: dict, default: Any) -> dict:
    kind = meta["kind"]
    s: dict[str, Any] = {}
    if kind in ("num", "optnum"):
        s["type"] = "number" if kind == "num" else ["number", "null"]
        s["exclusiveMinimum" if meta.get("lo_open") else "minimum"] = meta["lo"]
        s["maximum"] = meta["hi"]
    elif kind == "int":
        s.update(type="integer", minimum=meta["lo"], maximum=meta["hi"])
    elif kind == "choice":
        s.update(type="string", enum=list(meta["choices"]))
    elif kind == "box":
        s["oneOf"] = [{"type": "number", "minimum": 0, "exclusiveMaximum": 1},
                      {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
                      {"type": "null"}]
    else:
        s["type"] = "boolean"
    if meta.get("unit") and meta["unit"] != "-":
        s["x-unit"] = meta["unit"]
    s["description"] = describe(meta) + ("; omit for the derived default" if kind == "optnum" else "")
    s["default"] = default
    return s


def json_schema() -> dict:
    """JSON Schema (draft 2020-12) of a configuration file (a TOML document read as JSON data)."""
    def obj_schema(cls: type) -> dict:
        inst = cls()
        props = {}
        for f, sub in _sections(cls):
            props[f.name] = (obj_schema(sub) if sub is not None
                             else _field_schema(dict(f.metadata), getattr(inst, f.name)))
        return {"type": "object", "description": _doc(cls), "properties": props,
                "additionalProperties": False}

    schema = obj_schema(P.Params)
    return {"$schema": SCHEMA_DIALECT,
            "$id": "urn:regen-suspension-codegen:config",
            "title": f"regen-suspension-codegen {__version__} configuration",
            "$comment": f"Every key is optional (missing keys keep their default). Not expressed "
                        f"here, checked by the loader: {CROSS_FIELD_RULES}.",
            **schema,
            "description": "A gen-controller config file (TOML, `--config FILE`): any subset of the "
                           "sections below; every field with its unit and allowed range."}
