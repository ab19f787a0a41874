"""Processor-in-the-loop harness: a fixed input sequence, the test program's configuration and data.

The sequence (:func:`reference_sequence`) is the controller input of the float closed loop
(:func:`codegen.simulate.simulate` with the reference controllers) over the bump and then the
class-C road: stroke and body velocity at the upper instants, the measured current at the lower
instants. For the fixed-point builds the SI values are quantized with the plan's formats and an
extreme section follows (random full-scale integers, and the word limits themselves) that drives
every saturation path. ``pil.c`` runs the generated controller over it and prints every output.
"""

from __future__ import annotations

import numpy as np

from .specs import data_text


def reference_sequence(dd, *, bump_s: float = 1.0, road_s: float = 1.0, seed: int = 0) -> dict:
    """Inputs of the upper and lower controllers along the float closed loop (SI).

    Returns {"y": (n, 2) [stroke m, body velocity m/s], "i_meas": (n * ratio,) A, "ratio": int}.
    """
    from .. import road as roads
    from ..discretize import DiscreteStateSpace
    from ..simulate import DiscreteLower, DiscreteUpper, simulate
    params = dd.design.params
    dss = DiscreteStateSpace(np.asarray(dd.Ad), np.asarray(dd.Bd), np.asarray(dd.Cd),
                             np.asarray(dd.Dd), float(dd.ts_upper))
    ratio = int(round(dd.ts_upper / dd.ts_lower))
    ys, im = [], []
    for rd, dur in ((roads.bump(params, duration=max(bump_s, 0.61)), bump_s),
                    (roads.iso8608(params.road.iso_class, params.road.speed_kmh, road_s, seed), road_s)):
        r = simulate(params, rd, DiscreteUpper(dss, params), DiscreteLower(dd.current_loop), duration=dur)
        n_up = len(r.lower_i_meas) // ratio
        ys.append(r.states[: n_up * ratio * r.substeps: ratio * r.substeps, :2])
        im.append(r.lower_i_meas[: n_up * ratio])
    return {"y": np.vstack(ys), "i_meas": np.concatenate(im), "ratio": ratio}


def fixed_inputs(plan, seq: dict, *, n_extreme: int = 200, seed: int = 1) -> dict:
    """Quantized sequence plus an extreme section (integers anywhere in the word, and its limits)."""
    from ..fixedpoint import quantize
    W = plan.word
    lo, hi = plan.wmin, plan.wmax
    fs, fv, fi = (plan.signals[k].frac for k in ("stroke", "body_velocity", "i_meas"))
    # the extreme section: half anywhere in the word (mostly implausible: status RANGE), half
    # within the plausibility limits (saturation of i_ref, U, sigma and, with simulated ranges,
    # of the states)
    stroke = [quantize(float(v), fs, W) for v in seq["y"][:, 0]]
    bv = [quantize(float(v), fv, W) for v in seq["y"][:, 1]]
    imeas = [quantize(float(v), fi, W) for v in seq["i_meas"]]
    rng = np.random.default_rng(seed)
    ratio = seq["ratio"]
    ext = rng.integers(lo, hi + 1, size=(n_extreme, 2 + ratio), dtype=np.int64)
    ext[: n_extreme // 4, :] = np.where(rng.random((n_extreme // 4, 2 + ratio)) < 0.5, lo, hi)
    lims = np.array([plan.stroke_lim_q, plan.body_velocity_lim_q] + [plan.i_meas_lim_q] * ratio)
    half = n_extreme // 2
    ext[half:, :] = np.round(rng.uniform(-1.0, 1.0, size=(n_extreme - half, 2 + ratio)) * lims).astype(np.int64)
    ext[half::7, :] = np.where(rng.random(ext[half::7].shape) < 0.5, -lims, lims)
    stroke += [int(v) for v in ext[:, 0]]
    bv += [int(v) for v in ext[:, 1]]
    imeas += [int(v) for v in ext[:, 2:].reshape(-1)]
    return {"stroke": stroke, "body_velocity": bv, "i_meas": imeas, "ratio": ratio}


def _array(name: str, ctype: str, values, per_line: int = 12) -> str:
    rows = []
    vals = list(values)
    for k in range(0, len(vals), per_line):
        rows.append("    " + ", ".join(vals[k:k + per_line]) + ",")
    return f"static const {ctype} {name}[{len(vals)}] = {{\n" + "\n".join(rows) + "\n};\n"


def _int_lit(v: int, bits: int) -> str:
    # the most negative value has no literal of its own in C
    return f"({v + 1} - 1)" if v == -(1 << (bits - 1)) else str(v)


def pil_data_h(inputs: dict, ctype: str, *, floats: bool = False, bits: int = 32) -> str:
    n = len(inputs["stroke"])
    if floats:  # 9 significant digits round-trip a float exactly
        fmt = lambda seq: [f"{float(np.float32(v)):.8e}f" for v in seq]  # noqa: E731
    else:
        fmt = lambda seq: [_int_lit(int(v), bits) for v in seq]  # noqa: E731
    return ("/* pil_data.h -- fixed PIL input sequence (bump, class-C road, extreme section). Generated. */\n"
            "#ifndef PIL_DATA_H\n#define PIL_DATA_H\n"
            f"#define PIL_N_UPPER {n}u\n#define PIL_RATIO {inputs['ratio']}u\n"
            + _array("pil_stroke", ctype, fmt(inputs["stroke"]))
            + _array("pil_body_velocity", ctype, fmt(inputs["body_velocity"]))
            + _array("pil_i_meas", ctype, fmt(inputs["i_meas"]))
            + "#endif\n")


def pil_config_fixed(prefix: str, word: int) -> str:
    t = f"int{word}_t"
    return (f"/* pil_config.h -- PIL harness mapped onto the {prefix} fixed-point API. Generated. */\n"
            f"#include \"{prefix}.h\"\n#define PIL_FLOAT 0\n#define PIL_SIGNAL_T {t}\n"
            f"#define PIL_UPPER_T {prefix}_upper_instance\n#define PIL_UPPER_INIT {prefix}_upper_init\n"
            f"#define PIL_UPPER_STEP {prefix}_upper_step\n#define PIL_UPPER_FAULT(s) ((s)->status)\n"
            f"#define PIL_UPPER_APPLIED {prefix}_upper_applied\n"
            f"#define PIL_CURRENT_T {prefix}_current_instance\n#define PIL_CURRENT_INIT {prefix}_current_init\n"
            f"#define PIL_CURRENT_STEP {prefix}_current_step\n"
            f"#define PIL_CURRENT_SAT(s) ((s)->status)\n"
            f"#define PIL_CTRL_T {prefix}_ctrl_instance\n#define PIL_CTRL_INIT {prefix}_ctrl_init\n"
            f"#define PIL_CTRL_STEP {prefix}_ctrl_step\n")


def float_api(prefix: str) -> dict:
    """The API of the float emission (codegen.emit, precision float) for :func:`pil_config`."""
    return {"headers": [f"{prefix}_upper.h", f"{prefix}_current.h"], "float": True,
            "signal_t": f"{prefix}_real", "upper_t": f"{prefix}_upper_instance",
            "upper_init": f"{prefix}_upper_init", "upper_step": f"{prefix}_upper_step",
            "upper_fault": "(s)->status", "upper_applied": f"{prefix}_upper_applied",
            "current_t": f"{prefix}_current_instance",
            "current_init": f"{prefix}_current_init", "current_step": f"{prefix}_current_step",
            "current_sat": "(s)->status"}


def float_inputs(seq: dict, ranges, *, n_extreme: int = 200, seed: int = 1) -> dict:
    """SI sequence plus an extreme section (values up to 4x the plausibility ranges: RANGE and
    saturation paths) for the float build."""
    rng = np.random.default_rng(seed)
    ratio = seq["ratio"]
    lims = np.array([ranges.stroke, ranges.body_velocity] + [ranges.current] * ratio)
    ext = rng.uniform(-4.0, 4.0, size=(n_extreme, 2 + ratio)) * lims
    ext[::2] *= 0.25
    return {"stroke": list(seq["y"][:, 0]) + list(ext[:, 0]),
            "body_velocity": list(seq["y"][:, 1]) + list(ext[:, 1]),
            "i_meas": list(seq["i_meas"]) + list(ext[:, 2:].reshape(-1)), "ratio": ratio}


def pil_config(api: dict) -> str:
    """pil_config.h from an API description: keys headers, float (bool), signal_t, upper_t,
    upper_init, upper_step, upper_fault (macro body of s), current_t, current_init, current_step,
    current_sat (macro body of s)."""
    inc = "".join(f"#include \"{h}\"\n" for h in api["headers"])
    return ("/* pil_config.h -- PIL harness mapped onto the generated API. Generated. */\n"
            f"{inc}#define PIL_FLOAT {1 if api['float'] else 0}\n"
            f"#define PIL_SIGNAL_T {api['signal_t']}\n"
            f"#define PIL_UPPER_T {api['upper_t']}\n#define PIL_UPPER_INIT {api['upper_init']}\n"
            f"#define PIL_UPPER_STEP {api['upper_step']}\n#define PIL_UPPER_FAULT(s) ({api['upper_fault']})\n"
            + (f"#define PIL_UPPER_APPLIED {api['upper_applied']}\n" if api.get("upper_applied") else "")
            + 
            f"#define PIL_CURRENT_T {api['current_t']}\n#define PIL_CURRENT_INIT {api['current_init']}\n"
            f"#define PIL_CURRENT_STEP {api['current_step']}\n"
            f"#define PIL_CURRENT_SAT(s) ({api['current_sat']})\n")


def pil_program() -> str:
    return data_text("pil.c")


def model_output(plan, inputs: dict) -> str:
    """What pil.c prints, computed by the bit-true Python model."""
    from ..fixedpoint import FixedCurrentLoop, FixedUpper
    up, cur = FixedUpper(plan), FixedCurrentLoop(plan)
    r = inputs["ratio"]
    lines = []
    im = inputs["i_meas"]
    limited = False
    for k, (s, v) in enumerate(zip(inputs["stroke"], inputs["body_velocity"])):
        if limited:     # supply-limited last period: the anti-windup report, as pil.c does
            up.applied_int(im[k * r - 1])
        limited = False
        i = up.step_int(s, v)
        parts = [str(i), str(up.status)]
        for j in range(r):
            u = cur.step_int(i, im[k * r + j])
            limited = limited or bool(cur.status & 4)
            parts += [str(u), str(cur.status)]
        lines.append(" ".join(parts))
    return "\n".join(lines) + "\n"
