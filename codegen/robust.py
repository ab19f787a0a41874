"""Robustness of a fixed design over the car it is fitted to: the ``[robust]`` parameter box.

A design is made for the nominal parameters; the car differs (passengers and luggage add up to
130 kg per corner, tyre, spring, damper and winding resistance drift). :func:`evaluate_point`
evaluates one fixed design -- the recovered continuous controller, discretized as emitted, with
the current loop designed for the nominal motor -- on the plant of one parameter point:

* closed-loop stability: max real part of the continuous closed-loop poles (1/s) and max |z| of
  the sampled-data loop (ZOH plant, emitted discrete controller);
* H-infinity norm of the continuous closed loop (w -> z);
* generalized-H2 (energy-to-peak) peaks of the three constraint channels at the design's rho;
* the simulated bump (plant of the point, emitted controller, nominal current loop): peak stroke,
  tyre-load and force ratios (|.| <= 1 allowed);
* ISO 2631-1 W_k-weighted RMS body acceleration on an ISO 8608 class-C road.

What changes with the point: the quarter car (ms, mu, ku, ks, cs), the tyre static load
(ms + mu) g that normalises the tyre-load channel, and the motor (R, L, phi) of the current loop's
plant. The controller keeps its nominal i_ref = u / phi_nominal, so a different phi scales the
applied force by phi / phi_nominal: in the continuous model B2, D12 and D22 are scaled by that
ratio (an input-multiplicative gain).

Each point is a pure function of (design, nominal params, point), so the grid is parallel-friendly.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from .errors import ConfigError
from .params import Params

ROAD_CLASS = "C"  # the ISO 8608 class of the W_k figure (rms_body_acc_wk_class_c)

METRICS = (
    # key, label, unit, "max" (larger is worse) or "min"
    ("max_real_pole", "closed-loop max Re(s)", "1/s", "max"),
    ("max_abs_z", "sampled-data loop max |z|", "-", "max"),
    ("hinf_norm", "H-infinity norm w->z", "-", "max"),
    ("gh2_peak_stroke", "energy-to-peak bound, stroke", "-", "max"),
    ("gh2_peak_tyre_load", "energy-to-peak bound, tyre load", "-", "max"),
    ("gh2_peak_force", "energy-to-peak bound, force", "-", "max"),
    ("bump_peak_stroke_ratio", "bump peak stroke / hmax", "-", "max"),
    ("bump_peak_tyre_load_ratio", "bump peak tyre load / static", "-", "max"),
    ("bump_peak_force_ratio", "bump peak force / umax", "-", "max"),
    ("rms_body_acc_wk_class_c", "W_k RMS body acc., class C", "m/s^2", "max"),
)


def box(params: Params) -> dict[str, tuple[str, float, float]]:
    """{name: (section, lo, hi)} of the uncertain parameters (degenerate intervals dropped)."""
    return {k: v for k, v in params.robust.intervals(params).items() if v[2] > v[1]}


def at_point(params: Params, point: dict[str, float]) -> Params:
    """``params`` with the fields of ``point`` ({name: value}) replaced, validated."""
    from . import params as P
    by_section: dict[str, dict] = {}
    names = params.robust.intervals(params)
    for name, value in point.items():
        if name not in names:
            raise ConfigError(f"robust.{name}", value, "not a parameter of the box")
        by_section.setdefault(names[name][0], {})[name] = float(value)
    out = params
    for section, changes in by_section.items():
        out = replace(out, **{section: replace(getattr(out, section), **changes)})
    return P.validate(out)


def vertices(params: Params) -> list[dict[str, float]]:
    """The 2^m vertices of the box as {name: value} (m uncertain parameters)."""
    b = box(params)
    names = list(b)
    return [dict(zip(names, combo)) for combo in itertools.product(*((b[n][1], b[n][2]) for n in names))]


MAX_GRID_POINTS = 20_000   # about an hour of evaluation on two cores; a cluster campaign beyond that


def grid(params: Params, n: int) -> list[dict[str, float]]:
    """The n^m points of a regular grid over the box (n >= 2 includes the vertices)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ConfigError("--grid", n, "allowed an integer >= 2 (points per parameter)")
    b = box(params)
    names = list(b)
    if n ** len(names) > MAX_GRID_POINTS:  # each point is a closed-loop analysis and a simulation
        raise ConfigError("--grid", n, f"allowed at most {MAX_GRID_POINTS} points in all ({n}^{len(names)} "
                                       f"= {n ** len(names)} for the {len(names)} parameters of [robust])")
    axes = [np.linspace(b[k][1], b[k][2], n) for k in names]
    return [dict(zip(names, map(float, combo))) for combo in itertools.product(*axes)]


def plant_at(nominal: Params, point_params: Params, scheme: str):
    """Generalized plant at a point, with the nominal controller's force scaling phi / phi_nominal."""
    from .plant import plant
    p = plant(point_params, scheme)
    k = point_params.motor.phi / nominal.motor.phi
    return replace(p, B2=p.B2 * k, D12=p.D12 * k, D22=p.D22 * k)


@dataclass(frozen=True)
class FixedDesign:
    """What :func:`evaluate_point` needs of a design, as plain arrays (picklable, no solver state).

    controller: continuous (A, B, C, D) in SI; discrete: emitted (Ad, Bd, Cd, Dd, ts_upper);
    current_loop: the nominal :class:`~codegen.current_loop.CurrentLoopDesign`; i_max (A) the
    emitted i_ref clamp; rho (m^2/s) of the peak bounds.
    """

    scheme: str
    mode: str
    controller: object
    discrete: tuple
    current_loop: object
    i_max: float
    rho: float


def fixed_design(design, params: Params) -> FixedDesign:
    """The design as emitted (modal realization, ``params.sampling``) for :func:`evaluate_point`."""
    from .emit import discrete_design
    dd = discrete_design(params, design.scheme, mode=design.mode, design=design)
    return FixedDesign(scheme=design.scheme, mode=design.mode, controller=design.controller,
                       discrete=(dd.Ad, dd.Bd, dd.Cd, dd.Dd, dd.ts_upper), current_loop=dd.current_loop,
                       i_max=float(dd.i_max), rho=float(design.rho))


def evaluate_point(fd: FixedDesign, nominal: Params, point: dict[str, float], *,
                   road_duration: float = 10.0, road_seed: int = 0) -> dict:
    """Every metric of :data:`METRICS` for the fixed design on the plant at ``point``.

    Parameters
    ----------
    fd : :func:`fixed_design` of the nominal design.
    nominal : the parameters the design was made for (its controller converts force with their phi).
    point : {parameter name: value in its unit}.
    road_duration : s of class-C road (at ``nominal.road.speed_kmh``) for the W_k RMS.
    """
    from . import road as R
    from .discretize import DiscreteStateSpace, discrete_closed_loop
    from .energy import metrics
    from .simulate import DiscreteLower, DiscreteUpper, simulate
    from .synthesis.verify import closed_loop, gh2_norms, hinf_norm

    prm = at_point(nominal, point)
    p = plant_at(nominal, prm, fd.scheme)
    cl = closed_loop(p, fd.controller)
    poles = np.linalg.eigvals(cl.A)
    max_re = float(np.max(poles.real))
    Ad, Bd, Cd, Dd, ts = fd.discrete
    dcl = discrete_closed_loop(p, Ad, Bd, Cd, Dd, ts)
    max_z = float(np.max(np.abs(np.linalg.eigvals(dcl.A))))
    out = {"point": dict(point), "max_real_pole": max_re, "max_abs_z": max_z, "stable": max_re < 0 and max_z < 1}
    if max_re < 0:
        hn, _ = hinf_norm(cl.A, cl.B, cl.Cz, cl.Dz)
        g = np.sqrt(fd.rho) * gh2_norms(cl)
    else:
        hn, g = math.inf, np.full(3, math.inf)
    out.update(hinf_norm=float(hn), gh2_peak_stroke=float(g[0]), gh2_peak_tyre_load=float(g[1]),
               gh2_peak_force=float(g[2]))
    if max_z < 1:
        def run(road):
            up = DiscreteUpper(DiscreteStateSpace(Ad, Bd, Cd, Dd, ts), nominal)
            up.i_max = fd.i_max
            return metrics(simulate(prm, road, up, DiscreteLower(fd.current_loop), label=fd.scheme))
        mb = run(R.bump(prm))
        mc = run(R.iso8608(ROAD_CLASS, nominal.road.speed_kmh, road_duration, seed=road_seed))
        out.update(bump_peak_stroke_ratio=mb["peak_stroke_ratio"], bump_peak_tyre_load_ratio=mb["peak_tyre_load_ratio"],
                   bump_peak_force_ratio=mb["peak_force_ratio"], rms_body_acc_wk_class_c=mc["rms_body_acc_wk"])
    else:
        out.update({k: math.inf for k in ("bump_peak_stroke_ratio", "bump_peak_tyre_load_ratio",
                                          "bump_peak_force_ratio", "rms_body_acc_wk_class_c")})
    out["bump_constraints_ok"] = bool(max(out["bump_peak_stroke_ratio"], out["bump_peak_tyre_load_ratio"],
                                          out["bump_peak_force_ratio"]) <= 1.0)
    return out


def worst_cases(results: list[dict]) -> list[dict]:
    """For each metric of :data:`METRICS`: the worst value over ``results`` and its point."""
    rows = []
    for key, label, unit, sense in METRICS:
        pick = max if sense == "max" else min
        r = pick(results, key=lambda r: r[key])
        rows.append({"metric": key, "label": label, "unit": unit, "worst": r[key], "point": r["point"]})
    return rows


def evaluate(design, params: Params, *, grid_n: int | None = None, road_duration: float = 10.0,
             road_seed: int = 0, progress=None) -> dict:
    """Evaluate ``design`` at every vertex of ``params.robust`` and, with ``grid_n``, on the grid.

    Returns {"box": {name: [lo, hi]}, "road": the road of ``rms_body_acc_wk_class_c`` (iso_class,
    speed_kmh, duration_s, seed), "nominal": metrics at the nominal point, "vertices": [...],
    "grid": [...], "worst": worst_cases over all, "all_stable", "all_bump_ok", "vertices_stable",
    "vertices_bump_ok"}.
    """
    if not box(params):
        raise ConfigError("robust", "{}", "the box is empty: list at least one parameter with lo < hi")
    fd = fixed_design(design, params)
    vs = vertices(params)
    gs = [g for g in grid(params, grid_n) if g not in vs] if grid_n else []
    pts = vs + gs
    res = []
    for i, pt in enumerate(pts):
        res.append(evaluate_point(fd, params, pt, road_duration=road_duration, road_seed=road_seed))
        if progress is not None:
            progress((i + 1) / len(pts))
    nominal = evaluate_point(fd, params, {}, road_duration=road_duration, road_seed=road_seed)
    vres, gres = res[:len(vs)], res[len(vs):]
    return {"scheme": design.scheme, "mode": design.mode, "rho": fd.rho,
            "box": {k: [lo, hi] for k, (_, lo, hi) in box(params).items()},
            # the road of every rms_body_acc_wk_class_c below (docs/design-notes.md#json-roads)
            "road": {"iso_class": ROAD_CLASS, "speed_kmh": params.road.speed_kmh, "duration_s": road_duration,
                     "seed": road_seed},
            "nominal": nominal, "vertices": vres, "grid": gres, "worst": worst_cases(res),
            "vertices_stable": all(r["stable"] for r in vres),
            "vertices_bump_ok": all(r["bump_constraints_ok"] for r in vres),
            "all_stable": all(r["stable"] for r in res),
            "all_bump_ok": all(r["bump_constraints_ok"] for r in res)}
