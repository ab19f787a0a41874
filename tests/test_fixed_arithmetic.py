"""Per-block fixed-point arithmetic (split scaling, error feedback, delta rows, wide blocks): the
guaranteed i_ref error bound meets the issue-13 targets, is respected by the bit-true model on
worst-case input sequences and is not loose by more than a stated factor, the rows cannot
overflow, and the warning path still fires when the coarse plain arithmetic is forced.

The worst-case inputs are built here, independently of the bound's code: the impulse response of
the coefficient-quantization error (float matrices vs the coefficients the integer rows realize,
simulated step by step), whose sign reversed in time is the input sequence that makes that error
largest at the last sample (the l1 worst case)."""

from __future__ import annotations

import dataclasses
import functools
import json

import numpy as np
import pytest

from codegen import fixedpoint as fp
from codegen import params as P

TARGETS = {"fixed16": 0.01, "fixed32": 1e-4}    # issue 13 acceptance, fraction of i_max
# bound / measured on the worst-case sequences stays below this (1.3 - 3.9 measured): the bound
# adds the rounding errors at their worst, every sample, with their signs aligned; the simulation
# meets them with whatever signs the arithmetic gives
LOOSENESS = 5.0


@functools.lru_cache(maxsize=None)
def _dd(scheme):
    """Discrete packaged design; "S2-undamped": S2 synthesized with the disk alone (no minimum
    damping), which keeps a closed-loop pair at damping 3.6e-5 (docs/design-notes.md#min-damping)."""
    from codegen.emit import discrete_design
    if scheme == "S2-undamped":
        return discrete_design(P.override(P.load(None), "design.pole_region", min_damping_ratio=0.0), "S2")
    return discrete_design(P.load(None), scheme)


@functools.lru_cache(maxsize=None)
def _plan(scheme, precision, arithmetic="auto"):
    return fp.plan_fixed(_dd(scheme), precision, arithmetic=arithmetic)


def _worst_inputs(scheme, p, n):
    """(n, 2) input sequence within the plausibility ranges maximising the coefficient-quantization
    part of the i_ref error at sample n - 1 (sign of the error impulse response, reversed)."""
    A, B, C, D = fp._upper_matrices(_dd(scheme))
    Aq, Bq, Cq, Dq = fp.quantized_upper(p)
    nk = A.shape[0]
    h = np.zeros((n, 2))
    h[0] = (Dq - D)[0]
    x, xq = B.copy(), Bq.copy()           # state responses to a unit impulse of each input
    for k in range(1, n):
        h[k] = Cq[0] @ xq - C[0] @ x
        x, xq = A @ x, Aq @ xq
    assert x.shape == (nk, 2)
    R = np.array([p.ranges.stroke, p.ranges.body_velocity]) * 0.9999
    return np.sign(h[::-1]) * R


def _measured(scheme, p, ys):
    """max_k |i_ref(bit-true) - i_ref(float)| with the i_max clamp lifted on both (the bound is on
    the linear error; the clamp can only shrink it)."""
    A, B, C, D = fp._upper_matrices(_dd(scheme))
    m = fp.FixedUpper(dataclasses.replace(p, i_max_q=1 << 40))
    x = np.zeros(p.nk)
    worst = 0.0
    for y in ys:
        i_f = float(C[0] @ x + D[0] @ y)
        x = A @ x + B @ y
        worst = max(worst, abs(m.step(y) - i_f))
        assert m.status & fp.STATUS_OVERFLOW == 0
    return worst


def _slowest(scheme):
    A = fp._upper_matrices(_dd(scheme))[0]
    return float(np.max(np.abs(np.linalg.eigvals(A))))


CASES = [("S1", "fixed16"), ("S3", "fixed16"), ("S1", "fixed32"), ("S3", "fixed32"), ("S2", "fixed32"),
         pytest.param("S2", "fixed16", marks=pytest.mark.slow)]


@pytest.mark.parametrize("scheme,precision", CASES)
def test_bound_meets_target_holds_and_is_tight_on_worst_case_inputs(scheme, precision):
    p = _plan(scheme, precision)
    bound = p.checks["i_ref_error_bound_A"]
    i_max = _dd(scheme).current_loop.i_max
    assert bound <= TARGETS[precision] * i_max
    assert p.checks["i_ref_error_bound_met"] and "warning" not in p.checks
    # long enough for the slowest mode to settle (4 time constants of the largest |z|)
    n = int(min(4.0 / (1.0 - _slowest(scheme)), 130_000)) + 400
    ys = _worst_inputs(scheme, p, n)
    measured = max(_measured(scheme, p, ys), _measured(scheme, p, -ys))
    print(f"{scheme} {precision}: bound {bound:.4g} A, measured {measured:.4g} A, ratio {bound / measured:.2f}")
    assert measured <= bound
    assert bound <= LOOSENESS * measured, f"bound {bound:.3g} A, measured {measured:.3g} A"


@pytest.mark.slow
def test_undamped_s2_fixed32_bound_no_worse_than_plain_and_flagged():
    """S2 without the minimum damping: fixed32 keeps a bound no worse than plain arithmetic (split
    scaling of the inputs); the 1e-4 x i_max target would need a wider-than-32-bit slow block (not
    available), so it is reported as not met, with a warning. The packaged (damped) S2 meets it."""
    auto, plain = _plan("S2-undamped", "fixed32"), _plan("S2-undamped", "fixed32", "plain")
    assert auto.checks["i_ref_error_bound_A"] <= plain.checks["i_ref_error_bound_A"]
    assert not auto.checks["i_ref_error_bound_met"] and "target" in auto.checks["warning"]
    assert _plan("S2", "fixed32").checks["i_ref_error_bound_met"]


@pytest.mark.parametrize("scheme", ["S1", pytest.param("S2", marks=pytest.mark.slow),
                                    pytest.param("S2-undamped", marks=pytest.mark.slow)])
def test_plain_arithmetic_brings_the_warning_back(scheme):
    """Forcing the coarse setting (every block plain) gives the pre-issue-13 bounds and the emit
    warning; the default emission of the same design has none."""
    from codegen.emit import warnings
    i_max = _dd(scheme).current_loop.i_max

    def plan_warnings(p):
        files = fp.render_fixed(_dd(scheme), "fixed16", plan=p, deviation=False)
        js = json.loads(files[f"{fp.prefix_for('fixed16', scheme[:2])}_plan.json"])
        return warnings({"fixedpoint": js})
    plain = _plan(scheme, "fixed16", "plain")
    assert plain.checks["i_ref_error_bound_A"] > TARGETS["fixed16"] * i_max
    w = plan_warnings(plain)
    assert len(w) == 1 and "guaranteed i_ref error" in w[0]
    if scheme == "S2-undamped":   # the 22 s mode accumulates the rounding of every sample
        assert plain.checks["i_ref_error_bound_A"] > i_max and "exceeds i_max" in w[0]
    assert plan_warnings(_plan(scheme, "fixed16")) == []


@pytest.mark.parametrize("scheme", ["S1", pytest.param("S2", marks=pytest.mark.slow)])
def test_no_row_can_overflow_its_accumulator(scheme):
    """Every row (main group, finer group, error-feedback residue, delta sum) fits its accumulator
    for any integer values of its sources, and each coefficient is the nearest integer of the
    real one at its group's scaling; recomputed here from the row's integers."""
    p = _plan(scheme, "fixed16")
    S = p.signals
    A, B, C, D = fp._upper_matrices(_dd(scheme))
    M = {f"x{i}": np.concatenate([A[i], B[i]]) for i in range(p.nk)}
    M["i_ref"] = np.concatenate([C[0], D[0]])
    col = {s: j for j, s in enumerate([f"x{i}" for i in range(p.nk)] + list(fp.UPPER_INPUTS))}
    for r in (p.upper_output_row, *p.upper_state_rows):
        acc = 64 if r.wide else p.acc
        word = 32 if r.wide else p.word
        limit = (1 << (acc - 1)) - 1 if acc == 32 else 1 << 62
        cmax = (1 << (word - 1)) - 1
        worst = sum(abs(c) << (S[s].bits - 1) for c, s, _ in r.terms)
        if r.fine_terms:
            fine = sum(abs(c) << (S[s].bits - 1) for c, s, _ in r.fine_terms) + (1 << (r.fine_shift - 1))
            assert fine <= limit, r.dst
            worst += (fine >> r.fine_shift) + 1
        worst += (1 << (r.shift - 1)) if r.shift else 0
        worst += (1 << (r.shift - 1)) if r.ef else 0
        assert worst <= limit, r.dst
        for c, s, a, F in r.all_terms:
            lsb = 2.0 ** (S[s].frac - F)
            assert abs(c) <= cmax
            real = M[r.dst][col[s]] - (1.0 if (r.delta and s == r.dst) else 0.0)   # delta: a_ii - 1
            assert abs(c * lsb - real) <= lsb / 2 * (1 + 1e-12), (r.dst, s)


@pytest.mark.slow
def test_levels_used_where_needed():
    """S1: only the slower block needs more than plain arithmetic, and no wide block (the M0
    budget); S2: its lightly damped block (|z| 0.99997) runs wide in fixed16."""
    s1 = _plan("S1", "fixed16")
    assert "wide" not in " ".join(s1.block_levels) and set(s1.block_levels) != {"plain"}
    s2 = _plan("S2", "fixed16")
    A = fp._upper_matrices(_dd("S2"))[0]
    for blk, L in zip(s2.blocks, s2.block_levels):
        r = max(abs(np.linalg.eigvals(A[np.ix_(blk, blk)])))
        assert ("wide" in L) == (r > 0.999), (blk, L, r)
