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


def _aw_narrow(plan: FixedPlan) -> bool:
    """fixed32 anti-windup rows in 32-bit arithmetic after the product (code size on the M0):
    every row narrow, one shift sh, and round_shift(c du, sh) within int32 for every coefficient c
    and every du of the word (|du| <= 2^31), so that only the product is 64-bit and the sum with the
    state is a 32-bit saturating add -- the same integers as the int64 sum and clamp."""
    if plan.word != 32 or not plan.aw_rows:
        return False
    sh = plan.aw_rows[0][1].shift
    if sh <= 0 or any(r.wide or r.shift != sh or plan.slots[i][0] != "xi" for i, r in plan.aw_rows):
        return False
    cmax = max(abs(r.terms[0][0]) for _, r in plan.aw_rows)
    return ((cmax << 31) + (1 << (sh - 1))) >> sh <= (1 << 31) - 1


def _applied_narrow(plan: FixedPlan) -> bool:
    """fixed32 ``upper_applied`` in 32-bit arithmetic. With e_ref_mul = 1, e_meas_mul = 2^m
    (0 <= m <= sa, sa = aw_applied_shift >= 1) and no rounding of the new i_ref, the model's
    round_shift(im 2^m - i_last, sa) = floor((im 2^m + b) / 2^sa) with b = 2^(sa-1) - i_last equals
    (im + (b >> m)) >> (sa - m) exactly: im 2^m + b = 2^m (im + (b >> m)) + r with 0 <= r < 2^m,
    and floor(floor(x / 2^m) / 2^(sa-m)) = floor(x / 2^sa). b and im + (b >> m) fit int32 for
    |im| <= aw_i_max_meas_q, |i_last| <= i_max_q (then the word clamp never acts), and im 2^m fits
    int32; the new i_ref clamp(im 2^m, +-i_max_q) needs a clamp only at the ends
    |im| = aw_i_max_meas_q when (aw_i_max_meas_q - 1) 2^m <= i_max_q: the same integers as the
    int64 expression of the bit-true model (code size on the M0: about 70 B less)."""
    if plan.word != 32 or not plan.aw_rows:
        return False
    sa, mul = plan.aw_applied_shift, plan.e_meas_mul
    m = mul.bit_length() - 1
    if sa < 1 or plan.e_ref_mul != 1 or mul != 1 << m or m > sa or plan.aw_iref_shift != 0:
        return False
    lim = (1 << 31) - 1
    bracket = plan.i_max_q + (1 << (sa - 1))
    return (bracket <= lim and plan.aw_i_max_meas_q + (bracket >> m) + 1 <= lim
            and plan.aw_i_max_meas_q << m <= lim and (plan.aw_i_max_meas_q - 1) << m <= plan.i_max_q)


def _row_kinds(plan: FixedPlan) -> dict:
    """Which accumulators and instance arrays the upper step needs (declared only when used)."""
    rows = tuple(plan.upper_state_rows)
    o = plan.upper_output_row
    ext = [r for r in rows if r.wide or r.ef or r.fine_terms or r.delta]
    slot = plan.slots
    names = lambda a: [f"x{i}" for i in range(plan.nk) if slot[i][0] == a]  # noqa: E731
    return {"wide": any(r.wide for r in rows) or o.wide,
            # a state row narrows a 64-bit sum to an int32 state through the shared <prefix>_store32 (every
            # fixed32 row without error feedback, and the wide rows of fixed16 without it)
            "store32": any(not r.ef and (r.wide or plan.acc == 64) for r in rows),
            "wide_fine": any(r.wide and r.fine_terms for r in ext + [o]),
            "narrow_fine": any(not r.wide and r.fine_terms for r in ext + [o]),
            "narrow_x": any(not r.wide for r in ext),
            "n_xi": len(names("xi")), "n_xw": len(names("xw")), "xi_names": names("xi"),
            "xw_names": names("xw"), "n_er": len(plan.er_slots),
            # the anti-windup rows as a loop over arrays: every row narrow, in xi, with a shift
            "aw_loop": bool(plan.aw_rows) and all(not r.wide and r.shift == plan.aw_rows[0][1].shift > 0
                                                  and slot[i][0] == "xi" for i, r in plan.aw_rows),
            "aw_narrow": _aw_narrow(plan),
            "applied_narrow": _applied_narrow(plan),
            # upper_applied (narrow form): e_meas_mul = 2^applied_m
            "applied_m": plan.e_meas_mul.bit_length() - 1,
            # the anti-windup rows are x0 .. x{nk-1} in order: the loop indexes xi directly
            "aw_identity": [plan.slots[i] for i, _ in plan.aw_rows] == [("xi", k) for k in range(plan.nk)],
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

