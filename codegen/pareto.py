"""The comfort-energy Pareto front: comfort-mode designs swept over recovered power, each verified
and simulated with its generated C (SIL) on the design road and on the paper's bump.

Sweep (epsilon-constraint method, docs/design-notes.md#comfort-energy-design): first the best-comfort
design (no power term) and the most-power design (energy weight :data:`MAX_POWER_WEIGHT`, comfort a
tie-breaker), both under the configured RMS-voltage constraint; their predicted recovered powers
P_lo, P_hi bound the front. Then ``points`` designs minimise W_k comfort subject to
P_regen >= P_j for P_j evenly spaced in [max(P_lo, min_power), P_lo + :data:`TOP` (P_hi - P_lo)]
(the first one at P_lo is the best-comfort design itself); the interior level nearest the power
of S1 paper mode simulated on the same road is moved onto it (:func:`with_paper_level`) and designed
with ``design.comfort.fill_voltage_budget`` (:data:`PAPER_LEVEL_FILL`). The power constraint is guaranteed by
the LMIs for the design model's current loop (``design.comfort.current_loop_model``, default: the
lower layer as a first-order lag; a convex bound through the exact power identity);
every point is then emitted as float C, compiled, and simulated in the two-layer loop; the metrics
reported are the simulated ones.

Tasks: a front is 2 + ``points`` - 1 + 4 self-contained tasks (parameters in, plain data out): the two
bounds (the best-comfort one is also the first point: designed, emitted and simulated once), the
other points, and the references (passive and passive-short; S1, S2, S3 paper mode with SIL).
With ``workers`` = 1 they run in turn in this process; with ``workers`` > 1 on a dask.distributed
LocalCluster of that many processes, with ``scheduler`` on an existing dask cluster (the same
machinery as :mod:`codegen.campaign`). The bounds and S1 paper mode go first (the points' power
demands need them), the other references fill workers left idle. The front is the same byte for byte whichever runs it.
Per worker the roads are built once. Where a point's time goes (docs/design-notes.md#front-timing):
the LMI solve (about half), the SIL compile of its C, the two simulations and its emission, whose
discrete verification (bump comparison, lifted to one controller period) is kept in full.
"""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np

from .errors import ConfigError
from .params import Params, override

ROADS = ("iso8608",)      # the road kinds a front is designed for (white road velocity)
MAX_POWER_WEIGHT = 1.0  # m^2/s^4/W: the loss term (~30 W) then outweighs comfort (~0.5 m^2/s^4) 60-fold
TOP = 0.97                # fraction of [P_lo, P_hi] spanned (the last 3 % are numerically delicate)
# design.comfort.fill_voltage_budget at the point at S1's power: its first design's exact loop uses
# 21.7-22.0 V of the 23 V budget, the redesign 22.5-22.7 V, and the simulated W_k RMS goes from
# 0.7065-0.7081 to 0.7054-0.7059 m/s^2 (0.95 x S1's 0.7474 = 0.7100) over 8 perturbed solves, its
# power from 10.98-11.05 W to 11.03-11.07 W (S1's 10.94 W), saturation 4.1-4.4 %
# (docs/design-notes.md#comfort-energy-design). Not at the other points: at best comfort the
# redesign's prediction is better but its simulation worse (0.5964 against 0.5951 m/s^2, 4.4 %
# saturated: more clipping), and one more design per point would cost the front 50 % more time.
PAPER_LEVEL_FILL = True
CSV_COLUMNS = ("index", "min_power_w", "energy_weight", "rms_body_acc_wk", "rms_body_acc",
               "avg_power_regen_w", "rms_body_acc_wk_predicted", "avg_power_regen_w_predicted",
               "peak_stroke_ratio_bump", "constraints_ok_bump", "rms_stroke_m", "voltage_saturation_fraction",
               "controller_order")


def check_points(points) -> int:
    """``points`` if it is a valid ``--points`` (an integer in [1, 200]), else ConfigError."""
    if isinstance(points, bool) or not isinstance(points, int) or not 1 <= points <= 200:
        raise ConfigError("--points", points, "allowed an integer in [1, 200]")
    return points


def check_min_power(params: Params, min_power: float | None) -> None:
    """ConfigError unless ``min_power`` (W; None: no demand) is finite and below the road's power
    input ku q / 2 (no design recovers more); cheap, so callers check it before any design."""
    from .synthesis.comfort import max_power_bound
    if min_power is None:
        return
    if isinstance(min_power, bool) or not isinstance(min_power, (int, float)) or not math.isfinite(min_power):
        raise ConfigError("--min-power", min_power, "allowed a finite number in W")
    pin = max_power_bound(params)
    if min_power >= pin:
        raise ConfigError("--min-power", min_power, f"allowed below {pin:.4g} W, the average power the "
                          "road puts into the car (no design recovers more)")


def road_params(params: Params, iso_class: str | None = None, speed_kmh: float | None = None,
                duration: float | None = None, seed: int | None = None) -> Params:
    """``params`` with ``[road]`` overridden (the design road of the comfort designs is ``[road]``)."""
    changes = {k: v for k, v in (("iso_class", iso_class), ("speed_kmh", speed_kmh),
                                 ("duration", duration), ("seed", seed)) if v is not None}
    if not changes:
        return params
    names = {"iso_class": "--class", "speed_kmh": "--speed", "duration": "--duration", "seed": "--seed"}
    try:
        return override(params, "road", **changes)
    except ConfigError as e:
        name = e.field.split(".")[-1]
        raise ConfigError(names.get(name, e.field), e.value, e.allowed) from None


def simulate_design(params: Params, design, road, bump_road) -> dict:
    """Emit ``design`` as float C, compile it (SIL), simulate it on ``road`` and ``bump_road``.

    Returns the point's metrics: ``rms_body_acc_wk``, ``rms_body_acc`` (m/s^2), ``avg_power_regen_w``
    (W, physical sign), ``voltage_saturation_fraction``, ``rms_stroke_m`` on the road;
    ``peak_stroke_ratio_bump``, ``constraints_ok_bump`` on the bump.
    """
    from . import emit, sil
    from .energy import metrics
    from .simulate import simulate
    em = emit.build(params, design.scheme, design=design, precision="float")
    L = sil.load(em)
    res = simulate(params, road, L.upper(), L.lower(), label=f"{design.scheme} {design.mode}")
    m = metrics(res, params)
    mb = metrics(simulate(params, bump_road, L.upper(), L.lower(), label="bump"), params)
    return {"rms_body_acc_wk": m["rms_body_acc_wk"], "rms_body_acc": m["rms_body_acc"],
            "avg_power_regen_w": m["avg_power_regen_w"],
            "voltage_saturation_fraction": m["voltage_saturation_fraction"],
            "rms_stroke_m": float(np.sqrt(np.mean(res.states[:, 0] ** 2))),
            "peak_stroke_ratio_bump": mb["peak_stroke_ratio"], "constraints_ok_bump": mb["constraints_ok"],
            "peak_tyre_load_ratio_bump": mb["peak_tyre_load_ratio"],
            "peak_force_ratio_bump": mb["peak_force_ratio"]}


def _point(params: Params, scheme: str, min_power: float | None, road, bump_road) -> dict:
    """The front point demanding ``min_power`` (W; None: none), designed, emitted and simulated."""
    from .synthesis import synthesize
    p = override(params, "design.comfort", min_power_w=min_power)
    return _point_of(p, synthesize(p, scheme, "comfort"), road, bump_road)


def _point_or_failure(params: Params, scheme: str, min_power: float | None, road, bump_road) -> dict:
    """A front point, or ``{"failed": True, "min_power_w", "error"}`` when its design fails (a
    numerical failure of the solver or a design that misses its verification): one point's failure
    is reported with the front (``failed_points``), not fatal to it; the bounds' failures are."""
    from .errors import InfeasibleDesign, VerificationError
    try:
        return _point(params, scheme, min_power, road, bump_road)
    except (InfeasibleDesign, VerificationError) as exc:
        return {"failed": True, "min_power_w": min_power, "error": str(exc).splitlines()[0]}


_ROADS: dict = {}  # this process' roads of the front: (road fields, bump) -> (Road, Road)


def _roads_of(params: Params):
    """(design road, paper bump) of ``params``, built once per process (a worker reuses them for
    every task; a Road holds a closure and does not pickle, and building it is cheaper than
    shipping its arrays)."""
    from . import road as R
    rr = params.road
    key = (rr.iso_class, rr.speed_kmh, rr.duration, rr.seed, params.bump)
    if key not in _ROADS:
        _ROADS.clear()  # one front at a time
        _ROADS[key] = (R.iso8608(rr.iso_class, rr.speed_kmh, rr.duration, rr.seed), R.bump(params))
    return _ROADS[key]


def _passive(params: Params, road, bump_road) -> dict:
    from .energy import metrics
    from .simulate import controllers, simulate
    out = {}
    for name in ("passive", "passive-short"):
        up, lo, _ = controllers(params, name)
        m = metrics(simulate(params, road, up, lo, label=name), params)
        mb = metrics(simulate(params, bump_road, up, lo, label=name), params)
        out[name] = {"rms_body_acc_wk": m["rms_body_acc_wk"], "rms_body_acc": m["rms_body_acc"],
                     "avg_power_regen_w": m["avg_power_regen_w"],
                     "peak_stroke_ratio_bump": mb["peak_stroke_ratio"],
                     "constraints_ok_bump": mb["constraints_ok"], "voltage_saturation_fraction": 0.0}
    return out


def _paper(params: Params, scheme: str, road, bump_road) -> dict:
    from .designs import design_for
    return simulate_design(params, design_for(params, scheme, "paper"), road, bump_road)


def _bound(base: Params, scheme: str, energy_weight: float, min_power: float | None) -> dict:
    """A bound of the front: the design at ``energy_weight`` without a power demand. The
    best-comfort bound (weight 0) is also the front's first point when the configured energy weight
    is 0 and no demand lies above its power: then it is emitted and simulated here as that point."""
    from .synthesis import synthesize
    p = override(base, "design.comfort", energy_weight=energy_weight)
    d = synthesize(p, scheme, "comfort")
    power = d.extra["avg_power_regen_w_predicted"]
    out = {"power_w": power, "point": None}
    if (energy_weight == 0.0 and base.design.comfort.energy_weight == 0.0
            and (min_power is None or min_power <= power)):
        out["point"] = _point_of(base, d, *_roads_of(base))
    return out


def _point_of(p: Params, d, road, bump_road) -> dict:
    out = simulate_design(p, d, road, bump_road)
    cw = p.design.comfort
    out.update({
        "weights": {"stroke_weight": cw.stroke_weight, "force_weight": cw.force_weight,
                    "energy_weight": cw.energy_weight, "min_power_w": cw.min_power_w,
                    "fill_voltage_budget": cw.fill_voltage_budget},
        "rms_body_acc_wk_predicted": d.extra["rms_body_acc_wk_predicted"],
        "avg_power_regen_w_predicted": d.extra["avg_power_regen_w_predicted"],
        "rms_voltage_predicted_v": d.extra["rms_voltage_predicted_v"],
        "controller_order": d.extra["controller_order"],
        "controller": d.controller.as_lists(),
    })
    return out


def _task(kind: str, *args) -> tuple[object, float]:
    """One unit of a front, self-contained (parameters in, plain data out) so that it runs in this
    process or on any dask worker; returns (result, seconds of work on the worker)."""
    import time
    t0 = time.perf_counter()
    if kind == "bound":
        res = _bound(*args)
    elif kind == "point":
        prm, scheme, demand = args
        res = _point_or_failure(prm, scheme, demand, *_roads_of(prm))
    elif kind == "passive":
        res = _passive(args[0], *_roads_of(args[0]))
    elif kind == "paper":
        res = _paper(args[0], args[1], *_roads_of(args[0]))
    else:
        raise ValueError(kind)
    return res, time.perf_counter() - t0


REFERENCES = (("passive",), ("paper", "S1"), ("paper", "S2"), ("paper", "S3"))


def _levels(p_lo: float, p_hi: float, points: int, min_power: float | None) -> list[float | None]:
    """Power demands of the points (module docstring); None: the best-comfort design itself."""
    start = p_lo if min_power is None else max(p_lo, float(min_power))
    span = max(0.0, p_hi - start)
    levels = [start + TOP * span * j / max(1, points - 1) for j in range(points)]
    return [None if (j == 0 and start == p_lo) else lv for j, lv in enumerate(levels)]


def with_paper_level(demands: list[float | None], p_lo: float, p_paper: float) -> list[float | None]:
    """``demands`` (W; None: the best-comfort design at ``p_lo``) with the interior level nearest
    ``p_paper`` (W, S1 paper mode's simulated power) moved onto it, so that the front has a point at
    the paper scheme's power (just above it: the design's slack) and keeps its number of points and
    its ends. Unchanged when the front has fewer than 3 points or ``p_paper`` is outside its ends."""
    inner = range(1, len(demands) - 1)
    low = p_lo if demands[0] is None else demands[0]
    if len(inner) == 0 or not low < p_paper < demands[-1]:
        return demands
    j = min(inner, key=lambda k: abs(demands[k] - p_paper))
    return demands[:j] + [float(p_paper)] + demands[j + 1:]


class _InProcess:
    """The executor of ``workers=1``: every task in turn, in this process."""

    def run(self, jobs, tick):
        out = []
        for job in jobs:
            out.append(_task(*job))
            tick(job)
        return out


class _Dask:
    """The executor of a dask.distributed client: tasks at a priority, results in submission order.
    Bounds first (the points need them), then the points, the references fill idle workers."""

    def __init__(self, client):
        self.client = client
        self.pending: dict = {}

    def submit(self, jobs, priority: int):
        futs = [self.client.submit(_task, *job, pure=False, priority=priority) for job in jobs]
        for f, job in zip(futs, jobs):
            self.pending[f.key] = job
        return futs

    def gather(self, futs, tick):
        from dask.distributed import as_completed
        for f in as_completed(futs):
            f.result()  # raises the task's exception here
            tick(self.pending[f.key])
        return [f.result() for f in futs]


def sweep(params: Params, *, scheme: str = "S1", points: int = 8, min_power: float | None = None,
          workers: int = 1, scheduler: str | None = None, progress=None, timing: dict | None = None) -> dict:
    """The front on ``params.road`` (module docstring). Returns the ``pareto --json`` object:
    ``road``, ``points`` (sorted by recovered power), ``failed_points`` (demands whose design failed:
    ``min_power_w``, ``error``; left out of the front), ``passive``, ``paper``, ``bounds``, ``limit``
    (:func:`limit_entry`: what no controller can beat on this road).

    ``workers`` > 1 runs the two bounds, the points and the references as tasks on a LocalCluster of
    that many processes; ``scheduler`` (tcp://host:port) on an existing dask cluster instead. The
    result is the same whichever runs it (each task is a pure function of its parameters).
    ``timing``: a dict filled with wall times (s): ``start`` (cluster start-up), ``bounds``,
    ``points`` (from the points' submission to the last point), ``references`` (in process only),
    ``total``, and ``tasks``: {kind: [seconds of work per task]}.

    Raises
    ------
    ConfigError : ``--points`` outside [1, 200]; ``--min-power`` above what any design reaches
        (the road's power input ku q / 2 before any solve, then the most-power design's power).
    """
    import time
    from .synthesis.comfort import max_power_bound, road_intensity
    t_start = time.perf_counter()
    points = check_points(points)
    check_min_power(params, min_power)
    pin = max_power_bound(params)
    rr = params.road
    tm = timing if timing is not None else {}
    tm.update(start=0.0, tasks={})
    total = points + 2 + len(REFERENCES)
    done = [0]
    labels = {"bound": "bound", "point": "point", "passive": "passive references", "paper": "paper mode"}

    def tick(job):
        done[0] += 1
        what = labels[job[0]] + (f" {job[2]}" if job[0] == "paper" else "")
        if progress is not None:
            progress(done[0], total, what)

    base = override(params, "design.comfort", min_power_w=None)
    bounds = [("bound", base, scheme, 0.0, min_power), ("bound", base, scheme, MAX_POWER_WEIGHT, None)]
    refs = [(k, params, *a) for k, *a in REFERENCES]
    # S1 paper mode runs with the bounds: its simulated power is one more demand of the front, so
    # that the front has a point at (just above: the design's slack) the paper scheme's power
    bounds, refs = bounds + refs[1:2], refs[:1] + refs[2:]
    client = cluster = None
    try:
        if workers > 1 or scheduler is not None:
            from .campaign import cluster_client
            client, cluster = cluster_client(workers, scheduler)
            ex = _Dask(client)
            tm["start"] = time.perf_counter() - t_start
            t = time.perf_counter()
            fb = ex.submit(bounds, priority=2)
            fr = ex.submit(refs, priority=-1)
            rb = ex.gather(fb, tick)
        else:
            ex = _InProcess()
            t = time.perf_counter()
            rb = ex.run(bounds, tick)
        tm["bounds"] = time.perf_counter() - t
        (best, _), (most, _), s1_ref = rb
        rb = rb[:2]
        p_lo, p_hi = best["power_w"], most["power_w"]
        if min_power is not None and min_power > p_hi:
            raise ConfigError("--min-power", min_power, f"allowed <= {p_hi:.4g} W, the most a design with "
                              f"design.comfort.voltage_rms_max = {params.design.comfort.voltage_rms_max} V "
                              "recovers on this road")
        grid = _levels(p_lo, p_hi, points, min_power)
        demands = with_paper_level(grid, p_lo, s1_ref[0]["avg_power_regen_w"])
        # the point at S1's power uses the voltage its first design leaves unused (PAPER_LEVEL_FILL)
        fill = override(base, "design.comfort", fill_voltage_budget=PAPER_LEVEL_FILL)
        prms = [fill if dm != g else base for g, dm in zip(grid, demands)]
        reuse = demands[0] is None and best["point"] is not None
        jobs = [("point", p, scheme, dm) for p, dm in zip(prms, demands)][1 if reuse else 0:]
        t = time.perf_counter()
        if reuse:
            tick(("point",))
        if isinstance(ex, _Dask):
            rp = ex.gather(ex.submit(jobs, priority=0), tick)
            tm["points"] = time.perf_counter() - t
            rr_ = ex.gather(fr, tick)
        else:
            rp = ex.run(jobs, tick)
            tm["points"] = time.perf_counter() - t
            t = time.perf_counter()
            rr_ = ex.run(refs, tick)
            tm["references"] = time.perf_counter() - t
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    rr_ = rr_[:1] + [s1_ref] + rr_[1:]
    tm["total"] = time.perf_counter() - t_start
    for kind, res in (("bound", rb), ("point", rp), ("reference", rr_)):
        tm["tasks"][kind] = [sec for _, sec in res]
    results = ([best["point"]] if reuse else []) + [r for r, _ in rp if not r.get("failed")]
    failed = [r for r, _ in rp if r.get("failed")]
    if not results:
        from .errors import InfeasibleDesign
        raise InfeasibleDesign(f"every point of the front failed; the first: {failed[0]['error']}")
    results.sort(key=lambda r: (r["avg_power_regen_w_predicted"], r["rms_body_acc_wk_predicted"]))
    passive = rr_[0][0]
    paper = {s: res for (_, s), (res, _) in zip(REFERENCES[1:], rr_[1:])}
    front = {"road": {"kind": "iso8608", "iso_class": rr.iso_class, "speed_kmh": rr.speed_kmh,
                      "duration_s": rr.duration, "seed": rr.seed,
                      "intensity_m2_s": road_intensity(params), "power_input_w": pin},
             "scheme": scheme,
             "bounds": {"best_comfort_power_w_predicted": p_lo, "most_power_w_predicted": p_hi,
                        "voltage_rms_max_v": params.design.comfort.voltage_rms_max},
             "points": results, "failed_points": failed, "passive": passive, "paper": paper}
    from .limits import LimitError
    try:
        front["limit"] = limit_entry(params, front)
    except LimitError as exc:  # the bound is a reference, not the front: the verified points stay
        front["limit"], front["limit_error"] = None, str(exc)
    return front


LIMIT_CURVE_LEVELS = 8     # power levels of the limit curve in pareto.png (~25 ARE solutions each)
LIMIT_SATURATION = 0.05    # the saturation fraction whose Gaussian RMS voltage is the second budget


def _limit_summary(r: dict) -> dict:
    """The JSON-sized part of a :func:`codegen.limits.comfort_limit` result (no gain, finite)."""
    lq = r["lqr"] or {}
    return {"rms_body_acc_wk_bound": r["rms_body_acc_wk_bound"] if r["feasible"] else None,
            "feasible": r["feasible"], "min_power_w": r["min_power_w"],
            "voltage_rms_max_v": r["voltage_rms_max_v"], "multipliers": r["multipliers"],
            "lqr": {k: lq[k] for k in ("rms_body_acc_wk", "rms_voltage_v", "avg_power_regen_w", "rms_stroke_m")
                    if k in lq and math.isfinite(lq[k])}}


def limit_entry(params: Params, front: dict) -> dict:
    """The ``limit`` entry of the front (docs/design-notes.md#comfort-limit): lower bounds on W_k RMS
    over *all* causal controllers of the physical model (:mod:`codegen.limits`), for the best
    comfort and at S1's simulated power, at the front's RMS-voltage budget and at the RMS at which a
    Gaussian voltage saturates the supply :data:`LIMIT_SATURATION` of the time; and the curve at the
    front's budget over the front's simulated power range (:data:`LIMIT_CURVE_LEVELS` levels)."""
    from .limits import comfort_limit_curve, saturation_rms
    budget = front["bounds"]["voltage_rms_max_v"]
    u_gauss = saturation_rms(params.motor.supply_voltage, LIMIT_SATURATION)
    p_s1 = front["paper"]["S1"]["avg_power_regen_w"] if "S1" in front.get("paper", {}) else None
    pw = [p["avg_power_regen_w"] for p in front["points"]]
    pin = front["road"]["power_input_w"]
    lo, hi = (min(pw), min(max(pw), 0.999 * pin)) if pw else (0.0, 0.0)
    levels = [float(x) for x in np.linspace(lo, hi, LIMIT_CURVE_LEVELS)] if hi > lo else []
    extra = [p for p in (p_s1,) if p is not None and p < pin]
    at_budget = comfort_limit_curve(params, [None, *extra, *levels], voltage_rms_max=budget)
    at_gauss = comfort_limit_curve(params, [None, *extra], voltage_rms_max=u_gauss)
    curve = at_budget[1 + len(extra):]
    return {"model": "quarter car + motor electrics (L dI/dt = U - R I - phi v), full state known, "
                     "stationary white road velocity, full ISO 2631-1 W_k; bound over every causal controller",
            "passive_rms_body_acc_wk_model": at_budget[0]["passive_rms_body_acc_wk"],
            "supply_v": params.motor.supply_voltage, "voltage_budget_v": budget,
            "gaussian_saturation_fraction": LIMIT_SATURATION, "gaussian_rms_v": u_gauss,
            "best_comfort": {"at_budget": _limit_summary(at_budget[0]), "at_gaussian": _limit_summary(at_gauss[0])},
            "at_s1_power": ({"power_w": p_s1, "at_budget": _limit_summary(at_budget[1]),
                             "at_gaussian": _limit_summary(at_gauss[1])} if extra else None),
            "curve": {"voltage_rms_max_v": budget, "power_w": levels,
                      "rms_body_acc_wk_bound": [r["rms_body_acc_wk_bound"] if r["feasible"] else None
                                                for r in curve]}}


def _plot_limit(ax, front: dict) -> None:
    """The limit curve (dashed) on the front's axes, where the front has a ``limit`` entry."""
    lim = front.get("limit")
    if not lim or not lim["curve"]["power_w"]:
        return
    xy = [(x, y) for x, y in zip(lim["curve"]["power_w"], lim["curve"]["rms_body_acc_wk_bound"]) if y is not None]
    b = lim["curve"]["voltage_rms_max_v"]
    ax.plot([x for x, _ in xy], [y for _, y in xy], "--", color="0.45",
            label=f"limit (any controller, U_rms <= {b:g} V)" if b is not None else "limit (any controller)")


def _limit_sentence(front: dict) -> list[str]:
    """The report's sentence on the limit (docs/design-notes.md#comfort-limit), if the front has one."""
    lim = front.get("limit")
    if not lim:
        return []
    pas = lim["passive_rms_body_acc_wk_model"]
    fmt = lambda r: (f"{r['rms_body_acc_wk_bound']:.3f} m/s^2 ({100 * (r['rms_body_acc_wk_bound'] / pas - 1):+.1f} %)"
                     if r["rms_body_acc_wk_bound"] is not None else "unreachable")
    bb, bg = lim["best_comfort"]["at_budget"], lim["best_comfort"]["at_gaussian"]
    gauss = (f"{fmt(bg)} within {lim['gaussian_rms_v']:.1f} V, the RMS at which a linear controller's Gaussian "
             f"voltage saturates the {lim['supply_v']:g} V supply {100 * lim['gaussian_saturation_fraction']:g} % "
             "of the time")
    budget = (f"{fmt(bb)} W_k RMS with the RMS winding voltage within the front's {lim['voltage_budget_v']:g} V, "
              "nor below " if lim["voltage_budget_v"] is not None else "")
    text = (f"- Limit (docs/design-notes.md#comfort-limit): no controller, linear or not and knowing the full "
            f"state, gets below {budget}{gauss} (percentages against passive on the same model, {pas:.3f} m/s^2)")
    s1 = lim["at_s1_power"]
    if s1:
        wk1 = front["paper"]["S1"]["rms_body_acc_wk"]
        vs = lambda r, at: (f"{r['rms_body_acc_wk_bound']:.3f} m/s^2 at {at} "
                            f"({100 * (r['rms_body_acc_wk_bound'] / wk1 - 1):+.1f} %)"
                            if r["rms_body_acc_wk_bound"] is not None else f"unreachable at {at}")
        b = lim["voltage_budget_v"]
        at_b = f"{b:g} V" if b is not None else "no voltage budget"
        at_g = f"{lim['gaussian_rms_v']:.1f} V"
        text += (f"; at S1's {s1['power_w']:.1f} W the limits are {vs(s1['at_budget'], at_b)} and "
                 f"{vs(s1['at_gaussian'], at_g)} against S1's {wk1:.3f} m/s^2")
    return [text + "."]


def csv_text(front: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for i, p in enumerate(front["points"]):
        row = {**p, "index": i, "min_power_w": p["weights"]["min_power_w"],
               "energy_weight": p["weights"]["energy_weight"],
               "controller_order": p["controller_order"]["after"]}
        w.writerow(["" if row.get(c) is None else (f"{row[c]:.9g}" if isinstance(row[c], float) else row[c])
                    for c in CSV_COLUMNS])
    return buf.getvalue()


def figure_png(front: dict) -> bytes:
    """The front (W_k RMS against recovered power, simulated) with passive, passive-short, S1-S3."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.0, 4.6), dpi=110)
    pts = front["points"]
    ax.plot([p["avg_power_regen_w"] for p in pts], [p["rms_body_acc_wk"] for p in pts], "o-",
            color="tab:blue", label="comfort front (generated C, SIL)")
    ax.plot([p["avg_power_regen_w_predicted"] for p in pts], [p["rms_body_acc_wk_predicted"] for p in pts],
            "x:", color="tab:cyan", label="predicted (Lyapunov, continuous two-layer loop)")
    for name, mk in (("passive", "s"), ("passive-short", "D")):
        r = front["passive"][name]
        ax.plot([r["avg_power_regen_w"]], [r["rms_body_acc_wk"]], mk, color="0.3", label=name)
    for s, c in (("S1", "tab:orange"), ("S2", "tab:green"), ("S3", "tab:red")):
        r = front["paper"][s]
        ax.plot([r["avg_power_regen_w"]], [r["rms_body_acc_wk"]], "^", color=c, label=f"{s} paper mode")
    _plot_limit(ax, front)
    rd = front["road"]
    ax.set_xlabel("recovered power -u v - u^2 R / phi^2 (W)")
    ax.set_ylabel("W_k-weighted RMS body acceleration (m/s^2)")
    ax.set_title(f"Comfort vs energy: ISO 8608 class {rd['iso_class']}, {rd['speed_kmh']:g} km/h, "
                 f"{rd['duration_s']:g} s, seed {rd['seed']}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _finite(o):
    """``o`` with numpy values as Python ones and non-finite floats as None (strict JSON)."""
    if hasattr(o, "tolist") and not isinstance(o, (str, bytes)):
        o = o.tolist()
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def files(front: dict) -> dict[str, bytes]:
    """{name: bytes} of the output folder: pareto.json, pareto.csv, pareto.png."""
    clean = _finite(front)
    return {"pareto.json": (json.dumps(clean, indent=1, allow_nan=False) + "\n").encode(),
            "pareto.csv": csv_text(front).encode(), "pareto.png": figure_png(front)}


def summary(front: dict) -> dict:
    """Numbers the report and the acceptance need: best comfort vs passive, points vs S1 and passive."""
    pts = front["points"]
    pas = front["passive"]["passive"]["rms_body_acc_wk"]
    s1 = front["paper"]["S1"]
    best = min(pts, key=lambda p: p["rms_body_acc_wk"])
    def best_at(pw):
        c = [p for p in pts if p["avg_power_regen_w"] >= pw]
        return min(c, key=lambda p: p["rms_body_acc_wk"]) if c else None
    at_s1, at_0 = best_at(s1["avg_power_regen_w"]), best_at(0.0)
    rel = lambda a, b: (a / b - 1.0) if a is not None else None
    return {"passive_wk": pas, "best": best, "best_vs_passive": rel(best["rms_body_acc_wk"], pas),
            "s1": s1, "at_s1_power": at_s1,
            "at_s1_power_vs_s1": rel(at_s1["rms_body_acc_wk"], s1["rms_body_acc_wk"]) if at_s1 else None,
            "at_zero_power": at_0,
            "at_zero_power_vs_passive": rel(at_0["rms_body_acc_wk"], pas) if at_0 else None}


def wk_on_front(front: dict, power_w: float) -> float | None:
    """W_k RMS of the simulated front at a recovered power (W): linear interpolation between the
    points sorted by simulated power, over its lower envelope; None outside the front's range."""
    pts = sorted((p["avg_power_regen_w"], p["rms_body_acc_wk"]) for p in front["points"])
    if not pts or power_w < pts[0][0] or power_w > pts[-1][0]:
        return None
    env: list[tuple[float, float]] = []
    for pw, wk in reversed(pts):  # from the high-power end: keep points that improve comfort
        if not env or wk < env[-1][1]:
            env.append((pw, wk))
    env.reverse()
    xs, ys = [e[0] for e in env], [e[1] for e in env]
    if power_w <= xs[0]:
        return ys[0]
    return float(np.interp(power_w, xs, ys))


def markdown(front: dict, figure: str = "comfort_energy.png") -> str:
    """The report section "Comfort versus energy": sentences with numbers and the point table."""
    s = summary(front)
    pas, rd = s["passive_wk"], front["road"]
    L = ["## Comfort versus energy", "",
         f"`--mode comfort` designs (docs/design-notes.md#comfort-energy-design) on ISO 8608 class {rd['iso_class']} at "
         f"{rd['speed_kmh']:g} km/h, swept over recovered power (epsilon constraint) with the RMS winding "
         f"voltage at most {front['bounds']['voltage_rms_max_v']} V (design model's current loop); every point emitted "
         f"as float C and simulated in the two-layer loop (SIL) for {rd['duration_s']:g} s, seed {rd['seed']}. "
         f"W_k is ISO 2631-1; power is the recovered power with the physical sign.", ""]
    for name in ("S1", "S2", "S3"):
        r = front["paper"][name]
        wk, pw = r["rms_body_acc_wk"], r["avg_power_regen_w"]
        on = wk_on_front(front, pw)
        vs_front = (f"the front reaches {on:.3f} m/s^2 at that power ({100 * (on / wk - 1):+.1f} %)"
                    if on is not None else "outside the front's power range")
        L.append(f"- {name} (paper mode): W_k RMS {wk:.3f} m/s^2 at {pw:.2f} W, "
                 f"{100 * (wk / pas - 1):+.1f} % against passive ({pas:.3f} m/s^2); {vs_front}.")
    b = s["best"]
    L.append(f"- Best comfort on the front: {b['rms_body_acc_wk']:.3f} m/s^2 "
             f"({100 * s['best_vs_passive']:+.1f} % against passive) at {b['avg_power_regen_w']:.2f} W, voltage "
             f"saturated {100 * b['voltage_saturation_fraction']:.1f} % of the time, bump constraints "
             f"{'met' if b['constraints_ok_bump'] else 'violated'} (peak stroke ratio {b['peak_stroke_ratio_bump']:.3f}).")
    if s["at_zero_power"] is not None:
        z = s["at_zero_power"]
        L.append(f"- Best comfort at >= 0 W: {z['rms_body_acc_wk']:.3f} m/s^2 at {z['avg_power_regen_w']:.2f} W "
                 f"({100 * s['at_zero_power_vs_passive']:+.1f} % against passive).")
    if s["at_s1_power"] is not None:
        z = s["at_s1_power"]
        L.append(f"- Best comfort at >= S1's power ({s['s1']['avg_power_regen_w']:.2f} W): "
                 f"{z['rms_body_acc_wk']:.3f} m/s^2 at {z['avg_power_regen_w']:.2f} W "
                 f"({100 * s['at_s1_power_vs_s1']:+.1f} % against S1).")
    L.append("- Why not more: the supply (48 V, L = 0.3 H) limits the force at the 4-8 Hz band where W_k "
             "peaks; recovered power is the road's input ku q / 2 "
             f"({rd['power_input_w']:.1f} W) minus the damper's and the winding's losses, so recovering power "
             "means less suspension velocity, i.e. less isolation.")
    L += _limit_sentence(front)
    L += ["", "| point | demanded power (W) | W_k RMS (m/s^2) | predicted | recovered (W) | predicted (W) | "
              "voltage saturation | bump peak stroke | bump ok | order |", "|---|---|---|---|---|---|---|---|---|---|"]
    for i, p in enumerate(front["points"]):
        dm = p["weights"]["min_power_w"]
        L.append(f"| {i} | {'-' if dm is None else f'{dm:.2f}'} | {p['rms_body_acc_wk']:.4f} | "
                 f"{p['rms_body_acc_wk_predicted']:.4f} | {p['avg_power_regen_w']:.2f} | "
                 f"{p['avg_power_regen_w_predicted']:.2f} | {100 * p['voltage_saturation_fraction']:.1f} % | "
                 f"{p['peak_stroke_ratio_bump']:.3f} | {'yes' if p['constraints_ok_bump'] else 'no'} | "
                 f"{p['controller_order']['after']} |")
    L += ["", f"![{figure}]({figure})", ""]
    return "\n".join(L)
