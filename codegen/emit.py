"""Emission: render the C of a :class:`~codegen.discretize.DiscreteDesign` with the Jinja2 templates
of ``templates/`` (the package ``codegen.templates``, through :mod:`codegen.templating`), add the
build files and ``manifest.json``, and write the folder atomically.

Entry points: :func:`build` (Params + scheme + options -> :class:`Emission`; the continuous design
is :func:`codegen.designs.design_for`'s unless one is given) and :func:`emission` (a DiscreteDesign
-> :class:`Emission`). The same inputs give
byte-identical files: no timestamps, coefficients printed with a fixed format from matrices that
were rounded to :data:`codegen.realize.SIGNIFICANT_DIGITS` digits, JSON with sorted keys, and the
inputs identified by ``params.digest()``.

Files of a float/double emission with prefix ``regen_<scheme>`` (e.g. ``regen_s1``):

``<prefix>_types.h``    the arithmetic type ``<prefix>_real`` and the status bits;
``<prefix>_upper.h/.c`` upper controller: ``<prefix>_upper_init/_reset/_step``;
``<prefix>_current.h/.c`` current loop: ``<prefix>_current_init/_reset/_step``;
``<prefix>_ctrl.h/.c``  two-layer composition at the current-loop rate: ``<prefix>_ctrl_*``;
``Makefile``, ``CMakeLists.txt`` static library ``lib<prefix>.a`` for integrators;
``README.md``           integration notes: call sequence, rates, limits, fault behaviour, guarantee;
``MISRA_DEVIATIONS.md`` the MISRA C:2012 deviation record (:mod:`codegen.misra`);
``manifest.json``       design, matrices as emitted, limits, function signatures, sha256 of files,
                        ``anti_windup`` (law, gain L, saturated-mode poles, guaranteed state bound).
``report.html``         code-generation report (:mod:`codegen.codereport`), rendered from the manifest.

Fixed point (``fixed16``/``fixed32``) is rendered by :func:`codegen.fixedpoint.render_fixed`, the
extra build files of a Cortex-M target by :func:`codegen.targets.build_files`; this module adds the
Makefile, CMakeLists.txt and the manifest around them.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import __version__, misra
from .designs import DEFAULT_SCHEMES, design_for
from .antiwindup import state_limit
from .errors import ConfigError
from .templating import environment

PRECISIONS = ("float", "double", "fixed16", "fixed32")
TARGETS = ("host", "cortex-m4f", "cortex-m0")
GENERATOR = f"regen-suspension-codegen {__version__}"

NOT_GUARANTEED = {
    "paper": ("NOT guaranteed: the constraint limits for the paper's bump (the paper-mode LMIs bound "
              "||T_z4||_g < gamma only), robustness to parameter changes, and behaviour while the "
              "current or voltage limits are active (the synthesis assumes an ideal current loop)."),
    "rigorous": ("NOT guaranteed: roads with more energy than rho, parameter changes, and behaviour "
                 "while the current or voltage limits are active (ideal current loop assumed)."),
    "hinf": ("NOT guaranteed: any constraint (stroke, tyre load, force), parameter changes, and "
             "behaviour while the current or voltage limits are active."),
    "printed": "NOT guaranteed: the printed LMIs are infeasible for the paper's parameters.",
    "comfort": ("NOT guaranteed: the predicted comfort, power and RMS voltage on other roads or speeds, "
                "the bump constraints (unless designed with design.comfort.peak_constraints), parameter "
                "changes, and behaviour while the current or voltage limits are active."),
}
SAMPLING_NOTE = ("Sampling: the sampled loop was verified (stability, H-infinity norm, bump response) "
                 "with the plant discretized exactly; inter-sample behaviour beyond that is not.")


# ---- rendering --------------------------------------------------------------------------------

def c_literal(x: float, precision: str) -> str:
    """A C floating literal that round-trips: float ``%.9g`` of the float32 value with ``f``, double
    ``%.17g``; always with a decimal point or exponent."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"non-finite coefficient {x!r}")
    if precision == "float":
        s = f"{float(np.float32(x)):.9g}"
    else:
        s = f"{x:.17g}"
    if not any(ch in s for ch in ".en"):
        s += ".0"
    if s.startswith("-0") and float(s) == 0.0:
        s = s[1:]
    return s + ("f" if precision == "float" else "")


def real_bits(precision: str) -> dict:
    """The unsigned integer type of a float/double's IEEE-754 bits for the input checks: ``type``,
    ``mag_mask`` (all but the sign), ``exp_ones`` (+Inf) as C literals, and ``of(x)``: the
    magnitude bits of the literal ``c_literal(x)`` (what the compiler makes of it; the float
    literal is the float32 value to 9 digits, which round-trips)."""
    if precision == "float":
        def of(x: float) -> str:
            return f"0x{int(np.float32(abs(float(x))).view(np.uint32)):08X}u"
        return {"type": "uint32_t", "mag_mask": "0x7FFFFFFFu", "exp_ones": "0x7F800000u", "of": of}

    def of64(x: float) -> str:
        return f"UINT64_C(0x{int(np.float64(abs(float(x))).view(np.uint64)):016X})"
    return {"type": "uint64_t", "mag_mask": "UINT64_C(0x7FFFFFFFFFFFFFFF)",
            "exp_ones": "UINT64_C(0x7FF0000000000000)", "of": of64}


def _dot(terms: list[tuple[str, float]]) -> str:
    """'a * x + b * y' over the non-zero coefficients (structural zeros of the realization skipped)."""
    parts = [f"({c} * {v})" for c, v, k in terms if k != 0.0]  # parenthesised: MISRA C 12.1
    return " + ".join(parts) if parts else "ZERO"


def _fma_chain(terms: list[tuple[str, float]], fma: str) -> str:
    """The sum of ``_dot`` with every addition fused into a multiply: fma(c2, v2, fma(c1, v1, c0 * v0)).

    Used for single precision on the Cortex-M4F, whose FPU has a fused multiply-add (vfma.f32) that
    strict C99 code (no contraction) would not use: one instruction per multiply-accumulate instead
    of two. The explicit call keeps the host build of the same code bit-identical, because C99's
    fmaf is correctly rounded on every conforming libm, exactly like the instruction.
    """
    parts = [(c, v) for c, v, k in terms if k != 0.0]
    if not parts:
        return "ZERO"
    expr = f"{parts[0][0]} * {parts[0][1]}"
    for c, v in parts[1:]:
        expr = f"{fma}({c}, {v}, {expr})"
    return expr


def _real_pole_pairs(Ad: np.ndarray) -> dict[int, int]:
    """{row: partner} for consecutive decoupled 1x1 blocks (real poles) of A, paired like a 2x2 block.

    In float on the host the upper step of such a pair also multiplies the zero coupling
    AD[i][partner] (exact: it adds +/-0): every row then has the shape of a 2x2 block row and gcc
    vectorizes the four rows in one SSE register (SLP) instead of mixing scalar and vector code
    (S3: 63 -> 50 instructions per step, bench/codegen.py). Not done where it does not pay: double
    (two lanes; S3 58 -> 63) and the scalar Cortex-M FPUs skip the zeros.
    """
    n = Ad.shape[0]
    alone = [i for i in range(n)
             if not np.any(np.delete(Ad[i], i)) and not np.any(np.delete(Ad[:, i], i))]
    pairs: dict[int, int] = {}
    for i in alone:
        if i not in pairs and i + 1 in alone:
            pairs[i], pairs[i + 1] = i + 1, i
    return pairs


def _nonfinite_detection_delay(computed: list[list[bool]], in_output: list[bool]) -> int | None:
    """Steps until a non-finite state value reaches the output of the generated upper step, at
    most (docs/design-notes.md#upper-anti-windup), or None when some state never reaches it.

    A NaN or Inf operand makes every sum and product it enters non-finite (NaN x c = NaN,
    Inf x c = +/-Inf for c != 0, NaN + a = NaN, Inf + a = Inf or NaN, 0 x Inf = NaN), and only
    the products the C computes count: ``computed[i][j]`` is true when the update of x_i
    multiplies x_j (a non-zero AD entry, or a zero coupling kept for SIMD), ``in_output[j]`` when
    the output multiplies x_j. A non-finite x_j at the start of a step makes the output of that
    step non-finite when ``in_output[j]`` (delay 0), else every x_i with ``computed[i][j]``
    non-finite at the next step: the delay is the shortest path from j to an output state in
    that graph (breadth-first search), maximised over j.

    Parameters
    ----------
    computed : (nk, nk) booleans, row i = state update i, column j = state x_j
    in_output : (nk,) booleans

    Returns
    -------
    int or None : the largest delay over the states (steps), None if a state has no path
    """
    nk = len(in_output)
    dist = [0 if in_output[j] else None for j in range(nk)]
    frontier = [j for j in range(nk) if in_output[j]]
    step = 0
    while frontier:
        step += 1
        nxt = []
        for j in range(nk):
            if dist[j] is None and any(computed[i][j] for i in frontier):
                dist[j] = step
                nxt.append(j)
        frontier = nxt
    if any(d is None for d in dist):
        return None
    return max(dist, default=0)


def _round(x: float, digits: int = 10) -> float:
    return float(f"{float(x):.{digits - 1}e}") + 0.0


def float_context(dd, precision: str, target: str) -> dict:
    """Everything the float/double templates need (plain lists and strings)."""
    d = dd.design
    prefix = f"regen_{d.scheme.lower()}"
    lit = lambda x: c_literal(x, precision)  # noqa: E731
    zero = lit(0.0)
    nk = dd.nk
    Ad, Bd, Cd, Dd = (np.asarray(m, float) for m in (dd.Ad, dd.Bd, dd.Cd, dd.Dd))
    # 1/phi folded into the output row at generation: the step yields i_ref (A) directly, with
    # no run-time division (a VDIV is ~14 cycles on the M4F)
    Cd, Dd = Cd / dd.phi, Dd / dd.phi
    y = ("stroke", "body_velocity")
    out_terms = [(f"CD[{j}]", f"x{j}", Cd[0, j]) for j in range(nk)]
    out_terms += [(f"DD[{j}]", y[j], Dd[0, j]) for j in range(2)]
    state_exprs = []
    use_fma = (target, precision) == ("cortex-m4f", "float")
    combine = (lambda t: _fma_chain(t, "fmaf")) if use_fma else _dot  # noqa: E731
    partner = _real_pole_pairs(Ad) if (target, precision) == ("host", "float") else {}
    for i in range(nk):
        # input terms first: every row then starts with the same pattern, which lets compilers
        # vectorize the rows (SLP) whatever the block structure of A
        terms = [(f"BD[{i}][{j}]", y[j], Bd[i, j]) for j in range(2)]
        # (a non-zero marker keeps the zero coupling term of a paired real pole)
        a_terms = [(f"AD[{i}][{j}]", f"x{j}", 1.0 if j == partner.get(i) else Ad[i, j]) for j in range(nk)]
        # explicit fmaf chains (no SLP): state terms first, as in the output row; the inputs then
        # stay live to the end of every chain, which saves register copies on the M4F
        terms = a_terms + terms if use_fma else terms + a_terms
        state_exprs.append(combine(terms).replace("ZERO", zero))
    detect_delay = _nonfinite_detection_delay(
        [[Ad[i, j] != 0.0 or j == partner.get(i) for j in range(nk)] for i in range(nk)],
        [Cd[0, j] != 0.0 for j in range(nk)])
    cl = dd.current_loop
    ver = dd.verification
    aw = dd.anti_windup
    law = (np.asarray(aw.L, float) * dd.phi) if aw is not None and aw.active else np.zeros(nk)
    bits = real_bits(precision)
    limits = (state_limit(aw.state_bound) if aw is not None and aw.state_bound is not None else None)
    guarantee = [f"Guarantee ({d.mode} mode): {d.guarantee}.", NOT_GUARANTEED[d.mode], SAMPLING_NOTE]
    import textwrap
    g_lines: list[str] = []
    for para in guarantee:
        g_lines += textwrap.wrap(para, 94) + [""]
    stability = controller_stability(dd.Ad)
    h = {
        "generator": GENERATOR, "scheme": d.scheme, "mode": d.mode, "gamma": f"{d.gamma:.6g}",
        "hinf_c": f"{ver.hinf_norm_continuous:.6g}", "hinf_d": f"{ver.hinf_norm:.6g}",
        "degradation": f"{ver.norm_degradation:+.3%}", "rate_upper": f"{1.0 / dd.ts_upper:g}",
        "rate_lower": f"{1.0 / dd.ts_lower:g}", "method": dd.method,
        "prewarp": f", prewarped at {dd.prewarp_hz:g} Hz" if dd.prewarp_hz else "",
        "delay": ", one sample of computation delay" if dd.delay else "",
        "realization": f"{dd.realization_name}, cond(T) {dd.realization.cond_T:.3g}",
        "max_abs_pole": f"{ver.max_abs_pole:.6f}", "precision": f"{precision} (target {target})",
        "digest": d.params.digest(), "guarantee": g_lines[:-1],
        "ts_upper": f"{dd.ts_upper:g}", "ts_lower": f"{dd.ts_lower:g}",
        "controller_stable": stability["open_loop_stable"],
        "controller_max_abs_pole": f"{stability['max_abs_pole']:.6g}",
    }
    return {
        "h": h, "prefix": prefix, "PREFIX": prefix.upper(), "real": precision, "zero": zero,
        "lit": lit, "lit_plain": lambda x: f"{x:g}", "nk": nk, "realization": dd.realization_name,
        "Ad": Ad.tolist(), "Bd": Bd.tolist(), "Cd": Cd[0].tolist(), "Dd": Dd[0].tolist(),
        "out_expr": combine(out_terms).replace("ZERO", zero), "state_exprs": state_exprs,
        "paired_real_poles": sorted((i, j) for i, j in partner.items() if i < j),
        "uses": {"AD": bool(np.any(Ad)), "BD": bool(np.any(Bd)), "CD": bool(np.any(Cd)),
                 "DD": bool(np.any(Dd))},
        "phi": dd.phi, "i_max": dd.i_max, "stroke_range": dd.ranges.stroke,
        "velocity_range": dd.ranges.body_velocity, "current_range": dd.ranges.current,
        "k1": float(cl.Kd[0]), "k2": float(cl.Kd[1]), "ts_lower": float(cl.ts), "u_max": float(cl.u_max),
        "kaw": float(cl.kaw_d), "anti_windup": cl.anti_windup, "ratio": dd.ratio,
        "uses_fma": use_fma, "bits": bits,
        "aw": {"active": bool(np.any(law)), "law": aw.law if aw is not None else "none",
               "L": law.tolist(), "radius": f"{aw.radius:g}" if aw is not None else "",
               "max_abs_pole": f"{aw.max_abs_pole_saturated:.6g}" if aw is not None else "",
               "limits": None if limits is None else [lit(v) for v in limits],
               "limit_bits": None if limits is None else [bits["of"](v) for v in limits],
               "detect_delay": detect_delay},
    }


def render_float(dd, precision: str = "float", target: str = "host") -> dict[str, bytes]:
    """C sources and headers of a float or double emission: {filename: bytes}."""
    if precision not in ("float", "double"):
        raise ConfigError("--precision", precision, "render_float handles float or double")
    ctx = float_context(dd, precision, target)
    env = environment("c")
    p = ctx["prefix"]
    files = {}
    for tpl, name in (("README.md.j2", "README.md"), ("types.h.j2", f"{p}_types.h"), ("upper.h.j2", f"{p}_upper.h"),
                      ("upper.c.j2", f"{p}_upper.c"), ("current.h.j2", f"{p}_current.h"),
                      ("current.c.j2", f"{p}_current.c"), ("ctrl.h.j2", f"{p}_ctrl.h"),
                      ("ctrl.c.j2", f"{p}_ctrl.c")):
        files[name] = env.get_template(tpl).render(**ctx).encode()
    return files


def build_files(prefix: str, sources: list[str], h: dict, headers: list[str] = (),
                uses_libm: bool = False) -> dict[str, bytes]:
    """Makefile, CMakeLists.txt and ``<prefix>Config.cmake.in`` building (and, with CMake,
    installing and exporting as ``<prefix>::<prefix>``) the static library ``lib<prefix>.a``."""
    from . import __version__
    from .cflags import STRICT
    env = environment("c")
    srcs = sorted(sources)
    ctx = {"prefix": prefix, "PREFIX": prefix.upper(), "sources": srcs, "h": h,
           "core_sources": [c for c in srcs if not c.endswith("_si.c")],
           "si_sources": [c for c in srcs if c.endswith("_si.c")], "headers": sorted(headers),
           "uses_libm": uses_libm, "version": __version__,
           "warn_flags": [f for f in STRICT if not f.startswith("-std=")]}
    return {"Makefile": env.get_template("Makefile.j2").render(**ctx).encode(),
            "CMakeLists.txt": env.get_template("CMakeLists.txt.j2").render(**ctx).encode(),
            f"{prefix}Config.cmake.in": env.get_template("Config.cmake.in.j2").render(**ctx).encode()}


_PROTO = re.compile(r"^([A-Za-z_][\w ]*?[\w*]+)\s+\**(\w+)\(([^)]*)\);\s*$", re.M)


def function_signatures(files: dict[str, bytes]) -> list[dict]:
    """Prototypes declared in the emitted headers: [{name, signature, header}], sorted by name."""
    out = []
    for name in sorted(files):
        if not name.endswith(".h"):
            continue
        for m in _PROTO.finditer(files[name].decode()):
            sig = " ".join(m.group(0).strip().rstrip(";").split())
            out.append({"name": m.group(2), "signature": sig + ";", "header": name})
    return sorted(out, key=lambda f: f["name"])


# ---- emission --------------------------------------------------------------------------------

def _mat(M) -> list:
    return [[_round(v) for v in row] for row in np.atleast_2d(np.asarray(M, float))]


def controller_stability(Ad, anti_windup=None) -> dict:
    """Open-loop stability of the discrete upper controller (manifest ``controller_stability``).

    Without anti-windup the controller's state is driven by y alone (the i_ref limit clamps the
    output, not the state): a stable controller keeps a bounded state under any saturation, an
    unstable one (possible: H-infinity output feedback does not ask for a stable controller) is
    stabilised only through the loop, and while i_ref is saturated its state can grow without
    bound. With the observer-form conditioning (``anti_windup``, docs/design-notes.md#upper-anti-windup)
    the state is bounded in every regime (Ad - L Cd Schur): no warning then."""
    r = float(np.max(np.abs(np.linalg.eigvals(np.asarray(Ad, float))))) if np.size(Ad) else 0.0
    stable = r < 1.0
    bounded = anti_windup is not None and anti_windup.state_bound is not None
    return {"max_abs_pole": _round(r, 6), "open_loop_stable": stable,
            "state_bounded_under_saturation": bool(bounded),
            "warning": None if bounded else (
                f"the upper controller is open-loop unstable (max |z| of Ad {r:.6g} >= 1) and "
                f"anti_windup.upper is none: while i_ref is saturated its state can grow without "
                f"bound; use anti_windup.upper = \"observer\" or a design with a stable controller")}


def warnings(manifest: dict) -> list[str]:
    """The warnings an emission's manifest carries (controller stability, fixed-point scaling)."""
    out = []
    w = manifest.get("controller_stability", {}).get("warning")
    if w:
        out.append(w)
    fx = manifest.get("fixedpoint", {})
    for key in ("quantization", "checks"):
        w = fx.get(key, {}).get("warning") if isinstance(fx.get(key), dict) else None
        if w:
            out.append(w)
    return out


def manifest(dd, precision: str, target: str, files: dict[str, bytes], extra: dict | None = None) -> dict:
    """The manifest of an emission (keys documented in README / issue 4)."""
    d = dd.design
    v = d.verification
    cl = dd.current_loop
    cpl = lambda arr: [[_round(z.real, 6), _round(z.imag, 6)] for z in  # noqa: E731
                       sorted(np.asarray(arr), key=lambda z: (round(z.real, 6), round(z.imag, 6)))]
    m = {
        "generator": GENERATOR,
        "inputs_sha256": d.params.digest(),
        "scheme": d.scheme, "mode": d.mode, "guarantee": d.guarantee,
        "not_guaranteed": NOT_GUARANTEED[d.mode], "sampling_note": SAMPLING_NOTE,
        "method": dd.method, "prewarp_hz": dd.prewarp_hz, "delay": dd.delay,
        "ts_upper": dd.ts_upper, "ts_lower": dd.ts_lower, "ratio": dd.ratio,
        "precision": precision, "target": target,
        "gamma": _round(d.gamma, 6), "rho_m2_s": _round(d.rho, 6),
        "continuous_verification": {"hinf_norm": _round(v.hinf_norm, 6),
                                    "peak_bounds": [_round(b, 6) for b in v.peak_bounds],
                                    "closed_loop_poles": cpl(v.closed_loop_poles),
                                    "controller_poles": cpl(v.controller_poles)},
        "controller": {k: _mat(getattr(d.controller, k)) for k in "ABCD"},
        "controller_units": "SI: y = [stroke m, body velocity m/s] in, force N out",
        "discrete": {"Ad": _mat(dd.Ad), "Bd": _mat(dd.Bd), "Cd": _mat(dd.Cd), "Dd": _mat(dd.Dd)},
        "realization": dd.realization_name,
        "controller_stability": controller_stability(dd.Ad, dd.anti_windup),
        "anti_windup": None if dd.anti_windup is None else dd.anti_windup.as_dict(),
        "conditioning": dd.conditioning,
        "discrete_verification": dd.verification.as_dict(),
        "current_loop": {"Kd": [_round(k) for k in cl.Kd], "kaw_d": _round(cl.kaw_d),
                         "anti_windup": cl.anti_windup, "ts": cl.ts, "ad": _round(cl.ad),
                         "bd": _round(cl.bd), "bvd": _round(cl.bvd),
                         "poles_d": cpl(cl.poles_d)},
        "limits": {"i_max_A": dd.i_max, "u_max_V": float(cl.u_max), "force_max_N": float(d.params.limits.umax),
                   "phi_N_per_A": dd.phi, "stroke_range_m": dd.ranges.stroke,
                   "body_velocity_range_m_s": dd.ranges.body_velocity,
                   "current_range_A": dd.ranges.current},
        "status_bits": {"NONFINITE": 1, "RANGE": 2, "SATURATED": 4, "OVERFLOW": 8},
        "functions": function_signatures(files),
        "files": {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())},
    }
    if extra:
        m.update(extra)
    return m


@dataclass(frozen=True)
class Emission:
    """Rendered output of one design.

    discrete : the :class:`~codegen.discretize.DiscreteDesign` rendered.
    files : relative path -> content (bytes), ``manifest.json`` included.
    prefix : C symbol prefix.
    """

    discrete: object
    precision: str
    target: str
    prefix: str
    files: dict = field(default_factory=dict)

    @property
    def manifest(self) -> dict:
        return json.loads(self.files["manifest.json"])

    def write(self, out_dir: str | Path, field_name: str = "--out") -> Path:
        """Replace ``out_dir`` by exactly these files, atomically (an existing folder is untouched
        on any failure)."""
        from .fsutil import atomic_write_tree
        atomic_write_tree(out_dir, dict(self.files), field_name)
        return Path(out_dir)


def _check_rate(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(name, value, "allowed a positive, finite rate in Hz")
    return float(value)


def _round_current_loop(cl):
    """The current-loop constants as emitted (10 significant digits, like the controller)."""
    return replace(cl, Kd=np.array([_round(k) for k in cl.Kd]), kaw_d=_round(cl.kaw_d),
                   u_max=_round(cl.u_max), i_max=_round(cl.i_max), ts=_round(cl.ts))


def discrete_design(params, scheme: str, *, mode: str | None = None, method: str | None = None,
                    rate_upper: float | None = None, rate_lower: float | None = None,
                    prewarp_hz: float | None = None, delay: bool | None = None,
                    realization: str = "modal", design_envelope: bool = False, design=None):
    """Params + options -> verified :class:`~codegen.discretize.DiscreteDesign` (as emitted).

    Options override ``params.sampling``; errors name the CLI option (``--rate-upper`` ...).
    ``design``: a :class:`~codegen.synthesis.Design` to discretize instead of a fresh synthesis
    (e.g. :func:`codegen.designs.load_design`); it must be for these params (without the overrides).
    """
    from . import params as P
    from .discretize import METHODS, InputRanges, discretize

    changes: dict = {}
    if method is not None:
        if method not in METHODS:
            raise ConfigError("--method", method, "allowed one of " + ", ".join(METHODS))
        changes["method"] = method
    if rate_upper is not None:
        changes["rate_upper"] = _check_rate("--rate-upper", rate_upper)
    if rate_lower is not None:
        changes["rate_lower"] = _check_rate("--rate-lower", rate_lower)
    if prewarp_hz is not None:
        changes["prewarp_hz"] = _check_rate("--prewarp", prewarp_hz)
    if delay is not None:
        changes["delay"] = bool(delay)
    if changes:
        try:
            params = P.override(params, "sampling", **changes)
        except ConfigError as e:
            # a cross-field rule broken by an option: name the option the user typed
            option = {"sampling.rate_upper": ("rate_upper", "--rate-upper"),
                      "sampling.rate_lower": ("rate_lower", "--rate-lower"),
                      "sampling.prewarp_hz": ("prewarp_hz", "--prewarp")}.get(e.field)
            if option is not None and option[0] in changes:
                raise ConfigError(option[1], e.value, e.allowed.replace("sampling.rate_upper", "--rate-upper")
                                  if "rate_upper" in changes else e.allowed) from None
            raise
    if design is None:
        design = design_for(params, scheme, mode, design_envelope)
    elif design.scheme != scheme:
        raise ConfigError("--scheme", scheme, f"the design is for {design.scheme}")
    elif changes:
        design = replace(design, params=params)
    dd = discretize(design, realization=realization,
                    upper_field="--rate-upper" if rate_upper is not None else "sampling.rate_upper",
                    lower_field="--rate-lower" if rate_lower is not None else "sampling.rate_lower")
    return _as_emitted(replace(dd, ranges=InputRanges.for_params(params)))


def build(params, scheme: str, *, mode: str | None = None, method: str | None = None,
          rate_upper: float | None = None, rate_lower: float | None = None,
          prewarp_hz: float | None = None, delay: bool | None = None, precision: str = "float",
          target: str = "host", realization: str = "modal", design_envelope: bool = False,
          design=None) -> Emission:
    """Design, discretize, verify and render one scheme.

    Parameters
    ----------
    params : validated :class:`~codegen.params.Params`.
    scheme : "S1", "S2" or "S3".
    mode : synthesis mode (default ``params.design.mode``).
    method, rate_upper, rate_lower, prewarp_hz, delay : override ``params.sampling`` (Hz, bool).
    precision : "float", "double", "fixed16" or "fixed32".
    target : "host", "cortex-m4f" or "cortex-m0".
    realization : "modal" (default), "schur" or "direct" (:mod:`codegen.realize`).
    design_envelope : rigorous mode: design for the guaranteed envelope (see ``synthesize``).
    design : a verified Design to use instead of synthesizing (see :func:`discrete_design`).

    Returns
    -------
    Emission with ``files`` (relative path -> bytes) including ``manifest.json``.

    Raises
    ------
    ConfigError : a bad option (one line naming it); VerificationError : a sampled design that is
        unstable or degraded beyond ``sampling.max_norm_degradation``; InfeasibleDesign.
    """
    _check_output_kind(precision, target)
    dd = discrete_design(params, scheme, mode=mode, method=method, rate_upper=rate_upper,
                         rate_lower=rate_lower, prewarp_hz=prewarp_hz, delay=delay,
                         realization=realization, design_envelope=design_envelope, design=design)
    return emission(dd, precision, target)


def _check_output_kind(precision: str, target: str) -> None:
    if precision not in PRECISIONS:
        raise ConfigError("--precision", precision, "allowed one of " + ", ".join(PRECISIONS))
    if target not in TARGETS:
        raise ConfigError("--target", target, "allowed one of " + ", ".join(TARGETS))


def _as_emitted(dd):
    """The DiscreteDesign with the current-loop constants and input ranges as the C records them
    (10 significant digits; idempotent)."""
    r = dd.ranges
    ranges = type(r)(stroke=_round(r.stroke), body_velocity=_round(r.body_velocity), current=_round(r.current))
    return replace(dd, current_loop=_round_current_loop(dd.current_loop), ranges=ranges)


def emission(dd, precision: str = "float", target: str = "host") -> Emission:
    """Render a verified :class:`~codegen.discretize.DiscreteDesign` (e.g. of
    :func:`codegen.discretize.discretize`) into an :class:`Emission`.

    Parameters
    ----------
    dd : the sampled, realized and verified design; its ``design.params`` give the rates, limits and
        sensor ranges. The current-loop constants and ranges are rendered to 10 significant digits.
    precision : "float", "double", "fixed16" or "fixed32".
    target : "host", "cortex-m4f" or "cortex-m0".

    Returns
    -------
    Emission with ``files`` (relative path -> bytes) including ``manifest.json``.
    """
    _check_output_kind(precision, target)
    dd = _as_emitted(dd)
    scheme = dd.design.scheme
    extra: dict = {}
    if precision in ("float", "double"):
        files = render_float(dd, precision, target)
        prefix = f"regen_{scheme.lower()}"
    else:
        try:
            fx = importlib.import_module("codegen.fixedpoint")
        except ModuleNotFoundError as exc:
            if exc.name != "codegen.fixedpoint":
                raise
            raise ConfigError("--precision", precision, "fixed-point support not installed") from None
        files = dict(fx.render_fixed(dd, precision, target))
        prefix = fx.prefix_for(precision, scheme)
        for name in [n for n in files if n.endswith("_plan.json")]:
            extra["fixedpoint"] = json.loads(files[name])
    ctx_h = {"generator": GENERATOR, "digest": params_digest(dd)}
    sources = [n for n in files if n.endswith(".c") and "/" not in n]
    headers = [n for n in files if n.endswith(".h") and "/" not in n]
    uses_libm = any(b"fmaf(" in files[n] for n in sources)  # fabsf is inlined everywhere
    files.update(build_files(prefix, sources, ctx_h, headers, uses_libm))
    if target != "host":
        try:
            tg = importlib.import_module("codegen.targets")
        except ModuleNotFoundError as exc:
            if exc.name != "codegen.targets":
                raise
            raise ConfigError("--target", target, "Cortex-M target support not installed") from None
        files.update(tg.build_files(target, dict(files), prefix))
        report = files.get(f"{target}_build.json")
        if report is not None:  # text/data/bss and worst-case stack, measured by the cross compiler
            extra["target_build"] = json.loads(report)
    # MISRA C:2012 deviation record (static: from the emitted text; sil_tests/test_misra.py checks
    # it against cppcheck's misra addon)
    files["MISRA_DEVIATIONS.md"] = misra.deviations_markdown(files, f"{prefix} ({precision}, {target})").encode()
    extra["misra"] = misra.summary(files)
    man = manifest(dd, precision, target, files, extra)
    from .codereport import add_report  # report.html: from the manifest; its sha256 joins man["files"]
    add_report(files, man, dd, precision, target)
    files["manifest.json"] = (json.dumps(man, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()
    return Emission(discrete=dd, precision=precision, target=target, prefix=prefix, files=files)


def params_digest(dd) -> str:
    return dd.design.params.digest()


def default_emissions(params=None, *, resynthesize: bool = False) -> dict[str, Emission]:
    """The designs of ``generated/``: S1, S2, S3 on ``params`` (default: the paper's), paper mode, float.

    The controllers are :func:`codegen.designs.design_for`'s: the packaged designs for the built-in
    synthesis inputs (byte-identical output on any machine), a fresh synthesis otherwise.
    ``resynthesize``: solve the LMIs afresh even where a packaged design applies (the written
    folder then shows what this machine's solver makes; nothing later reads it back).
    """
    from . import params as P
    from .synthesis import synthesize_cached
    params = params if params is not None else P.load(None)
    return {s: build(params, s, mode="paper", precision="float",
                     design=synthesize_cached(params, s, "paper") if resynthesize else None)
            for s in DEFAULT_SCHEMES}


def tree_files(emissions: dict[str, Emission]) -> dict[str, bytes]:
    """{scheme/relpath: bytes} of several emissions (the layout of ``generated/``), with the
    ownership stamps the writer adds (:data:`codegen.fsutil.STAMP`: one per scheme, one on top)."""
    from .fsutil import STAMP, stamp_bytes
    out = {STAMP: stamp_bytes("generate")}
    for scheme, em in emissions.items():
        for rel, data in em.files.items():
            out[f"{scheme}/{rel}"] = data
        out[f"{scheme}/{STAMP}"] = stamp_bytes("emit")
    return out


def diff_tree(root: str | Path, files: dict[str, bytes]) -> list[str]:
    """Differences between the folder ``root`` and ``files``: ['changed S1/x.c', 'missing ...', 'extra ...']."""
    root = Path(root)
    diffs = []
    on_disk = set()
    if root.is_dir():
        for p in root.rglob("*"):
            if p.is_file():
                on_disk.add(p.relative_to(root).as_posix())
    for rel in sorted(files):
        if rel not in on_disk:
            diffs.append(f"missing {rel}")
        elif (root / rel).read_bytes() != files[rel]:
            diffs.append(f"changed {rel}")
    for rel in sorted(on_disk - set(files)):
        diffs.append(f"extra {rel}")
    return diffs
