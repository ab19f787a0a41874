"""Designs as inputs: the design file (save, load, verify again) and the choice of the design every
command renders or simulates.

A *design file* is a versioned JSON document (schema ``codegen/data/design.schema.json``, format
version :data:`FORMAT_VERSION`) holding one continuous upper controller in SI units at full
precision (``repr`` floats), the synthesis inputs it was made for (and their sha256), its LMI bound
gamma, the road energy rho of its peak bounds and a summary of its verification. ``gen-controller
synth --save FILE`` writes one (:func:`save_design`); every command that renders or simulates takes
``--design FILE`` (:func:`load_design`), which validates the schema, refuses a file made for other
synthesis inputs and verifies the closed loop again; every refusal is one line naming the file and
the field.

The paper-mode designs of S1, S2 and S3 for the built-in parameters ship as package data
(``codegen/data/designs/S1.json`` ...): :func:`design_for` uses them whenever the synthesis inputs
are the built-in ones, so that an installed wheel, an editable install and a checkout render the
same controllers on every machine (the LMI optimum is unique in gamma, not in the controller:
another BLAS kernel or solver release moves S3's by 20-40 %). ``generated/`` is output only.

This module sits below :mod:`codegen.emit` and :mod:`codegen.simulate` (both import it; it imports
neither).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.resources
import json
import math
import re
from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import __version__
from .errors import ConfigError, UserError, VerificationError

FORMAT = "regen-suspension-codegen design"
FORMAT_VERSION = 1
DEFAULT_SCHEMES = ("S1", "S2", "S3")
SYNTHESIS_SECTIONS = ("vehicle", "motor", "limits", "bump", "design")
"""The parameter sections the LMI synthesis reads; sampling, road, sensors and the current loop
do not enter it (the current loop is designed again for the caller's parameters)."""
SUMMARY_RTOL = 1e-6
MAX_FILE_BYTES = 4 << 20
UNSAVED_SOLVER_KEYS = ("solve_time_s", "design_file")
CONTROLLER_UNITS = "SI: y = [stroke m, body velocity m/s] in, force N out"

__all__ = ["FORMAT", "FORMAT_VERSION", "DesignFileError", "synthesis_inputs", "synthesis_digest",
           "schema", "to_document", "save_design", "load_design", "packaged_design_path",
           "packaged_designs", "design_for", "DEFAULT_SCHEMES"]


class DesignFileError(ConfigError):
    """A design file that cannot be used: one line naming the file, the field and the problem."""

    def __init__(self, path: str | Path, field: str, problem: str):
        self.path = str(path)
        self.field = field
        self.value = self.path
        self.allowed = problem
        UserError.__init__(self, f"design file {self.path!r}: {field}: {problem}")


# ---- synthesis inputs ---------------------------------------------------------------------------

def synthesis_inputs(params) -> dict:
    """{section: fields} of the parameter sections the synthesis reads (:data:`SYNTHESIS_SECTIONS`),
    without ``design.mode`` (only the default choice of mode; the file records its own ``mode``)."""
    out = {name: asdict(getattr(params, name)) for name in SYNTHESIS_SECTIONS}
    out["design"].pop("mode", None)
    # design.comfort is read by --mode comfort only; a comfort design is verified again for the
    # configured params whenever it is loaded (codegen.synthesis.from_controller)
    out["design"].pop("comfort", None)
    if not out["design"].get("supply", {}).get("enabled", True):
        out["design"].pop("supply")  # off: it does not enter the synthesis (digests stay as before)
    return out


def _digest(inputs: dict) -> str:
    blob = json.dumps(inputs, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


def synthesis_digest(params) -> str:
    """sha256 of the canonical JSON of :func:`synthesis_inputs`: a design file is valid for every
    parameter set with this digest (whatever its sampling, road, sensor ranges or current loop)."""
    return _digest(synthesis_inputs(params))


def _first_difference(a, b, path: str = "") -> str | None:
    """Dotted path and both values of the first difference between two JSON-like values."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            sub = f"{path}.{k}" if path else k
            if k not in a or k not in b:
                return f"{sub} {'missing in the file' if k not in a else 'not a parameter'}"
            d = _first_difference(a[k], b[k], sub)
            if d:
                return d
        return None
    return None if a == b else f"{path}: {a!r} in the file, {b!r} configured"


# ---- the file -----------------------------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def schema() -> dict:
    """The JSON Schema of a design file (package data ``codegen/data/design.schema.json``)."""
    return json.loads(importlib.resources.files("codegen").joinpath("data/design.schema.json").read_text())


def _r(x: float) -> float:
    return float(x) + 0.0   # no -0.0 in files


def to_document(design) -> dict:
    """The design file content of a :class:`~codegen.synthesis.Design` (a JSON-ready dict)."""
    v = design.verification
    k = design.controller
    doc = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "generator": f"regen-suspension-codegen {__version__}",
        "scheme": design.scheme, "mode": design.mode,
        "design_envelope": design.envelope is not None,
        "synthesis_inputs_sha256": synthesis_digest(design.params),
        "synthesis_inputs": synthesis_inputs(design.params),
        "rho_m2_s": _r(design.rho), "gamma": _r(design.gamma),
        "controller": {**{n: [[_r(x) for x in row] for row in np.atleast_2d(np.asarray(getattr(k, n), float))]
                          for n in "ABCD"}, "units": CONTROLLER_UNITS},
        "verification": _summary(v),
        "envelope": None if design.envelope is None else {
            "rho_max": _r(design.envelope.rho_max), "bump_height_max_m": _r(design.envelope.bump_height_max_m),
            "best_peak": _r(design.envelope.best_peak), "t_star": _r(design.envelope.t_star)},
        # run-dependent entries left out: the same design gives the same file
        "solver": _jsonable({k: v for k, v in design.solver.items() if k not in UNSAVED_SOLVER_KEYS}),
        "notes": [str(n) for n in design.notes],
    }
    return doc


def _summary(v) -> dict:
    kp = np.asarray(v.controller_poles)
    return {"hinf_norm": _r(v.hinf_norm),
            "hinf_frequency_rad_s": _r(v.hinf_frequency) if math.isfinite(v.hinf_frequency) else None,
            "gh2_norms": [_r(x) for x in v.gh2_norms], "peak_bounds": [_r(x) for x in v.peak_bounds],
            "max_closed_loop_pole_real": _r(np.max(np.asarray(v.closed_loop_poles).real)),
            "max_controller_pole_real": _r(np.max(kp.real)) if kp.size else 0.0}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (bool, str)) or obj is None:
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return str(obj)


_NUMBER_ROW = re.compile(r"\[\s*(-?[0-9][-+0-9.eE]*(?:,\s*-?[0-9][-+0-9.eE]*)*)\s*\]")


def dumps(doc: dict) -> str:
    """The text of a design file: sorted keys, one line per matrix row (diff-friendly)."""
    text = json.dumps(doc, indent=1, sort_keys=True, allow_nan=False)
    return _NUMBER_ROW.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text) + "\n"


def save_design(design, path: str | Path, field_name: str = "--save") -> Path:
    """Write ``design`` as a design file at ``path``, atomically (an existing file is replaced
    only once the new one is complete). Returns the path."""
    from .fsutil import atomic_write_text, check_writable_dir
    path = Path(path)
    if path.is_dir():
        raise ConfigError(field_name, str(path), "must be a file path, not a directory")
    check_writable_dir(path.resolve().parent, field_name)
    atomic_write_text(path, dumps(to_document(design)))
    return path


def _read_text(path: str | Path, field_name: str) -> str:
    p = Path(path)
    try:
        if not p.is_file():
            raise ConfigError(field_name, str(path), "no such design file" if not p.exists()
                              else "must be a regular file (a design JSON)")
        with open(p, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(field_name, str(path), f"cannot be read ({exc.strerror or exc})") from None
    if len(data) > MAX_FILE_BYTES:
        raise DesignFileError(path, "(file)", f"larger than {MAX_FILE_BYTES >> 20} MiB: not a design file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DesignFileError(path, "(file)", f"not UTF-8 text (byte {exc.start})") from None


def _field_path(parts) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(document)"


def read_document(path: str | Path, field_name: str = "--design") -> dict:
    """Parse and validate a design file against :func:`schema` (and the shapes the schema cannot
    express); one-line :class:`DesignFileError` naming the file and field otherwise."""
    import jsonschema

    text = _read_text(path, field_name)

    def no_constant(name):
        raise ValueError(f"{name} is not a number JSON allows")
    try:
        doc = json.loads(text, parse_constant=no_constant)
    except RecursionError:
        raise DesignFileError(path, "(document)", "nested too deeply: not a design file") from None
    except ValueError as exc:
        raise DesignFileError(path, "(document)", f"not valid JSON: {str(exc)[:160]}") from None
    validator = jsonschema.Draft202012Validator(schema())
    errors = sorted(validator.iter_errors(doc), key=lambda e: (len(e.absolute_path), list(map(str, e.absolute_path))))
    if errors:
        err = jsonschema.exceptions.best_match(errors)
        where = list(err.absolute_path)
        if err.validator == "required" and isinstance(err.instance, dict):   # name the missing key
            where += [k for k in err.validator_value if k not in err.instance][:1]
        elif err.validator == "additionalProperties" and isinstance(err.instance, dict):
            where += sorted(k for k in err.instance if k not in err.schema.get("properties", {}))[:1]
        msg = err.message if len(err.message) <= 160 else err.message[:157] + "..."
        raise DesignFileError(path, _field_path(where), f"{msg} (see design.schema.json)")
    k = doc["controller"]
    nk = len(k["A"])
    for name, rows, cols in (("A", nk, nk), ("B", nk, 2), ("C", 1, nk), ("D", 1, 2)):
        M = k[name]
        if len(M) != rows or any(len(r) != cols for r in M):
            shape = f"{len(M)} x {'/'.join(sorted({str(len(r)) for r in M}))}"
            raise DesignFileError(path, f"controller.{name}", f"shape {shape}, allowed {rows} x {cols} "
                                  f"(A is {nk} x {nk}: B nk x 2, C 1 x nk, D 1 x 2)")
        if not all(math.isfinite(x) for r in M for x in r):
            raise DesignFileError(path, f"controller.{name}", "holds a non-finite number")
    return doc


def _check_summary(path, recorded: dict, verification) -> None:
    now = _summary(verification)
    for key in ("hinf_norm", "gh2_norms", "peak_bounds", "max_closed_loop_pole_real"):
        a = np.atleast_1d(np.asarray(recorded[key], float))
        b = np.atleast_1d(np.asarray(now[key], float))
        if not np.allclose(a, b, rtol=SUMMARY_RTOL, atol=0.0):
            raise DesignFileError(path, f"verification.{key}",
                                  f"recorded {recorded[key]!r} but the controller gives {now[key]!r} "
                                  "(controller edited? remove the verification block or save the design again)")


def design_from_document(doc: dict, params, path: str | Path):
    """The verified :class:`~codegen.synthesis.Design` of a validated document for ``params``."""
    from .synthesis import Envelope, StateSpace, from_controller

    recorded_inputs = doc.get("synthesis_inputs")
    if recorded_inputs is not None and _digest(recorded_inputs) != doc["synthesis_inputs_sha256"]:
        raise DesignFileError(path, "synthesis_inputs_sha256", "does not match synthesis_inputs (file edited?)")
    mine = synthesis_digest(params)
    if doc["synthesis_inputs_sha256"] != mine:
        diff = _first_difference(recorded_inputs, synthesis_inputs(params)) if recorded_inputs else None
        raise DesignFileError(path, "synthesis_inputs_sha256",
                              "made for other synthesis inputs than the configuration's"
                              + (f" ({diff})" if diff else f" (configured {mine[:12]}...)"))
    envelope = doc.get("envelope")
    rho = float(doc["rho_m2_s"])
    if not doc.get("design_envelope") and not math.isclose(rho, params.rho, rel_tol=1e-9):
        raise DesignFileError(path, "rho_m2_s", f"{rho!r} but the configuration's rho is {params.rho!r}")
    ctrl = StateSpace(*(np.array(doc["controller"][n], float) for n in "ABCD"))
    solver = {**doc.get("solver", {}), "design_file": str(path)}
    try:
        design = from_controller(params, doc["scheme"], doc["mode"], ctrl, float(doc["gamma"]), str(path),
                                 solver=solver, rho=rho,
                                 envelope=Envelope(**envelope) if envelope else None)
    except VerificationError as err:
        raise DesignFileError(path, "controller", f"does not verify: {err}") from None
    if "verification" in doc:
        _check_summary(path, doc["verification"], design.verification)
    return design


def load_design(path: str | Path, params, *, field_name: str = "--design"):
    """Read, validate and verify again the design file ``path`` for ``params``.

    Parameters
    ----------
    path : a file written by :func:`save_design` (or by hand, following the schema).
    params : the validated :class:`~codegen.params.Params` to render or simulate with; their
        :func:`synthesis_digest` must be the file's ``synthesis_inputs_sha256``.
    field_name : the option named when the path itself is unusable.

    Returns
    -------
    Design : the controller of the file, verified again from its own closed loop with ``params``
        (stability, H-infinity norm within gamma, rigorous peaks), its current loop designed for
        ``params``.

    Raises
    ------
    ConfigError : the path is missing or unreadable (naming ``field_name``).
    DesignFileError : (a ConfigError) the file is malformed, made for other synthesis inputs, or its
        controller does not verify; the message names the file and the field.
    """
    return design_from_document(read_document(path, field_name), params, path)


# ---- packaged designs ---------------------------------------------------------------------------

def packaged_design_path(scheme: str) -> Path:
    """Path of the packaged paper-mode design of ``scheme`` (``codegen/data/designs/<scheme>.json``)."""
    return Path(str(importlib.resources.files("codegen").joinpath(f"data/designs/{scheme}.json")))


@functools.lru_cache(maxsize=8)
def _packaged_document(scheme: str) -> dict:
    return read_document(packaged_design_path(scheme), "packaged design")


def packaged_designs(params) -> dict:
    """{scheme: Design} of the packaged paper-mode designs, verified again for ``params`` (which
    must have the built-in synthesis inputs)."""
    return {s: design_from_document(_packaged_document(s), params, packaged_design_path(s))
            for s in DEFAULT_SCHEMES}


@functools.lru_cache(maxsize=64)
def design_for(params, scheme: str, mode: str | None = None, design_envelope: bool = False):
    """The continuous design every command renders or simulates when no ``--design`` is given.

    Paper mode with the synthesis inputs of a packaged design (the built-in ones): that packaged
    design, verified again for ``params``; anything else: a fresh synthesis
    (:func:`codegen.synthesis.synthesize_cached`).
    """
    from .synthesis import synthesize_cached
    mode_ = mode or params.design.mode
    if mode_ == "paper" and not design_envelope and scheme in DEFAULT_SCHEMES:
        doc = _packaged_document(scheme)
        if doc["synthesis_inputs_sha256"] == synthesis_digest(params):
            return design_from_document(doc, params, packaged_design_path(scheme))
    return synthesize_cached(params, scheme, mode_, design_envelope)


def restamp(path: str | Path, params) -> Path:
    """Maintainer tool: keep the controller and gamma of the design file ``path`` but stamp it for
    ``params`` (synthesis inputs, digest, verification summary), after verifying it again for them.

    For a change of the parameter set that does not move the synthesis (e.g. a new parameter field
    with a default); the packaged designs then keep rendering ``generated/`` byte for byte. Run
    ``python -c "from codegen import designs, params; [designs.restamp(designs.packaged_design_path(s),
    params.load(None)) for s in designs.DEFAULT_SCHEMES]"`` and review the diff.
    """
    from dataclasses import replace

    from .synthesis import Envelope, StateSpace, from_controller
    doc = read_document(path, "path")
    env = doc.get("envelope")
    ctrl = StateSpace(*(np.array(doc["controller"][n], float) for n in "ABCD"))
    d = from_controller(params, doc["scheme"], doc["mode"], ctrl, float(doc["gamma"]), str(path),
                        solver=doc.get("solver"), rho=float(doc["rho_m2_s"]) if doc.get("design_envelope") else None,
                        envelope=Envelope(**env) if env else None)
    return save_design(replace(d, notes=tuple(doc.get("notes", ()))), path, "path")
