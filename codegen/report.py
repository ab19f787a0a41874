"""The paper-reproduction report: simulations, figures and a metric table beside the paper's values.

:func:`build_report` runs the passive references (open circuit, short circuit), S1, S2, S3 in paper
mode and the rigorous designs at their guaranteed envelope on the paper's bump and on the configured
ISO 8608 road (default 60 s of class C at 30 km/h), plus the rigorous designs on the largest bump
they guarantee, and returns the files of the report (``report.md``, PNG figures, ``metrics.json``)
as bytes. :func:`write_report` writes them atomically into one directory.

Figures (matplotlib, Agg backend): time responses on the bump per quantity (body acceleration,
stroke ratio, tyre-load ratio, force, current) per scheme against the passive references, like
the paper's Figs 5-15; the first seconds of the random road; the road's displacement PSD against
ISO 8608; average powers per scheme beside the paper's; the power/comfort trade-off.
"""

from __future__ import annotations

import io
import json
import math
import sys
from dataclasses import dataclass

import numpy as np

from . import road as R
from .energy import METRIC_UNITS, metrics
from .errors import InfeasibleDesign
from .params import Params, override
from .progress import bar as progress_bar
from .simulate import controllers, simulate

PAPER_POWER_W = {"S1": 80.64, "S2": 10.07, "S3": 1.78}
PAPER_CONSTRAINTS = {"passive": False, "S1": True, "S2": True, "S3": False}
PAPER_SCHEMES = ("S1", "S2", "S3")
COMFORT_FRONT_POINTS = 6  # designs on the report's comfort-energy front (each ~5-10 s with its SIL runs)
COLORS = {"passive": "0.45", "passive-short": "tab:brown", "S1": "tab:blue", "S2": "tab:green",
          "S3": "tab:red", "S1 rigorous": "tab:purple", "S2 rigorous": "tab:olive",
          "S3 rigorous": "tab:pink"}
STYLES = {"passive": "--", "passive-short": ":"}


@dataclass
class Run:
    """Metrics of one run and the decimated series the figures need."""

    label: str
    scheme: str
    mode: str | None
    road: str
    metrics: dict
    series: dict


def _series(res, t_max: float | None, every: int) -> dict:
    sel = slice(None) if t_max is None else slice(0, int(round(t_max / res.h)) + 1)
    z4 = res.z4[sel][::every]
    return {"t": res.t[sel][::every], "body_acc": res.body_acc[sel][::every], "stroke_ratio": z4[:, 0],
            "tyre_load_ratio": z4[:, 1], "force": res.force[sel][::every],
            "current": res.current[sel][::every], "i_ref": res.i_ref[sel][::every],
            "regen": res.powers["regen"][sel][::every]}


def _cases(params: Params) -> list[tuple[str, str, str | None, bool]]:
    cases = [("passive", "passive", None, False), ("passive-short", "passive-short", None, False)]
    cases += [(s, s, "paper", False) for s in PAPER_SCHEMES]
    cases += [(f"{s} rigorous", s, "rigorous", True) for s in PAPER_SCHEMES]
    return cases


def _given(designs, params: Params) -> dict:
    """{(scheme, mode, envelope): Design} of the designs the user gave (``report --design``)."""
    from .errors import ConfigError
    cases = {(s, m, e) for _, s, m, e in _cases(params) if m is not None}
    out = {}
    for d in designs or ():
        key = (d.scheme, d.mode, d.envelope is not None)
        if key not in cases:
            raise ConfigError("--design", d.solver.get("design_file", d.scheme), "matches no report case "
                              "(S1-S3 paper, or rigorous designed at the envelope)")
        out[key] = d
    return out


def run_all(params: Params, stream=None, designs=None) -> dict:
    """All simulations of the report. Returns {"bump": [Run], "road": [Run], "envelope": [Run],
    "designs": {label: Design}, "skipped": {label: reason}, "road_obj": Road}.

    ``designs``: Designs (e.g. :func:`codegen.designs.load_design`'s) replacing the default design
    of the case with their scheme, mode and envelope."""
    stream = stream or sys.stderr
    bump_road = R.bump(params)
    rr = params.road
    rand_road = R.iso8608(rr.iso_class, rr.speed_kmh, rr.duration, rr.seed)
    out: dict = {"bump": [], "road": [], "envelope": [], "designs": {}, "skipped": {}, "road_obj": rand_road}
    given = _given(designs, params)
    for label, scheme, mode, env in _cases(params):
        try:
            up, lo, design = controllers(params, scheme, mode or "paper", design_envelope=env,
                                         design=given.get((scheme, mode, env)))
        except InfeasibleDesign as err:
            out["skipped"][label] = str(err)
            continue
        out["designs"][label] = design
        for key, road, t_max, every in (("bump", bump_road, None, 5), ("road", rand_road, 10.0, 10)):
            res = simulate(params, road, up, lo, label=label, progress=progress_bar(f"{label} {road.name}", stream))
            out[key].append(Run(label, scheme, mode, road.name, metrics(res, params), _series(res, t_max, every)))
        if env and design.envelope is not None:
            # the largest bump the rigorous design guarantees (same length and speed)
            height = design.params.bump.height * math.sqrt(design.rho / params.rho_bump)
            p_env = override(params, "bump", height=height)
            res = simulate(p_env, R.bump(p_env), up, lo, label=label)
            m = metrics(res, params)
            m["bump_height_m"] = height
            out["envelope"].append(Run(label, scheme, mode, f"bump {height * 100:.2f} cm", m, {}))
    return out


# ---- figures ------------------------------------------------------------------------------------

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": 10, "axes.grid": True, "grid.alpha": 0.3, "figure.dpi": 110,
                         "legend.fontsize": 8})
    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight", metadata={"Software": None})
    _plt().close(fig)
    return buf.getvalue()


QUANTITIES = {
    "body_acc": ("body acceleration $\\ddot x_s$ (m/s$^2$)", None),
    "stroke_ratio": ("stroke ratio $(x_s-x_u)/h_{max}$ (-)", 1.0),
    "tyre_load_ratio": ("tyre-load ratio $k_u(x_u-x_g)/F_{static}$ (-)", 1.0),
    "force": ("actuator force $u=\\varphi I$ (N)", "umax"),
    "current": ("motor current $I$ (A)", "imax"),
}


def fig_time(runs: list[Run], quantity: str, params: Params, title: str) -> bytes:
    """2 x 2 panels (S1, S2, S3, S1 rigorous), each scheme vs the passive references."""
    plt = _plt()
    by = {r.label: r for r in runs}
    panels = [lab for lab in ("S1", "S2", "S3", "S1 rigorous") if lab in by]
    ylabel, limit = QUANTITIES[quantity]
    if limit == "umax":
        limit = params.limits.umax
    elif limit == "imax":
        limit = params.i_max
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True, sharey=True)
    for ax, lab in zip(axes.flat, panels):
        for ref in ("passive", "passive-short"):
            if ref in by and not (quantity in ("force", "current") and ref == "passive"):
                s = by[ref].series
                ax.plot(s["t"], s[quantity], STYLES[ref], color=COLORS[ref], lw=1.1, label=ref)
        s = by[lab].series
        ax.plot(s["t"], s[quantity], color=COLORS[lab], lw=1.3, label=lab)
        if quantity == "current":
            ax.plot(s["t"], s["i_ref"], color="k", lw=0.7, alpha=0.6, label=f"{lab} $I_{{ref}}$")
        if limit is not None:
            for sgn in (1, -1):
                ax.axhline(sgn * limit, color="crimson", lw=0.9, ls="-.",
                           label="limit" if sgn == 1 else None)
        ax.set_title(lab)
        ax.legend(loc="upper right")
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("time t (s)")
    for ax in axes[:, 0]:
        ax.set_ylabel(ylabel)
    fig.suptitle(title)
    return _png(fig)


def fig_road_time(runs: list[Run], params: Params, title: str) -> bytes:
    plt = _plt()
    by = {r.label: r for r in runs}
    labels = [lab for lab in ("passive", "S1", "S2", "S3") if lab in by]
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    for ax, q in zip(axes, ("body_acc", "stroke_ratio", "tyre_load_ratio", "force")):
        for lab in labels:
            s = by[lab].series
            sel = s["t"] <= 5.0
            ax.plot(s["t"][sel], s[q][sel], STYLES.get(lab, "-"), color=COLORS[lab], lw=1.0, label=lab)
        ax.set_ylabel(QUANTITIES[q][0])
        ax.legend(loc="upper right", ncol=4)
    axes[-1].set_xlabel("time t (s)")
    fig.suptitle(title)
    return _png(fig)


def fig_road_psd(road: R.Road, params: Params) -> bytes:
    import scipy.signal as sig
    plt = _plt()
    V = road.speed
    fs = 400.0
    t = np.arange(int(road.duration * fs) + 1) / fs
    xg = np.concatenate([[0.0], np.cumsum(road.velocity_avg(t) / fs)])
    f, G = sig.welch(xg, fs=fs, nperseg=min(len(xg), 2**12))
    n, Gn = f[1:] / V, G[1:] * V
    fig, ax = plt.subplots(figsize=(9, 6))
    nn = np.logspace(np.log10(R.ISO_N_MIN), np.log10(R.ISO_N_MAX), 100)
    for k, c in enumerate(R.ISO_CLASSES):
        ax.loglog(nn, R.iso_psd(nn, c), color="0.75", lw=0.8)
        ax.text(R.ISO_N_MAX * 1.05, R.iso_psd(R.ISO_N_MAX, c), c, va="center", fontsize=8, color="0.4")
    cls = road.info.get("class", "C")
    sel = (n >= 0.005) & (n <= 10)
    ax.loglog(n[sel], Gn[sel], color="tab:blue", lw=1.0, label=f"generated road (Welch), seed {road.info.get('seed')}")
    ax.loglog(nn, R.iso_psd(nn, cls), color="crimson", lw=2, label=f"ISO 8608 class {cls}: "
              f"$G_d(n_0)$ = {R.iso_gd0(cls) * 1e6:g}e-6 m$^3$")
    ax.loglog(nn, R.iso_psd(nn, cls) / 100, color="crimson", lw=1, ls="--",
              label="with the paper's printed $G_0$ = 2.56e-6 m$^3$ (docs/design-notes.md#road-roughness)")
    ax.set_xlabel("spatial frequency n (cycles/m)")
    ax.set_ylabel("displacement PSD $G_d(n)$ (m$^3$)")
    ax.set_title(f"Road displacement PSD: {road.duration:g} s at {road.info.get('speed_kmh'):g} km/h")
    ax.legend(loc="lower left")
    return _png(fig)


def fig_powers(runs: list[Run]) -> bytes:
    plt = _plt()
    labels = [r.label for r in runs]
    x = np.arange(len(labels))
    keys = [("avg_power_regen_w", "recovered, physical sign (docs/design-notes.md#recovered-power-sign)"),
            ("avg_power_eq25_w", "eq. (25) as printed"),
            ("avg_power_copper_w", "copper loss")]
    fig, ax = plt.subplots(figsize=(11, 5.5))
    wdt = 0.2
    for i, (k, name) in enumerate(keys):
        ax.bar(x + (i - 1.5) * wdt, [r.metrics[k] for r in runs], wdt, label=name)
    ax.bar(x + 1.5 * wdt, [PAPER_POWER_W.get(lab, np.nan) for lab in labels], wdt, color="k",
           label="paper (class C, 60 s, 30 km/h)")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xticks(x, labels, rotation=15)
    ax.set_ylabel("average power over the run (W)")
    ax.set_title("Average powers on the random road")
    ax.legend(loc="upper right")
    return _png(fig)


def fig_tradeoff(runs: list[Run]) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.5, 6))
    for r in runs:
        m = r.metrics
        c = COLORS.get(r.label, "k")
        ax.plot(m["avg_power_regen_w"], m["rms_body_acc_wk"], "o", color=c, ms=8, label=f"{r.label}")
        ax.plot(m["avg_power_eq25_w"], m["rms_body_acc_wk"], "o", mfc="none", color=c, ms=8)
        ax.annotate(r.label, (m["avg_power_regen_w"], m["rms_body_acc_wk"]), textcoords="offset points",
                    xytext=(6, 4), fontsize=8)
    ax.plot([], [], "o", color="k", label="filled: recovered power, physical sign")
    ax.plot([], [], "o", mfc="none", color="k", label="hollow: eq. (25) as printed")
    ax.set_xlabel("average recovered power (W)")
    ax.set_ylabel("ISO 2631-1 $W_k$-weighted RMS body acceleration (m/s$^2$)")
    ax.set_title("Comfort / power trade-off on the random road\n(lower: better comfort; right: more power recovered)")
    ax.legend(loc="best")
    return _png(fig)


# ---- markdown -----------------------------------------------------------------------------------

TABLE_KEYS = ("peak_body_acc", "rms_body_acc", "rms_body_acc_wk", "peak_stroke_ratio", "peak_tyre_load_ratio",
              "peak_force_ratio", "time_beyond_stroke_s", "time_beyond_tyre_load_s", "time_beyond_force_s",
              "constraints_ok", "peak_current_a", "rms_current_error_a", "voltage_saturation_fraction",
              "avg_power_mech_in_w", "avg_power_copper_w", "avg_power_terminal_w", "avg_power_regen_w",
              "avg_power_eq25_w", "energy_terminal_j", "energy_balance_rel_error")


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.4g}"
    return str(v)


def _metric_table(runs: list[Run]) -> list[str]:
    lines = ["| metric | unit | " + " | ".join(r.label for r in runs) + " |",
             "|---|---|" + "---|" * len(runs)]
    for k in TABLE_KEYS:
        lines.append(f"| {k} | {METRIC_UNITS.get(k, '')} | " + " | ".join(_fmt(r.metrics.get(k)) for r in runs) + " |")
    return lines


def markdown(params: Params, res: dict, figures: list[str]) -> str:
    bump_runs, road_runs = res["bump"], res["road"]
    bb = {r.label: r.metrics for r in bump_runs}
    rb = {r.label: r.metrics for r in road_runs}
    road = res["road_obj"]
    rr = params.road
    b = params.bump
    L: list[str] = []
    L += ["# Two-layer regenerative suspension: reproduction of Yu et al. (2020)", "",
          f"Parameters sha256 `{params.digest()[:16]}`. Bump: Am = {b.height:g} m, L = {b.length:g} m, "
          f"{b.speed_kmh:g} km/h (3 s simulated). Random road: ISO 8608 class {rr.iso_class} "
          f"(Gd(n0) = {R.iso_gd0(rr.iso_class) * 1e6:g}e-6 m^3), {rr.speed_kmh:g} km/h, {rr.duration:g} s, "
          f"seed {rr.seed}. Upper loop sampled at {params.sampling.rate_upper:g} Hz "
          f"({params.sampling.method}), lower current loop at {params.sampling.rate_lower:g} Hz with "
          f"{params.motor.supply_voltage:g} V supply saturation and {params.current_loop.anti_windup} "
          "anti-windup; plant integrated by exact discretization (codegen.simulate).", ""]
    L += ["## Paper versus this reproduction", "",
          "| scheme | paper: avg power (W) | ours: recovered, physical sign (W) | ours: eq. (25) as printed (W) "
          "| ours: terminal -U I (W) | paper: constraints on bump | ours: constraints on bump | ours: peak stroke / tyre / force |",
          "|---|---|---|---|---|---|---|---|"]
    for lab in ("passive", "passive-short", "S1", "S2", "S3", "S1 rigorous", "S2 rigorous", "S3 rigorous"):
        if lab not in rb:
            L.append(f"| {lab} | {PAPER_POWER_W.get(lab, '-')} | not designed: {res['skipped'].get(lab, '')} |||||")
            continue
        m, mb = rb[lab], bb[lab]
        paper_c = PAPER_CONSTRAINTS.get(lab)
        L.append(f"| {lab} | {PAPER_POWER_W.get(lab, '-')} | {m['avg_power_regen_w'] + 0.0:.2f} | "
                 f"{m['avg_power_eq25_w'] + 0.0:.2f} | {m['avg_power_terminal_w'] + 0.0:.2f} | "
                 f"{'-' if paper_c is None else ('satisfied' if paper_c else 'violated')} | "
                 f"{'satisfied' if mb['constraints_ok'] else 'violated'} | "
                 f"{mb['peak_stroke_ratio']:.3f} / {mb['peak_tyre_load_ratio']:.3f} / {mb['peak_force_ratio']:.3f} |")
    L += ["", "Why the numbers differ:", "",
          "- **Mode.** S1-S3 here are `paper` mode (docs/design-notes.md#gamma-placement): gamma^2 on the w block of the bounded-real LMI "
          "and the lumped peak LMI with corner I. The LMIs exactly as printed are infeasible for the paper's "
          "parameters, so the printed problem cannot have produced the paper's controllers; paper mode "
          "reproduces the behaviour but is a heuristic that guarantees nothing for the bump. Our controllers "
          "are therefore not the paper's, and the power figures cannot be expected to match digit for digit.",
          "- **Road roughness G0 (docs/design-notes.md#road-roughness).** The paper prints G0 = 2.56e-6 m^3; ISO 8608 class C is "
          "256e-6 m^3, which we use. With the printed value every power would be 100 times smaller (the "
          "loop is linear up to saturation: power scales with G0). The road's PSD against ISO 8608 is in "
          "`road_psd.png`.",
          "- **Sign of eq. (25) (docs/design-notes.md#recovered-power-sign).** With +u on the sprung mass and v = dxs - dxu, u v is the power the "
          "actuator delivers to the car; the recovered power is -u v - u^2 R / phi^2. Eq. (25) as printed, "
          "u v - u^2 R / phi^2, turns a consuming controller into an apparent generator and vice versa. Both "
          "columns are shown; the terminal power -U I (which also contains the magnetic-energy change) "
          "agrees with the physical one. Note that a *positive* eq. (25) value means u v > u^2 R / phi^2 >= 0, "
          "i.e. the actuator delivered net mechanical power to the car: physically such a run *consumed* at "
          "least twice the copper loss. If the paper's 80.64 / 10.07 / 1.78 W were computed with eq. (25) as "
          "printed, they describe consumption, not recovery.",
          "- **Real lower loop and sampling.** The paper idealises the current loop; here it runs at "
          f"{params.sampling.rate_lower:g} Hz with the {params.motor.supply_voltage:g} V supply limit "
          "(docs/design-notes.md#supply-saturation: back-EMF and L make saturation routine; see `voltage_saturation_fraction`) and the "
          f"upper controller is sampled at {params.sampling.rate_upper:g} Hz (docs/design-notes.md#controller-poles-sampling). On the random road "
          "the supply limit is active for "
          + ", ".join(f"{lab} {100 * rb[lab]['voltage_saturation_fraction']:.0f} %"
                      for lab in ("S1", "S2", "S3", "S1 rigorous") if lab in rb)
          + " of the time: while it is, the force differs from the upper controller's command (see "
          "`rms_current_error_a`), so the linear H-infinity and peak guarantees, and the powers, describe "
          "the saturated loop only approximately; the powers above are those of the saturated loop as "
          "simulated.",
          "- **Rigorous designs** guarantee |z4| <= 1 only for road energies up to rho_max (docs/design-notes.md#energy-to-peak-guarantee); at the "
          "paper's bump energy the rigorous problem is infeasible. They are designed at "
          f"{params.design.envelope_margin:g} x rho_max and are checked below on the largest bump they guarantee.",
          ""]
    L += _supply_lines(params, res)
    if res["envelope"]:
        L += ["### Rigorous designs on the bump they guarantee", "",
              "| design | bump height (cm) | rho (m^2/s) | peak stroke | peak tyre load | peak force | constraints |",
              "|---|---|---|---|---|---|---|"]
        for r in res["envelope"]:
            d = res["designs"][r.label]
            m = r.metrics
            L.append(f"| {r.label} | {m['bump_height_m'] * 100:.2f} | {d.rho:.4g} | {m['peak_stroke_ratio']:.3f} | "
                     f"{m['peak_tyre_load_ratio']:.3f} | {m['peak_force_ratio']:.3f} | "
                     f"{'satisfied' if m['constraints_ok'] else 'violated'} |")
        L.append("")
    claims = []
    if "passive" in bb:
        claims.append(f"- Passive (open circuit) hits the bump stop: peak stroke ratio "
                      f"{bb['passive']['peak_stroke_ratio']:.3f}, {bb['passive']['time_beyond_stroke_s'] * 1e3:.1f} ms "
                      f"beyond the limit (paper: hits the stop) -- "
                      f"{'reproduced' if not bb['passive']['constraints_ok'] else 'NOT reproduced'}.")
    for s in PAPER_SCHEMES:
        if s in bb:
            ok = bb[s]["constraints_ok"]
            claims.append(f"- {s}: constraints {'satisfied' if ok else 'violated'} on the bump "
                          f"(paper: {'satisfied' if PAPER_CONSTRAINTS[s] else 'violated'}) -- "
                          f"{'agrees' if ok == PAPER_CONSTRAINTS[s] else 'differs'}.")
            if ok != PAPER_CONSTRAINTS[s]:
                d = res["designs"].get(s)
                gam = f"gamma = {d.gamma:.4g}, " if d is not None else ""
                claims.append(
                    f"  Why: paper mode bounds only the generalized-H2 norm of w -> z4 by gamma "
                    f"({gam}docs/design-notes.md#gamma-placement), which says nothing about this bump, so whether a paper-mode design "
                    f"meets the constraints depends on which point of the LMI solution set the solver "
                    f"returns; ours keeps peak stroke at {bb[s]['peak_stroke_ratio']:.3f}, force at "
                    f"{bb[s]['peak_force_ratio']:.3f}. The paper's S3 controller is not recoverable from "
                    "the paper (its printed LMIs are infeasible), so its violation cannot be reproduced "
                    "other than by choosing a worse controller; the `rigorous` designs are the ones whose "
                    "constraint behaviour is a guarantee rather than an outcome.")
    peaks = {s: bb[s]["peak_body_acc"] for s in PAPER_SCHEMES if s in bb}
    if peaks:
        best = min(peaks, key=peaks.get)
        claims.append(f"- Lowest body-acceleration peak on the bump among S1-S3: {best} "
                      f"({peaks[best]:.3f} m/s^2; paper: S1).")
    L += ["### The paper's qualitative claims", ""] + claims + [""]
    L += ["## All metrics: bump", ""] + _metric_table(bump_runs) + [""]
    L += [f"## All metrics: ISO 8608 class {rr.iso_class}, {rr.speed_kmh:g} km/h, {road.duration:g} s", ""]
    L += _metric_table(road_runs) + [""]
    L += ["Metric definitions: codegen/energy.py. Peaks and RMS over the plant samples; W_k per ISO 2631-1; "
          "time beyond a limit with crossings interpolated; tracking error and saturation at the lower-loop "
          "samples; energies by exact quadrature, balance residual = |W_mech - E_terminal - E_copper - dE_mag| "
          "/ W_mech.", ""]
    if res["skipped"]:
        L += ["## Designs not available", ""] + [f"- {k}: {v}" for k, v in res["skipped"].items()] + [""]
    L += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    return "\n".join(L)


def _supply_runs(params: Params, res: dict, stream=None) -> list[dict]:
    """Supply-aware report (``design.supply.enabled``): per S1-S3 design, the predicted voltage
    (closed-loop covariance, ideal current loop, Gaussian) on the supply road (``design.supply``'s
    design road) and on the report's road, and the measured saturation on both (the supply road
    simulated here, same duration and seed as the report road). metrics.json's ``supply`` rows:
    ``supply_road`` and ``report_road``, each with its class, speed and figures."""
    from .synthesis.supply import voltage_statistics
    s, rr = params.design.supply, params.road
    supply_road = R.iso8608(s.iso_class, s.speed_kmh, rr.duration, rr.seed)
    rb = {r.label: r.metrics for r in res["road"]}
    bb = {r.label: r.metrics for r in res["bump"]}
    out = []
    for lab, d in res["designs"].items():
        if d is None or lab not in rb:
            continue
        up, lo, _ = controllers(params, d.scheme, d.mode, design_envelope=d.envelope is not None, design=d)
        m = metrics(simulate(params, supply_road, up, lo, label=lab,
                             progress=progress_bar(f"{lab} {supply_road.name}", stream)), params)
        pd = voltage_statistics(params, d.plant, d.controller)
        pr = voltage_statistics(params, d.plant, d.controller, rr.iso_class, rr.speed_kmh)
        # one dict per road, the same keys in each (docs/design-notes.md#json-roads): the prediction
        # (ideal current loop, Gaussian) beside the measurement, with simulate --json's names
        road = lambda st, mm: {**st.as_dict(), "voltage_saturation_fraction": mm["voltage_saturation_fraction"],
                               "rms_body_acc_wk": mm["rms_body_acc_wk"]}
        out.append({"label": lab, "controller_order": int(d.controller.A.shape[0]),
                    "hinf_norm": float(d.verification.hinf_norm),
                    "bump_constraints_ok": bool(bb[lab]["constraints_ok"]),
                    "supply_road": road(pd, m), "report_road": road(pr, rb[lab])})
    return out


def _supply_lines(params: Params, res: dict) -> list[str]:
    rows = res.get("supply")
    if not rows:
        return []
    s, rr = params.design.supply, params.road
    rb = {r.label: r.metrics for r in res["road"]}
    L = ["### Supply-aware designs: voltage saturation predicted and measured", "",
         f"Every design here was made with the supply voltage as a constraint (docs/design-notes.md#supply-aware-design): "
         f"RMS winding voltage <= (1 - {s.voltage_margin:g}) x {params.motor.supply_voltage:g} V / k on class "
         f"{s.iso_class} at {s.speed_kmh:g} km/h, k for {100 * s.target_saturation:g} % (Gaussian), force RMS for "
         f"{100 * s.force_saturation:g} % beyond umax. Predicted: exact closed-loop covariance, ideal current "
         "loop, Gaussian; measured: the two-layer simulation (sampled upper controller, saturating current loop).", "",
         f"| design | order | predicted, class {s.iso_class} {s.speed_kmh:g} km/h | measured, class {s.iso_class} "
         f"{s.speed_kmh:g} km/h | predicted, class {rr.iso_class} {rr.speed_kmh:g} km/h | measured, class "
         f"{rr.iso_class} {rr.speed_kmh:g} km/h | W_k RMS body acc. (m/s^2), {rr.iso_class} / {s.iso_class} | "
         "bump constraints |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        sr, rp = r["supply_road"], r["report_road"]
        L.append(f"| {r['label']} | {r['controller_order']} | {100 * sr['voltage_saturation_fraction_predicted']:.1f} % | "
                 f"{100 * sr['voltage_saturation_fraction']:.1f} % | {100 * rp['voltage_saturation_fraction_predicted']:.2f} % | "
                 f"{100 * rp['voltage_saturation_fraction']:.2f} % | {rp['rms_body_acc_wk']:.3f} / "
                 f"{sr['rms_body_acc_wk']:.3f} | "
                 f"{'satisfied' if r['bump_constraints_ok'] else 'violated'} |")
    if "passive" in rb:
        worse = [r["label"] for r in rows if r["report_road"]["rms_body_acc_wk"] > rb["passive"]["rms_body_acc_wk"]]
        L += ["", f"Passive (open circuit) W_k RMS body acceleration on class {rr.iso_class}: "
                  f"{rb['passive']['rms_body_acc_wk']:.3f} m/s^2; "
              + (f"worse than passive with the constraint: {', '.join(worse)}." if worse
                 else "every supply-aware design is at least as comfortable as passive.")
              + " The constraint costs comfort against the unconstrained designs (H-infinity norm about "
                "twice theirs: docs/design-notes.md#supply-aware-design)."]
    return L + [""]


def build_report(params: Params, stream=None, designs=None, *, workers: int = 1,
                 scheduler: str | None = None) -> dict[str, bytes]:
    """Run everything and return {relative path: bytes} of the report. ``workers`` / ``scheduler``:
    where the comfort-energy front's tasks run (:func:`codegen.pareto.sweep`; the same bytes either way)."""
    res = run_all(params, stream, designs)
    if params.design.supply.enabled:
        res["supply"] = _supply_runs(params, res, stream)
    files: dict[str, bytes] = {}
    title_b = (f"Bump Am = {params.bump.height:g} m, L = {params.bump.length:g} m at {params.bump.speed_kmh:g} km/h")
    for q in QUANTITIES:
        files[f"bump_{q}.png"] = fig_time(res["bump"], q, params, f"{title_b}: {QUANTITIES[q][0]}")
    rr = params.road
    files["road_time.png"] = fig_road_time(res["road"], params, f"ISO 8608 class {rr.iso_class} at "
                                           f"{rr.speed_kmh:g} km/h: first 5 s")
    files["road_psd.png"] = fig_road_psd(res["road_obj"], params)
    files["powers.png"] = fig_powers(res["road"])
    files["tradeoff.png"] = fig_tradeoff(res["road"])
    # comfort versus energy: a short front of comfort-mode designs (SIL), codegen.pareto
    from . import pareto
    front = pareto.sweep(params, points=COMFORT_FRONT_POINTS, workers=workers, scheduler=scheduler)
    files["comfort_energy.png"] = pareto.figure_png(front)
    figs = sorted(files)
    files["report.md"] = (markdown(params, res, figs) + "\n" + pareto.markdown(front)).encode()
    dump = {key: [{"label": r.label, "mode": r.mode, "road": r.road, **r.metrics} for r in res[key]]
            for key in ("bump", "road", "envelope")}
    dump["skipped"] = res["skipped"]
    if res.get("supply"):
        dump["supply"] = res["supply"]
    dump["paper_power_w"] = PAPER_POWER_W
    dump["comfort_front"] = pareto._finite(front)
    files["metrics.json"] = (json.dumps(dump, indent=2, default=float) + "\n").encode()
    return files


def write_report(params: Params, out_dir: str, stream=None, designs=None, *, workers: int = 1,
                 scheduler: str | None = None) -> dict[str, bytes]:
    """Build the report and replace ``out_dir`` with it atomically (``designs``: see :func:`run_all`;
    ``workers`` / ``scheduler``: see :func:`build_report`)."""
    from .fsutil import atomic_write_tree, check_output_dir
    check_output_dir(out_dir, "--out", "report.md")  # before the minutes of simulation
    _given(designs, params)                           # refuse a design no case uses, before that too
    files = build_report(params, stream, designs, workers=workers, scheduler=scheduler)
    atomic_write_tree(out_dir, files, marker="report.md")
    return files
