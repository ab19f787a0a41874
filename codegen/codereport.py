"""The code-generation report of an emission: one self-contained ``report.html``.

What an assessor reads instead of collecting manifest.json, README.md and ``<target>_build.json``:
the design and its guarantee (and what is not guaranteed), the verification of the discretization,
a traceability table from every coefficient in the shipped C to the entry of the discrete design
it comes from and the steps that made it, the Q-format table (fixed point), the MISRA summary
(the manifest's ``misra`` section when present), code sizes and stack per function (Cortex-M
targets), PIL instruction counts (the manifest's ``pil`` section, ``emit --report-pil``) and
optionally SIL back-to-back plots.

Rendered by :func:`report_html` from the manifest (so the report and the manifest cannot disagree)
and the :class:`~codegen.discretize.DiscreteDesign`, with the Jinja2 template
``templates/report.html.j2`` (:mod:`codegen.templating`, autoescaped). Byte-deterministic: no
timestamps, no machine names; figures are inline SVG written here from numbers printed with a
fixed format (matplotlib's SVG changes between its versions, and ``generated/`` must be identical
on every machine).

SIL section: running the C needs a host compiler, and compiler versions may differ between
machines, so the default report (and ``generated/``) has none; :func:`with_sil` (``gen-controller
emit --report-sil``) compiles the emission with :mod:`codegen.sil`, runs it back to back with the
Python reference on the bump and adds the section, naming the compiler and its version. Those bytes
are reproducible on the same machine only.

PIL section: likewise opt-in. :func:`with_pil` (``gen-controller emit --target cortex-m... --report-pil``)
runs :func:`codegen.targets.pilrun.run_pil` (the emission on its QEMU board: outputs compared bit for
bit with the host build and the bit-true model, instructions per step counted from QEMU's trace),
records the result as the manifest's ``pil`` section, ships the PIL program and images under
``pil/`` and re-renders the report from that manifest.
"""

from __future__ import annotations

import hashlib
import html
import json
import math
import re
import struct
from dataclasses import replace

import numpy as np

from .templating import render

REPORT_NAME = "report.html"

# constants of the C that are not design data, excluded from the traceability table
NOT_DESIGN_CONSTANTS = {"EXPONENT_ONES": "magnitude bits of +Inf (IEEE-754), not a design value"}
NOT_DESIGN_FIXED = {
    "*_FRAC": "the Q formats of the inputs and outputs (section 5)",
    "clamps in the step functions": "repeat the limits above (i_max, u_max) or the analysed integral range "
                                    "(limits_q.sigma_max of the plan), in the same Q format",
    "rounding offsets and shifts": "2^(s-1) and s of each narrowing (plan rows: shift)",
    "SI wrapper scales 0x1p<n>": "2^frac of the Q-format table",
}

STEP_IDS = ("synthesis", "recovery", "discretization", "realization", "rounding")


# ---- the C as shipped --------------------------------------------------------------------------

_ARRAY = re.compile(r"static const \w+ (AD|BD|CD|DD)\[\d+\](?:\[\d+\])? = \{(.*?)\};", re.S)
_NUM = re.compile(r"-?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?f?")
_DEFINE = re.compile(r"^#define (\w+)\s+(UINT64_C\(0x[0-9A-Fa-f]+\)|-?[0-9][0-9A-Fa-fx.eE+-]*[fu]?)", re.M)
# a multiply-accumulate term: acc = INT32_C(c) * x; acc += FX_MUL(INT32_C(c), (int32_t)x); the
# accumulator's name ends in "f" for the finer group of a row (its own scaling, fine_shift bits finer)
_FX_TERM = re.compile(r"\b(acc\w*) \+?= (?:FX_MUL\()?INT32_C\((-?\d+)\)(?: \*|,) (?:\(int\d+_t\))?(\w+)\)?;")
# the comment that opens each row: /* x0 (Q6.9): ..., /* i_ref (A, Q4.11): ..., /* U_unsat = ..., /* sigma += ...
_FX_ROW = re.compile(r"^\s*/\* (?:(i_ref|x\d+) \(|(U_unsat) =|(sigma) \+=)", re.M)


def _line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def c_float_value(literal: str, precision: str) -> float:
    """The value of a C literal of the float/double emission (``0.25f``, ``0x3E23D70Au`` = bits)."""
    lit = literal.removeprefix("UINT64_C(").rstrip(")").rstrip("fu")
    if lit.lower().startswith("0x"):
        bits = int(lit, 16)
        return struct.unpack("<f", struct.pack("<I", bits))[0] if precision == "float" \
            else struct.unpack("<d", struct.pack("<Q", bits))[0]
    return float(lit)


def float_coefficients(files: dict[str, bytes]) -> list[dict]:
    """Every coefficient of the float/double C sources: arrays AD, BD, CD, DD element by element and
    the numeric ``#define`` s. [{file, line, symbol, literal}] in file order."""
    out = []
    for name in sorted(n for n in files if n.endswith(".c") and "/" not in n):
        text = files[name].decode()
        for m in _ARRAY.finditer(text):
            sym, body = m.group(1), m.group(2)
            rows = re.findall(r"\{([^{}]*)\}", body) if "{" in body else [body]
            two_d = sym in ("AD", "BD")
            start = m.start(2)
            for i, row in enumerate(rows):
                row_pos = body.find("{" + row + "}") if two_d else 0
                line = _line_of(text, start + max(row_pos, 0))
                for j, lit in enumerate(_NUM.findall(row)):
                    out.append({"file": name, "line": line, "literal": lit,
                                "symbol": f"{sym}[{i}][{j}]" if two_d else f"{sym}[{j}]"})
        for m in _DEFINE.finditer(text):
            out.append({"file": name, "line": _line_of(text, m.start()), "symbol": m.group(1),
                        "literal": m.group(2)})
    return out


def fixed_terms(text: str) -> list[dict]:
    """The multiply-accumulate terms of a fixed-point C file: [{dst, src, coef_int, fine, line}]
    with dst the row (``i_ref``, ``x<k>``, ``u_unsat``, ``sigma_inc``, from the comment that opens
    it) and fine True for a term of the row's finer group."""
    rows = [(m.start(), {"U_unsat": "u_unsat", "sigma": "sigma_inc"}.get(m.group(2) or m.group(3),
                                                                          m.group(1)))
            for m in _FX_ROW.finditer(text)]
    out = []
    for m in _FX_TERM.finditer(text):
        dst = next((d for pos, d in reversed(rows) if pos < m.start()), None)
        if dst is None:
            continue
        out.append({"dst": dst, "src": m.group(3), "coef_int": int(m.group(2)),
                    "fine": m.group(1).endswith("f"), "line": _line_of(text, m.start())})
    return out


# ---- traceability -------------------------------------------------------------------------------

def resolve(dd, expr: str) -> float:
    """The value of a traceability entry expression on the DiscreteDesign ``dd``: an optional sign,
    then operands (attribute paths with ``[i]`` indices, or numbers) joined by `` * ``, `` / ``,
    `` + ``, `` - `` and evaluated left to right, e.g. ``Cd[0][2] / phi``, ``-current_loop.Kd[0]``,
    ``current_loop.ts * current_loop.kaw_d``, ``Ad[2][2] - 1`` (a delta-form row)."""
    sign = -1.0 if expr.startswith("-") else 1.0
    tokens = re.split(r" ([-+*/]) ", expr[1:] if expr.startswith("-") else expr)
    operand = lambda t: float(t) if re.fullmatch(r"[0-9.]+", t) else _path(dd, t)  # noqa: E731
    val = sign * operand(tokens[0])
    for op, tok in zip(tokens[1::2], tokens[2::2]):
        v = operand(tok)
        val = {"*": val * v, "/": val / v, "+": val + v, "-": val - v}[op]
    return float(val)


def _path(obj, path: str) -> float:
    for part in re.findall(r"[A-Za-z_]\w*|\[\d+\]", path):
        obj = np.asarray(obj)[int(part[1:-1])] if part.startswith("[") else getattr(obj, part)
    return float(obj)


def _steps(dd, matrix: str) -> tuple[str, str]:
    """(continuous source, design steps) of an upper-controller matrix of the C."""
    d = dd.design
    disc = dd.method + (f" prewarped at {dd.prewarp_hz:g} Hz" if dd.prewarp_hz else "") + \
        f" at {1 / dd.ts_upper:g} Hz"
    src = {"Ad": "A_c", "Bd": "A_c, B_c", "Cd": "A_c, C_c", "Dd": "A_c, B_c, C_c, D_c"}
    if dd.method == "zoh":
        src.update(Cd="C_c", Dd="D_c")
    real = f"{dd.realization_name} (T, cond {dd.realization.cond_T:.3g})"
    fold = " -> 1/phi folded" if matrix in ("Cd", "Dd") else ""
    delay = (" -> one-sample delay state appended (last row of Ad = Cd_s T, of Bd = Dd_s; "
             "Cd = [0 .. 0 1], Dd = 0)") if dd.delay else ""
    return src[matrix], (f"synthesis ({d.mode}) -> recovery -> discretization ({disc}) -> "
                         f"realization {real}{delay} -> rounding (10 digits){fold}")


def _float_row_entry(dd, symbol: str) -> tuple[str | None, str, str, str]:
    """(entry expression, continuous source, steps, unit) for a float/double C symbol."""
    m = re.fullmatch(r"(AD|BD|CD|DD)\[(\d+)\](?:\[(\d+)\])?", symbol)
    if m:
        sym, i, j = m.group(1), int(m.group(2)), m.group(3)
        mat = sym[0] + "d"
        entry = f"{mat}[{i}][{j}]" if j is not None else f"{mat}[0][{i}] / phi"
        cont, steps = _steps(dd, mat)
        return entry, cont, steps, {"AD": "-", "BD": "1/m, s/m", "CD": "A", "DD": "A/m, A s/m"}[sym]
    cl = "current-loop design (codegen/current_loop.py, poles placed at the bandwidth) -> rounding (10 digits)"
    lim = "parameters -> rounding (10 digits)"
    table = {
        "K1": ("current_loop.Kd[0]", "k1 = (2 zeta wn + a) / b1", cl, "V/A"),
        "K2": ("current_loop.Kd[1]", "k2 = wn^2 / b1", cl, "V/(A s)"),
        "KAW": ("current_loop.kaw_d", "1 / (k2 Tt)", cl, "A/V"),
        "TS": ("current_loop.ts", "1 / sampling.rate_lower", lim, "s"),
        "U_MAX": ("current_loop.u_max", "motor supply voltage", lim, "V"),
        "I_MAX": ("i_max", "limits.umax / motor.phi", lim, "A"),
        "STROKE_RANGE_BITS": ("ranges.stroke", "sensors.stroke_range (default 2 hmax)", lim, "m"),
        "VEL_RANGE_BITS": ("ranges.body_velocity", "sensors.body_velocity_range", lim, "m/s"),
        "I_RANGE_BITS": ("ranges.current", "sensors.current_range (default 2 x peak current)", lim, "A"),
    }
    if symbol in table:
        return table[symbol]
    return None, "-", "not traced", "-"


def _fixed_entry(dst: str, src: str, nk: int, delta: bool = False) -> str | None:
    """The design entry a fixed-point term (row dst, input src) stands for; a delta-form row
    computes x + (Ad - I) x + ..., so its diagonal coefficient is Ad[i][i] - 1."""
    y = {"stroke": 0, "body_velocity": 1}
    xs = {f"x{j}": j for j in range(nk)}
    if dst == "i_ref":
        if src in xs:
            return f"Cd[0][{xs[src]}] / phi"
        if src in y:
            return f"Dd[0][{y[src]}] / phi"
    elif dst in xs:
        if src in xs:
            return f"Ad[{xs[dst]}][{xs[src]}]" + (" - 1" if delta and src == dst else "")
        if src in y:
            return f"Bd[{xs[dst]}][{y[src]}]"
    elif dst == "u_unsat":
        return {"i_meas": "-current_loop.Kd[0]", "sigma_n": "-current_loop.Kd[1]"}.get(src)
    elif dst == "sigma_inc":
        return {"e": "current_loop.ts", "du": "current_loop.ts * current_loop.kaw_d"}.get(src)
    return None


def traceability(dd, precision: str, files: dict[str, bytes], manifest: dict) -> list[dict]:
    """One row per coefficient of the shipped C: where it is (file, line, symbol), its literal and
    value, the design entry it comes from (an expression :func:`resolve` evaluates on ``dd``) and
    that entry's value, the continuous matrices and the steps that made it, and the relative
    difference (float/double: rounding to the C type; fixed: the quantization)."""
    rows = []
    if precision in ("float", "double"):
        # the controller's own sources (not a target's startup or semihosting files)
        own = f"regen_{dd.design.scheme.lower()}_"
        for c in float_coefficients({k: v for k, v in files.items() if k.startswith(own)}):
            if c["symbol"] in NOT_DESIGN_CONSTANTS:
                continue
            entry, cont, steps, unit = _float_row_entry(dd, c["symbol"])
            value = c_float_value(c["literal"], precision)
            ev = resolve(dd, entry) if entry else None
            rnd = f"rounded to {precision}" + (" (as IEEE-754 bits)" if "0x" in c["literal"].lower() else "")
            rows.append(dict(c, value=value, entry=entry, entry_value=ev, continuous=cont, unit=unit,
                             steps=steps + f" -> {rnd}", frac=None, q=None,
                             rel=_rel(value, ev)))
        return rows
    fx = manifest.get("fixedpoint") or {}
    sig = {s["name"]: s for s in fx.get("signals", [])}
    plan_rows = list(fx.get("upper_rows", [])) + list(fx.get("current_loop_rows", []))
    # (dst, src) -> (plan term, frac bits of the accumulator it is summed in)
    delta_rows = {r["dst"] for r in plan_rows if r.get("delta")}
    coef_of = {(r["dst"], t["src"]): (t, int(r["acc_frac_bits"])) for r in plan_rows for t in r["terms"]}
    coef_of.update({(r["dst"], t["src"]): (t, int(r["acc_frac_bits"]) + int(r.get("fine_shift", 0)))
                    for r in plan_rows for t in r.get("fine_terms", [])})
    own = next((n[:-len("_plan.json")] for n in files if n.endswith("_plan.json")), "")
    for name in sorted(n for n in files if n.startswith(own) and n.endswith(".c") and not n.endswith("_si.c")):
        for t in fixed_terms(files[name].decode()):
            plan_t, acc_frac = coef_of.get((t["dst"], t["src"]), (None, None))
            frac = None
            if acc_frac is not None and t["src"] in sig:
                frac = acc_frac - int(sig[t["src"]]["frac_bits"])
            entry = _fixed_entry(t["dst"], t["src"], dd.nk, t["dst"] in delta_rows)
            ev = resolve(dd, entry) if entry else None
            if ev is not None and plan_t is not None and not _close(ev, plan_t["coef"]):
                entry, ev = None, None  # the plan transformed the coefficient: do not claim an entry
            value = t["coef_int"] * 2.0 ** -frac if frac is not None else None
            mat = entry.split("[")[0].lstrip("-") if entry else ""
            if mat in ("Ad", "Bd", "Cd", "Dd"):
                cont, steps = _steps(dd, mat)
                if entry.endswith(" - 1"):
                    steps += " -> delta form (x + (Ad - I) x)"
            else:
                cont, steps = "current loop (codegen/current_loop.py)", "current-loop design -> rounding (10 digits)"
            qf = f"2^{-frac}" if frac is not None else "?"
            rows.append({"file": name, "line": t["line"], "symbol": f"{t['dst']} <- {t['src']}",
                         "literal": f"INT32_C({t['coef_int']})", "value": value, "entry": entry,
                         "entry_value": ev, "continuous": cont, "unit": "-", "frac": frac, "q": qf,
                         "steps": steps + f" -> quantization (integer x {qf}, round to nearest)",
                         "rel": _rel(value, ev)})
    rows += _fixed_limits(dd, {k: v for k, v in files.items() if k.startswith(own)}, sig)
    return rows


# header limit -> (design entry, signal whose Q format it is in, source)
_FIXED_LIMITS = {"STROKE_LIMIT": ("ranges.stroke", "stroke", "sensors.stroke_range (default 2 hmax)"),
                 "BODY_VELOCITY_LIMIT": ("ranges.body_velocity", "body_velocity", "sensors.body_velocity_range"),
                 "I_MEAS_LIMIT": ("ranges.current", "i_meas", "sensors.current_range (default 2 x peak current)"),
                 "I_MAX": ("i_max", "i_ref", "limits.umax / motor.phi"),
                 "U_MAX": ("current_loop.u_max", "u", "motor supply voltage")}
_FX_LIMIT = re.compile(r"^#define (\w+?)_(STROKE_LIMIT|BODY_VELOCITY_LIMIT|I_MEAS_LIMIT|I_MAX|U_MAX) \((-?\d+)\)", re.M)


def _fixed_limits(dd, files: dict[str, bytes], sig: dict) -> list[dict]:
    """The limits of the fixed-point header (integers in the Q format of their signal)."""
    rows = []
    for name in sorted(n for n in files if n.endswith(".h") and "/" not in n and not n.endswith("_si.h")):
        text = files[name].decode()
        for m in _FX_LIMIT.finditer(text):
            entry, signal, src = _FIXED_LIMITS[m.group(2)]
            frac = int(sig[signal]["frac_bits"]) if signal in sig else None
            value = int(m.group(3)) * 2.0 ** -frac if frac is not None else None
            ev = resolve(dd, entry)
            rows.append({"file": name, "line": _line_of(text, m.start()), "symbol": f"{m.group(1)}_{m.group(2)}",
                         "literal": m.group(3), "value": value, "entry": entry, "entry_value": ev,
                         "continuous": src, "unit": "-", "frac": frac, "q": f"2^{-frac}",
                         "steps": f"parameters -> rounding (10 digits) -> quantization to the {signal} format "
                                  f"({sig[signal]['q_format'] if signal in sig else '?'})",
                         "rel": _rel(value, ev)})
    return rows


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(abs(a), abs(b), 1e-300)


def _rel(value, ref) -> str:
    if value is None or ref is None:
        return "-"
    if ref == 0.0:
        return "0" if value == 0.0 else "inf"
    return f"{(value - ref) / abs(ref):.2e}"


# ---- figures: inline SVG ------------------------------------------------------------------------

COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo]
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag)
    first = math.ceil(lo / step - 1e-9) * step
    return [round(first + k * step, 12) for k in range(int((hi - first) / step + 1e-9) + 1)]


def _fmt_tick(v: float) -> str:
    return f"{v:g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}"


def svg_plot(series: list[dict], *, xlabel: str, ylabel: str, title: str, xlog: bool = False,
             equal: bool = False, width: int = 640, height: int = 300) -> str:
    """A line/marker plot as an SVG element (no external resources; coordinates to 0.1 px).

    series: [{label, x, y, style: "line" | "dash" | "x" | "o"}]; xlog: log10 x axis; equal: the
    same scale on both axes (z-plane)."""
    ml, mr, mt, mb = 64, 160, 28, 44
    pw, ph = width - ml - mr, height - mt - mb
    xs = np.concatenate([np.asarray(s["x"], float) for s in series])
    ys = np.concatenate([np.asarray(s["y"], float) for s in series])
    if xlog:
        xs = np.log10(xs)
    x0, x1 = float(np.min(xs)), float(np.max(xs))
    y0, y1 = float(np.min(ys)), float(np.max(ys))
    if y1 - y0 < 1e-12:
        y0, y1 = y0 - 1.0, y1 + 1.0
    pad = 0.05 * (y1 - y0)
    y0, y1 = y0 - pad, y1 + pad
    if equal:
        span = max(x1 - x0, (y1 - y0) * pw / ph)
        cx, cy, sy = 0.5 * (x0 + x1), 0.5 * (y0 + y1), span * ph / pw
        x0, x1, y0, y1 = cx - span / 2, cx + span / 2, cy - sy / 2, cy + sy / 2

    def X(v):
        return ml + (v - x0) / (x1 - x0) * pw

    def Y(v):
        return mt + (y1 - v) / (y1 - y0) * ph

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'viewBox="0 0 {width} {height}" role="img" aria-label="{html.escape(title)}">',
           f'<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" fill="#fff" stroke="#444"/>',
           f'<text x="{ml + pw / 2:.1f}" y="16" text-anchor="middle" font-size="13">{html.escape(title)}</text>']
    if xlog:
        ticks = [float(k) for k in range(math.ceil(x0 - 1e-9), math.floor(x1 + 1e-9) + 1)]
        labels = [_fmt_tick(10 ** t) for t in ticks]
    else:
        ticks = _nice_ticks(x0, x1)
        labels = [_fmt_tick(t) for t in ticks]
    for t, lab in zip(ticks, labels):
        out.append(f'<line x1="{X(t):.1f}" y1="{mt}" x2="{X(t):.1f}" y2="{mt + ph}" stroke="#ddd"/>'
                   f'<text x="{X(t):.1f}" y="{mt + ph + 14}" text-anchor="middle" font-size="11">{lab}</text>')
    for t in _nice_ticks(y0, y1):
        out.append(f'<line x1="{ml}" y1="{Y(t):.1f}" x2="{ml + pw}" y2="{Y(t):.1f}" stroke="#ddd"/>'
                   f'<text x="{ml - 4}" y="{Y(t) + 4:.1f}" text-anchor="end" font-size="11">{_fmt_tick(t)}</text>')
    out.append(f'<text x="{ml + pw / 2:.1f}" y="{height - 8}" text-anchor="middle" font-size="12">'
               f'{html.escape(xlabel)}</text>')
    out.append(f'<text x="14" y="{mt + ph / 2:.1f}" text-anchor="middle" font-size="12" '
               f'transform="rotate(-90 14 {mt + ph / 2:.1f})">{html.escape(ylabel)}</text>')
    for k, s in enumerate(series):
        col = s.get("color", COLORS[k % len(COLORS)])
        x = np.asarray(s["x"], float)
        x = np.log10(x) if xlog else x
        pts = [(X(a), Y(b)) for a, b in zip(x, np.asarray(s["y"], float))]
        style = s.get("style", "line")
        if style in ("line", "dash"):
            dash = ' stroke-dasharray="6 4"' if style == "dash" else ""
            p = " ".join(f"{a:.1f},{b:.1f}" for a, b in pts)
            out.append(f'<polyline fill="none" stroke="{col}" stroke-width="1.5"{dash} points="{p}"/>')
        elif style == "x":
            out += [f'<path d="M{a - 4:.1f},{b - 4:.1f}L{a + 4:.1f},{b + 4:.1f}M{a - 4:.1f},{b + 4:.1f}'
                    f'L{a + 4:.1f},{b - 4:.1f}" stroke="{col}" stroke-width="1.5"/>' for a, b in pts]
        else:
            out += [f'<circle cx="{a:.1f}" cy="{b:.1f}" r="4" fill="none" stroke="{col}" stroke-width="1.5"/>'
                    for a, b in pts]
        ly = mt + 12 + 16 * k
        dash = ' stroke-dasharray="6 4"' if style == "dash" else ""
        out.append(f'<line x1="{ml + pw + 10}" y1="{ly - 4}" x2="{ml + pw + 30}" y2="{ly - 4}" stroke="{col}" '
                   f'stroke-width="2"{dash}/>'
                   f'<text x="{ml + pw + 34}" y="{ly}" font-size="11">{html.escape(s["label"])}</text>')
    out.append("</svg>")
    return "\n".join(out)


def _freq_figure(dd) -> str:
    """|K| (force per input) of the continuous controller and of the emitted discrete one."""
    c = dd.design.controller
    A, B, C, D = (np.asarray(m, float) for m in (c.A, c.B, c.C, c.D))
    Ad, Bd, Cd, Dd = (np.asarray(m, float) for m in (dd.Ad, dd.Bd, dd.Cd, dd.Dd))
    f = np.logspace(-1, math.log10(0.45 / dd.ts_upper), 160)
    kc = np.array([(C @ np.linalg.solve(2j * math.pi * fk * np.eye(A.shape[0]) - A, B) + D)[0] for fk in f])
    kd = np.array([(Cd @ np.linalg.solve(np.exp(2j * math.pi * fk * dd.ts_upper) * np.eye(Ad.shape[0]) - Ad, Bd)
                    + Dd)[0] for fk in f])
    db = lambda v: 20 * np.log10(np.maximum(np.abs(v), 1e-300))  # noqa: E731
    series = []
    for j, name in enumerate(("stroke (N/m)", "body velocity (N s/m)")):
        series.append({"label": f"{name.split(' (')[0]}, K(s)", "x": f, "y": db(kc[:, j]), "style": "line",
                       "color": COLORS[2 * j]})
        series.append({"label": f"{name.split(' (')[0]}, K(z)", "x": f, "y": db(kd[:, j]), "style": "dash",
                       "color": COLORS[2 * j + 1]})
    return svg_plot(series, xlabel="frequency (Hz)", ylabel="|K| (dB, N per m or N s/m)", xlog=True,
                    title="Controller gain: continuous K(s) vs emitted K(z) up to 0.45 x the sample rate")


def _pole_data(dd):
    from .discretize import discrete_closed_loop
    cl = discrete_closed_loop(dd.design.plant, np.asarray(dd.Ad, float), np.asarray(dd.Bd, float),
                              np.asarray(dd.Cd, float), np.asarray(dd.Dd, float), dd.ts_upper)
    srt = lambda z: sorted(np.round(z, 9), key=lambda v: (-abs(v), v.real, v.imag))  # noqa: E731
    return srt(np.linalg.eigvals(cl.A)), srt(np.linalg.eigvals(np.asarray(dd.Ad, float)))


def _pole_figure(cl_poles, k_poles) -> str:
    th = np.linspace(0, 2 * math.pi, 181)
    return svg_plot([{"label": "unit circle", "x": np.cos(th), "y": np.sin(th), "style": "line", "color": "#888"},
                     {"label": "closed loop", "x": [z.real for z in cl_poles], "y": [z.imag for z in cl_poles],
                      "style": "x"},
                     {"label": "controller Ad", "x": [z.real for z in k_poles], "y": [z.imag for z in k_poles],
                      "style": "o"}],
                    xlabel="Re z", ylabel="Im z", equal=True, width=640, height=420,
                    title="Sampled poles (z-plane, upper rate)")


# ---- SIL ----------------------------------------------------------------------------------------

def bump_inputs(dd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t (n,), y (n, 2), i_ref of the Python reference (n,)) of the sampled loop on the paper's bump
    at the upper rate: plant ZOH-sampled, road velocity held, controller = the Python reference of
    the emitted C (:class:`~codegen.discretize.UpperReference`)."""
    from .discretize import BUMP_SETTLE_S, bump_road_velocity, sample_plant
    d = dd.design
    p, prm = d.plant, d.params
    n = int(math.ceil((prm.bump.length / prm.bump_speed + BUMP_SETTLE_S) / dd.ts_upper))
    t = np.arange(n) * dd.ts_upper
    w = bump_road_velocity(prm, t + 0.5 * dd.ts_upper)
    Phi, Gam = sample_plant(p.A, np.hstack([p.B1, p.B2]), dd.ts_upper)
    ref = dd.upper_reference()
    x = np.zeros(p.A.shape[0])
    ys, irefs = np.empty((n, 2)), np.empty(n)
    for k in range(n):
        y = p.Cy @ x
        i_ref = ref.step(y)
        ys[k], irefs[k] = y, i_ref
        x = Phi @ x + Gam[:, 0] * w[k] + Gam[:, 1] * (i_ref * dd.phi)
    return t, ys, irefs


def sil_section(em, compiler: str = "gcc") -> dict:
    """Run the emitted C (compiled by :mod:`codegen.sil`) back to back with the Python reference on
    the bump input. Returns {compiler, version, flags, n, max_abs_error_A, max_rel_error, figure}."""
    import subprocess

    from . import sil
    if em.precision not in ("float", "double"):
        raise sil.SilError(f"the SIL section needs a float/double emission, not {em.precision}")
    dd = em.discrete
    t, y, ref = bump_inputs(dd)
    # the controller's own files: sil compiles every .c of a flat folder, and neither pil/ of
    # --report-pil nor a Cortex-M target's startup and semihosting code is for the host
    own = {k: v for k, v in em.files.items() if "/" not in k and k not in ("startup.c", "semihost.c")}
    lib = sil.load(replace(em, files=own), compiler)
    c_out, _ = lib.upper().run(y)
    err = c_out - ref
    cc = sil.find_compiler(compiler)
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    fig1 = svg_plot([{"label": "C (SIL)", "x": t, "y": c_out, "style": "line"},
                     {"label": "Python reference", "x": t, "y": ref, "style": "dash"}],
                    xlabel="time (s)", ylabel="i_ref (A)", title="Upper step on the bump: i_ref")
    fig2 = svg_plot([{"label": "C - reference", "x": t, "y": err, "style": "line"}],
                    xlabel="time (s)", ylabel="error (A)", title="Back-to-back error i_ref(C) - i_ref(Python)")
    scale = float(np.max(np.abs(ref))) or 1.0
    return {"compiler": compiler, "version": version, "flags": " ".join(sil.STRICT_FLAGS + ("-O2", "-fPIC")),
            "n": int(t.size), "ts": dd.ts_upper, "max_abs_error_A": f"{float(np.max(np.abs(err))):.3e}",
            "max_rel_error": f"{float(np.max(np.abs(err))) / scale:.3e}", "peak_A": f"{scale:.4g}",
            "figures": [fig1, fig2]}


# ---- the report ---------------------------------------------------------------------------------

def _flat(d, prefix: str = "") -> list[tuple[str, str]]:
    """Scalars of a nested dict as (dotted key, text); lists of scalars joined."""
    out = []
    for k in sorted(d):
        v = d[k]
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _flat(v, key + ".")
        elif isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            continue
        elif isinstance(v, list):
            out.append((key, ", ".join(str(e) for e in v)))
        else:
            out.append((key, "-" if v is None else str(v)))
    return out


def _cell(v) -> str:
    """A table cell: ``a (2x), b (1x)`` for a dict of counts, JSON for other containers."""
    if isinstance(v, dict) and all(isinstance(x, int) for x in v.values()):
        return ", ".join(f"{k} ({n}x)" for k, n in v.items())
    if isinstance(v, (dict, list)):
        return json.dumps(v, sort_keys=True)
    return "-" if v is None else str(v)


def _tables(d, prefix: str = "") -> list[dict]:
    """Lists of dicts inside a nested dict as tables {title, columns, rows}."""
    out = []
    for k in sorted(d):
        v = d[k]
        if isinstance(v, dict):
            out += _tables(v, f"{prefix}{k}.")
        elif isinstance(v, list) and v and all(isinstance(e, dict) for e in v):
            cols = sorted({c for e in v for c in e})
            out.append({"title": f"{prefix}{k}", "columns": cols,
                        "rows": [[_cell(e.get(c)) for c in cols] for e in v]})
    return out


def _decade(x: float) -> str:
    """'< 1e-10' for 2.7e-11: the power of ten above x (machine-independent text), '0' for 0."""
    return "0" if x == 0.0 else f"< 1e{math.floor(math.log10(x)) + 1}"


def _g(x, fmt: str = ".6g") -> str:
    return "-" if x is None else format(x, fmt)


def context(dd, precision: str, target: str, files: dict[str, bytes], manifest: dict,
            sil: dict | None = None) -> dict:
    """Everything the template needs (strings, lists, dicts)."""
    m = manifest
    d = dd.design
    dv = m["discrete_verification"]
    prefix = next((n[:-len("_plan.json")] for n in files if n.endswith("_plan.json")), None) or \
        f"regen_{d.scheme.lower()}"
    rows = traceability(dd, precision, files, m)
    cl_poles, k_poles = _pole_data(dd)
    poles = [{"z": f"{z.real:.6f} {'+' if z.imag >= 0 else '-'} {abs(z.imag):.6f}j", "abs": f"{abs(z):.6f}",
              "hz": f"{abs(np.log(z)) / (2 * math.pi * dd.ts_upper):.4g}" if abs(z) > 0 else "-"}
             for z in cl_poles]
    sampled, real = dd.sampled, dd.realization
    T, Ti = np.asarray(real.T, float), np.linalg.inv(np.asarray(real.T, float))
    nd = dd.realization.A.shape[0]
    checks = []
    # with the delay state, Cd_s T and Dd_s are the last rows of Ad and Bd
    c_em, d_em = (dd.Ad[nd:, :nd], dd.Bd[nd:]) if dd.delay else (dd.Cd, dd.Dd)
    for name, rebuilt, emitted in (("Ad", Ti @ sampled.Ad @ T, dd.Ad[:nd, :nd]), ("Bd", Ti @ sampled.Bd, dd.Bd[:nd]),
                                   ("Cd", sampled.Cd @ T, c_em), ("Dd", sampled.Dd, d_em)):
        e = np.asarray(emitted, float)
        # a decade bound: the residual is the 10-digit rounding, its last digits vary with LAPACK
        checks.append({"matrix": name, "max_abs": _decade(float(np.max(np.abs(rebuilt - e)))),
                       "max_entry": f"{float(np.max(np.abs(e))):.4g}"})
    fx = m.get("fixedpoint")
    misra = m.get("misra")
    tb = m.get("target_build")
    pil = m.get("pil")
    file_links = [{"name": n, "sha256": m["files"].get(n, "")} for n in sorted(files) if n != REPORT_NAME]
    file_links.append({"name": "manifest.json", "sha256": "(records the sha256 of every other file)"})
    return {
        "m": m, "prefix": prefix, "precision": precision, "target": target, "scheme": d.scheme,
        "gamma": _g(m["gamma"]), "rho": _g(m["rho_m2_s"]), "dv": dv,
        "flat": _flat, "tables": _tables, "g": _g,
        "rate_upper": f"{1 / dd.ts_upper:g}", "rate_lower": f"{1 / dd.ts_lower:g}",
        "degradation": f"{dv['norm_degradation']:+.3%}", "max_degradation": f"{dv['max_norm_degradation']:.1%}",
        "rows": rows, "n_traced": sum(1 for r in rows if r["entry"]), "excluded": NOT_DESIGN_CONSTANTS if precision in ("float", "double") else NOT_DESIGN_FIXED,
        "poles": poles, "k_poles": [f"{z.real:.6f} {'+' if z.imag >= 0 else '-'} {abs(z.imag):.6f}j"
                                    for z in k_poles],
        "fig_freq": _freq_figure(dd), "fig_poles": _pole_figure(cl_poles, k_poles),
        "step_checks": checks, "cond": m["conditioning"], "fx": fx, "misra": misra, "tb": tb,
        "sil": sil, "pil": pil, "files": file_links, "shipped": sorted(files),
    }


def report_html(dd, precision: str, target: str, files: dict[str, bytes], manifest: dict,
                sil: dict | None = None) -> bytes:
    """``report.html`` of an emission (UTF-8 bytes): rendered from its files and manifest.

    Parameters
    ----------
    dd : the :class:`~codegen.discretize.DiscreteDesign` as emitted.
    precision, target : of the emission.
    files : the emission's files (name -> bytes) without the report.
    manifest : the emission's manifest (its ``files`` record need not list the report).
    sil : :func:`sil_section` result, or None (the report then says how to get it).
    """
    return render("report.html.j2", "html", **context(dd, precision, target, files, manifest, sil))


def add_report(files: dict[str, bytes], man: dict, dd, precision: str, target: str,
               sil: dict | None = None) -> None:
    """Render the report into ``files`` and record its sha256 in ``man["files"]`` (in place)."""
    others = {k: v for k, v in files.items() if k not in (REPORT_NAME, "manifest.json")}
    data = report_html(dd, precision, target, others, man, sil)
    files[REPORT_NAME] = data
    man["files"] = dict(sorted({**man["files"], REPORT_NAME: hashlib.sha256(data).hexdigest()}.items()))


def with_pil(em, **kw):
    """The emission with the PIL run on its Cortex-M target (``emit --report-pil``): the manifest's
    ``pil`` section (:func:`codegen.targets.pilrun.run_pil`; ``kw`` goes to it), the files under
    ``pil/`` (program, Makefile, images, expected output) and the report re-rendered."""
    from .targets.pilrun import run_pil
    section, shipped = run_pil(em, **kw)
    man = em.manifest
    man["pil"] = section
    files = dict(em.files)
    files.update(shipped)
    man["files"] = dict(sorted({**man["files"],
                                **{n: hashlib.sha256(b).hexdigest() for n, b in shipped.items()}}.items()))
    add_report(files, man, em.discrete, em.precision, em.target)
    files["manifest.json"] = (json.dumps(man, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()
    return replace(em, files=files)


def with_sil(em, compiler: str = "gcc"):
    """The emission with its report re-rendered with the SIL section (``emit --report-sil``)."""
    man = em.manifest
    sil = sil_section(em, compiler)
    files = dict(em.files)
    add_report(files, man, em.discrete, em.precision, em.target, sil)
    files["manifest.json"] = (json.dumps(man, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()
    return replace(em, files=files)
