"""C rendering of a fixed-point plan (templates ``templates/fixed``, through the package's one Jinja
environment, :mod:`codegen.templating`)."""

from __future__ import annotations

from .bittrue import closed_loop_deviation
from .plan import STATUS_NONFINITE, STATUS_OVERFLOW, STATUS_RANGE, STATUS_SATURATED, FixedPlan, plan_fixed


def c_int(v: int, bits: int) -> str:
    """An integer literal of the accumulator width (the most negative value has no literal)."""
    m = "INT64_C" if bits == 64 else "INT32_C"
    return f"({m}({v + 1}) - 1)" if v == -(1 << (bits - 1)) else f"{m}({v})"


def prefix_for(precision: str, scheme: str) -> str:
    """C symbol and file prefix of a fixed-point emission, e.g. ``regen_s1_fx16``.

    The scheme is part of it (as in the float ``regen_s1``), so designs of several schemes and word
    lengths link into one firmware without symbol clashes.
    """
    return f"regen_{scheme.lower()}_{'fx16' if precision == 'fixed16' else 'fx32'}"


def _row_kinds(plan: FixedPlan) -> dict:
    """Which accumulators and instance arrays the upper step needs (declared only when used)."""
    rows = tuple(plan.upper_state_rows)
    o = plan.upper_output_row
    ext = [r for r in rows if r.wide or r.ef or r.fine_terms or r.delta]
    slot = plan.slots
    names = lambda a: [f"x{i}" for i in range(plan.nk) if slot[i][0] == a]  # noqa: E731
    return {"wide": any(r.wide for r in rows) or o.wide,
            "wide_fine": any(r.wide and r.fine_terms for r in ext + [o]),
            "narrow_fine": any(not r.wide and r.fine_terms for r in ext + [o]),
            "narrow_x": any(not r.wide for r in ext),
            "n_xi": len(names("xi")), "n_xw": len(names("xw")), "xi_names": names("xi"),
            "xw_names": names("xw"), "n_er": len(plan.er_slots),
            # the anti-windup rows as a loop over arrays: every row narrow, in xi, with a shift
            "aw_loop": bool(plan.aw_rows) and all(not r.wide and r.shift == plan.aw_rows[0][1].shift > 0
                                                  and slot[i][0] == "xi" for i, r in plan.aw_rows),
            "er_names": [f"x{i}" for i in plan.er_slots],
            "levels": "; ".join(",".join(f"x{i}" for i in b) + " " + L
                                for b, L in zip(plan.blocks, plan.block_levels))}


def render_fixed(discrete_design, precision: str, target: str = "host", *, plan: FixedPlan | None = None,
                 deviation: bool = True, **plan_kw) -> dict[str, bytes]:
    """Render the fixed-point C files.

    Returns {filename: bytes}: ``<prefix>.h``/``.c`` (the integer core, no floating point),
    ``<prefix>_si.h``/``.c`` (optional SI <-> integer conversions, double) and
    ``<prefix>_plan.json`` (Q-format table, quantization checks and, with ``deviation``, the
    closed-loop metric deviation from float: the reported bound of this word length). The C is
    portable C99 and the same for every ``target`` (recorded in the header).
    """
    import json

    from ..templating import environment
    plan = plan or plan_fixed(discrete_design, precision, **plan_kw)
    if deviation and "closed_loop_vs_float" not in plan.checks:
        plan.checks["closed_loop_vs_float"] = closed_loop_deviation(discrete_design, plan)
    env = environment("fixed")
    prefix = prefix_for(precision, discrete_design.design.scheme)
    ctx = {"plan": plan, "prefix": prefix, "PREFIX": prefix.upper(), "W": plan.word, "ACC": plan.acc,
           "wt": f"int{plan.word}_t", "at": f"int{plan.acc}_t", "c_int": c_int, "target": target,
           "scale": lambda f: f"2^{-f}", "signals": plan.signals,
           "STATUS": {"RANGE": STATUS_RANGE, "SATURATED": STATUS_SATURATED, "OVERFLOW": STATUS_OVERFLOW,
                      "NONFINITE": STATUS_NONFINITE},
           "fx": _row_kinds(plan),
           "scheme": discrete_design.design.scheme, "params_sha256": discrete_design.design.params.digest()}
    files = {}
    for tpl, name in (("fixed.h.j2", f"{prefix}.h"), ("fixed.c.j2", f"{prefix}.c"),
                      ("fixed_si.h.j2", f"{prefix}_si.h"), ("fixed_si.c.j2", f"{prefix}_si.c")):
        files[name] = env.get_template(f"fixed/{tpl}").render(**ctx).encode()
    files[f"{prefix}_plan.json"] = (json.dumps(plan.as_dict(), indent=1, sort_keys=True,
                                               allow_nan=False) + "\n").encode()
    return files

