"""Fixed-point plan: range analysis, Q formats, accumulator scaling and the checks of the
quantized design (the NumericPlan of a fixed-point emission).

Pipeline position: DiscreteDesign -> :func:`plan_fixed` (a :class:`FixedPlan`) -> the bit-true model
(:mod:`codegen.fixedpoint.bittrue`) and the C (:mod:`codegen.fixedpoint.render`).

Number representation: a signal ``s`` (SI unit) is the integer ``q = round(s * 2**frac)`` in a
``word``-bit two's-complement type (int16 for ``fixed16``, int32 for ``fixed32``); ``frac`` may exceed
the word length (stroke in fixed32 has 33 fractional bits: Q-2.33). Sums of products are formed in
an accumulator of twice the word length (int32 / int64).

Arithmetic policy (the same in C and in the model, operation by operation):

- every product sum ("row") is a list of integer terms c * src in the accumulator; the coefficient
  is quantized to ``round(a * 2**(F - frac_src))`` so that all products of a row share the scaling
  2**-F; the row's F is the largest that keeps every coefficient within the word and **proves** that
  the accumulator cannot overflow for *any* values of the source integers
  (sum |c| * 2**(word-1) + rounding constant <= accumulator limit; for fixed32 the limit is 2**62);
- narrowing is round-half-up, ``(acc + 2**(s-1)) >> s`` (arithmetic shift of a negative value is
  implementation-defined in C99; the C refuses to compile where it is not arithmetic), followed by
  saturation where a value can leave its range -- never wrap-around, never undefined behaviour;
- status bits mirror the float C: RANGE (an input beyond its plausibility range: safe output 0,
  state held), SATURATED (i_ref clamped to +/- i_max, U clamped to the supply), and the fixed-point
  only OVERFLOW (an upper state saturated: its range analysis was exceeded; impossible with the
  guaranteed l1 ranges since out-of-range inputs are rejected);
- the current loop keeps its integrator sigma in int32 for both word lengths (fixed16 multiplies
  the gain with sigma rounded to int16), so that small current errors still integrate; the
  back-calculation difference U_unsat - U has its own, coarser format (it reaches 1e4-1e5 V), and
  sigma is clamped to its analysed range (anti-windup of last resort).

Per-block arithmetic (``arithmetic="auto"``): each block of the realization (states coupled by A)
gets the cheapest of :data:`ARITH_LEVELS` whose share of the guaranteed i_ref error bound keeps
the whole within ``target_rel`` x i_max (:data:`TARGET_REL`: 1 % fixed16, 1e-4 fixed32): "split"
scales the input terms and the state terms of a row apart (the finer group in a second
accumulator, rounded once to the row's scaling), "ef" feeds the rounding residue of a state back
into its next accumulation (first-order error spectrum shaping: the rounding of a slow mode no
longer accumulates as 1 / (1 - |z|)), "delta" forms x + round((A - I) x + B y) with the small
A - I finely scaled (poles near z = 1), "wide" (fixed16 only) computes a lightly damped block with
int32 coefficients and states in an int64 accumulator (the fixed32 arithmetic) where a 16-bit
pole error is too large. ``arithmetic="plain"`` keeps every block in plain word arithmetic.

Range analysis: the bound of each upper state is the l1 (peak-to-peak) gain of the realization
from each input times that input's configured range: |x_i[k]| <= sum_j R_j sum_k |(A^k B)_ij| for
every input sequence within the ranges -- a guarantee, because the step rejects inputs outside
them. With the upper anti-windup (docs/design-notes.md#upper-anti-windup) the state follows
(A - L C) x + (B - L D) y + L u_applied in every regime, so the guaranteed bound is the l1 gain of
that system (``dd.anti_windup.state_bound``); the format holds the larger of it and the linear
bound (the only bound of an open-loop-unstable controller is the conditioned one). The anti-windup
rows (:func:`_anti_windup_rows`) run only when i_ref was limited or a supply-limited period was
reported. Optionally (``tighten="simulated"``) a bound is lowered to ``margin`` x the peak seen along
the float closed loop on the bump and the class-C road; such a range is not a guarantee (the state
then saturates, with status OVERFLOW, instead of wrapping).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import ConfigError, VerificationError

PRECISIONS = ("fixed16", "fixed32")
TIGHTEN = ("none", "simulated")
ARITHMETIC = ("auto", "plain")
# per-block arithmetic, cheapest first: plain word arithmetic; input terms at their own finer
# scaling ("split"); plus error feedback of the state rounding ("ef"); the block in 32-bit
# coefficients and states with a 64-bit accumulator ("wide", fixed16 only)
# ("delta": the row forms x + (A - I) x, the small A - I finely scaled, for poles near z = 1)
ARITH_LEVELS = ("plain", "split", "ef", "split+ef", "delta+ef", "delta+split+ef", "wide+split",
                "wide+split+ef")
TARGET_REL = {"fixed16": 0.01, "fixed32": 1e-4}   # i_ref error bound target, fraction of i_max
UPPER_INPUTS = ("stroke", "body_velocity")
STATUS_RANGE = 2       # input beyond its plausibility range: safe output, state held (as float)
STATUS_SATURATED = 4   # output limited (i_max, supply voltage) (as float)
STATUS_OVERFLOW = 8    # fixed point only: an upper state saturated (range analysis exceeded)
STATUS_NONFINITE = 1   # SI wrapper only (integers cannot be NaN)


# ---------------------------------------------------------------------------------------------
# plan data
# ---------------------------------------------------------------------------------------------

def _stable(x):
    """Analysis results as written to the plan JSON: floats to 6 significant digits (what they are
    good for, and the same across BLAS kernels, whose roundings move the last digits); ints,
    strings, bools and None as they are; dicts and lists element by element."""
    if isinstance(x, bool) or x is None or isinstance(x, (int, str)):
        return x
    if isinstance(x, float):
        return float(f"{x:.5e}") if math.isfinite(x) else x
    if isinstance(x, dict):
        return {k: _stable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_stable(v) for v in x]
    if isinstance(x, np.generic):
        return _stable(x.item())
    return x


@dataclass(frozen=True)
class Ranges:
    """Ranges (SI) the plan is built for.

    stroke (m), body_velocity (m/s), current (A): plausibility ranges of the inputs (beyond: status
    RANGE); voltage (V): representable range of U (U itself is clamped to the supply).
    """

    stroke: float
    body_velocity: float
    current: float
    voltage: float

    @classmethod
    def for_design(cls, dd, **over) -> "Ranges":
        """The emitter's input ranges (``dd.ranges``, or those of
        :meth:`codegen.discretize.InputRanges.for_params`), voltage 2 x supply; ``over`` overrides."""
        r = getattr(dd, "ranges", None)
        if r is None:
            from ..discretize import InputRanges
            r = InputRanges.for_params(dd.design.params)
        vals = {"stroke": float(r.stroke), "body_velocity": float(r.body_velocity),
                "current": float(r.current), "voltage": 2.0 * float(dd.current_loop.u_max)}
        for k, v in over.items():
            if k not in vals:
                raise ConfigError(f"ranges.{k}", v, "allowed one of " + ", ".join(vals))
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ConfigError(f"ranges.{k}", v, "allowed a positive, finite number")
            vals[k] = float(v)
        return cls(**vals)


@dataclass(frozen=True)
class Signal:
    """One row of the Q-format table: value = integer * 2**-frac in ``ctype``.

    bound : range (SI) the format must hold; ``source`` says where it comes from.
    """

    name: str
    unit: str
    ctype: str
    frac: int
    bound: float
    source: str
    l1_bound: float | None = None
    simulated_peak: float | None = None

    @property
    def bits(self) -> int:
        return int(self.ctype[3:-2])

    @property
    def resolution(self) -> float:
        return math.ldexp(1.0, -self.frac)

    @property
    def full_scale(self) -> float:
        return math.ldexp(1.0, self.bits - 1 - self.frac)

    @property
    def headroom_db(self) -> float:
        return 20.0 * math.log10(self.full_scale / self.bound)

    @property
    def qformat(self) -> str:
        return f"Q{self.bits - 1 - self.frac}.{self.frac}"

    def as_dict(self) -> dict:
        return {"name": self.name, "unit": self.unit, "ctype": self.ctype, "q_format": self.qformat,
                "frac_bits": self.frac, "range": _stable(self.bound), "range_source": self.source,
                "l1_bound": _stable(self.l1_bound), "simulated_peak": _stable(self.simulated_peak),
                "full_scale": self.full_scale, "resolution": self.resolution,
                "headroom_db": round(self.headroom_db, 3)}


@dataclass(frozen=True)
class Row:
    """acc = sum(coef_int * src) in the accumulator; then round-shift by ``shift``.

    terms : ((coef_int, src_name, coef_real), ...) in emission order (zero coefficients dropped).
    acc_frac : fractional bits F of the accumulator; shift = F - frac(destination).
    """

    dst: str
    terms: tuple
    acc_frac: int
    shift: int
    # the input terms or the state terms (whichever allow the finer scaling) formed at their own
    # scaling 2**-(acc_frac + fine_shift) in a second accumulator, round-shifted by fine_shift and
    # added (their coefficients keep a full word of precision even when the other group's set a
    # coarse row scaling)
    fine_terms: tuple = ()
    fine_shift: int = 0
    # error feedback: the rounding residue of the last step (acc - x * 2**shift) is added to the
    # accumulator before rounding (first-order error spectrum shaping, K = I): state rounding no
    # longer accumulates through slow modes, it is differenced by (1 - z^-1)
    ef: bool = False
    # fixed16 only: this row in 32-bit coefficients and signals with a 64-bit accumulator (the
    # fixed32 arithmetic), for a lightly damped block whose 16-bit pole error is too large
    wide: bool = False
    # delta operator: the row's own state is added after the rounding (x + round((A - I) x + ...)),
    # so its coefficient is a_ii - 1, small and finely scaled for a pole near z = 1
    delta: bool = False

    @property
    def all_terms(self) -> tuple:
        """(coef_int, src, coef_real, acc_frac of the product) of both groups."""
        return (tuple((c, s, v, self.acc_frac) for c, s, v in self.terms)
                + tuple((c, s, v, self.acc_frac + self.fine_shift) for c, s, v in self.fine_terms))


@dataclass(frozen=True)
class FixedPlan:
    """Everything the C templates and the bit-true model need (integers), plus the report."""

    precision: str
    word: int
    acc: int
    nk: int
    ts_upper: float
    ts_lower: float
    ranges: Ranges
    signals: dict
    # upper controller
    stroke_lim_q: int
    body_velocity_lim_q: int
    upper_output_row: Row
    upper_state_rows: tuple
    i_max_q: int
    # current loop
    i_meas_lim_q: int
    sigma_narrow_shift: int   # fixed16: sigma (int32) -> int16 for the gain product; fixed32: 0
    cl_u_row: Row             # U_unsat = k1' i_meas + k2' sigma_n, kept in the accumulator
    u_max_q: int
    e_meas_mul: int           # e_acc = i_meas * e_meas_mul - i_ref * e_ref_mul (one of them 1)
    e_ref_mul: int
    e_shift: int              # e = sat(round_shift(e_acc, e_shift))
    du_shift: int             # du = sat(round_shift(U_unsat - U, du_shift))
    cl_sigma_row: Row         # sigma increment = c_e e (+ c_aw du)
    sigma_max_q: int
    anti_windup: str
    target_rel: float = 0.01  # target of the i_ref error bound, fraction of i_max
    arithmetic: str = "auto"  # "auto" (per-block levels chosen against the target) or "plain"
    blocks: tuple = ()        # state indices of each block of the realization (coupled by A)
    block_levels: tuple = ()  # arithmetic of each block: one of ARITH_LEVELS
    checks: dict = field(default_factory=dict)
    notes: tuple = ()
    # anti-windup (docs/design-notes.md#upper-anti-windup): ((state index, Row of phi L_i * du), ...)
    # run only when du != 0; du = sat_word(round_shift(limited - unlimited i_ref accumulator,
    # aw_du_shift)) in format "du_aw"; upper_applied: du = sat_word(round_shift(clamp(i_meas,
    # +/- aw_i_max_meas_q) * e_meas_mul - i_last * e_ref_mul, aw_applied_shift)), and the new i_last
    # round_shift(clamp(i_meas) * e_meas_mul, aw_iref_shift)
    aw_rows: tuple = ()
    aw_du_shift: int = 0
    aw_applied_shift: int = 0
    aw_iref_shift: int = 0
    aw_i_max_meas_q: int = 0

    @property
    def slots(self) -> dict:
        """State index -> (array, index) in the upper instance: "xi" (word) or "xw" (int32, the
        states of wide blocks in fixed16)."""
        out, n = {}, {"xi": 0, "xw": 0}
        for i, r in enumerate(self.upper_state_rows):
            a = "xw" if r.wide else "xi"
            out[i] = (a, n[a])
            n[a] += 1
        return out

    @property
    def er_slots(self) -> dict:
        """State index -> index of its error-feedback residue (int32) in the upper instance."""
        rows = [i for i, r in enumerate(self.upper_state_rows) if r.ef]
        return {i: k for k, i in enumerate(rows)}

    @property
    def ratio(self) -> int:
        """Current-loop samples per upper sample."""
        return int(round(self.ts_upper / self.ts_lower))

    @property
    def wmin(self) -> int:
        return -(1 << (self.word - 1))

    @property
    def wmax(self) -> int:
        return (1 << (self.word - 1)) - 1

    def as_dict(self) -> dict:
        def row(r: Row) -> dict:
            d = {"dst": r.dst, "acc_frac_bits": r.acc_frac, "shift": r.shift,
                 "terms": [{"src": s, "coef_int": c, "coef": v,
                            "coef_quantized": c * 2.0 ** (self.signals[s].frac - r.acc_frac)}
                           for c, s, v in r.terms]}
            if r.fine_terms:
                F = r.acc_frac + r.fine_shift
                d["fine_shift"] = r.fine_shift
                d["fine_terms"] = [{"src": s, "coef_int": c, "coef": v,
                                    "coef_quantized": c * 2.0 ** (self.signals[s].frac - F)}
                                   for c, s, v in r.fine_terms]
            if r.ef or r.wide or r.delta:
                d.update({"error_feedback": r.ef, "wide": r.wide, "delta": r.delta})
            return d
        return {"precision": self.precision, "word_bits": self.word, "accumulator_bits": self.acc,
                "rounding": "round half up on every narrowing: (acc + 2^(s-1)) >> s",
                "overflow": ("saturation, never wrap; accumulator overflow excluded for all integer "
                             "values of the inputs and states (coefficient-sum bound per row)"),
                "status_bits": {"NONFINITE": STATUS_NONFINITE, "RANGE": STATUS_RANGE,
                                "SATURATED": STATUS_SATURATED, "OVERFLOW": STATUS_OVERFLOW},
                "ranges": {k: getattr(self.ranges, k) for k in ("stroke", "body_velocity", "current",
                                                               "voltage")},
                "signals": [s.as_dict() for s in self.signals.values()],
                "upper_rows": [row(r) for r in (self.upper_output_row,) + tuple(self.upper_state_rows)],
                "current_loop_rows": [row(self.cl_u_row), row(self.cl_sigma_row)],
                "limits_q": {"stroke": self.stroke_lim_q, "body_velocity": self.body_velocity_lim_q,
                             "i_meas": self.i_meas_lim_q, "i_max": self.i_max_q,
                             "u_max": self.u_max_q, "sigma_max": self.sigma_max_q},
                "blocks": [{"states": [f"x{i}" for i in b], "arithmetic": L}
                           for b, L in zip(self.blocks, self.block_levels)],
                "anti_windup_rows": [dict(row(r), state=f"x{i}") for i, r in self.aw_rows],
                "checks": _stable(self.checks), "notes": list(self.notes)}


# ---------------------------------------------------------------------------------------------
# range analysis and quantization
# ---------------------------------------------------------------------------------------------

def l1_gains(A, B, C, D, *, tol: float = 1e-9, max_samples: int = 50_000_000,
             chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """l1 (peak-to-peak) gains of x[k+1] = A x + B y, out = C x + D y, element-wise per input.

    Returns
    -------
    (Gx, Gout) : shapes (nk, ny) and (nout, ny), upper bounds of the sums over k of |impulse
        response|, so that |x_i[k]| <= sum_j Gx[i, j] max|y_j| for every bounded input sequence from
        x[0] = 0. The impulse response is summed in chunks (A^0..A^(K-1) by doubling); the tail after
        N samples is bounded rigorously by q T / (1 - q) with q = ||A^N||_inf < 1 and T the sum of
        the column max-norms so far (from |A^(N+r) b| <= q ||A^r b||_inf). Summation stops when that
        tail is below ``tol`` of the sum; the returned gains include it.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in (A, B, C, D))
    n = A.shape[0]
    if n and np.max(np.abs(np.linalg.eigvals(A))) >= 1:
        raise VerificationError("l1 gain: the controller realization is not Schur stable; no finite "
                                "fixed-point range exists")
    P = np.eye(n)[None]
    while P.shape[0] < chunk:            # P[k] = A^k, k < chunk
        P = np.concatenate([P, np.einsum("ij,kjl->kil", np.linalg.matrix_power(A, P.shape[0]), P)])
    AK = np.linalg.matrix_power(A, chunk)
    Gx = np.zeros(B.shape)
    Go = np.abs(D).copy()
    T = np.zeros(B.shape[1])            # sum_k ||A^k b_j||_inf
    To = np.zeros(B.shape[1])
    M = B.copy()                        # A^N B
    AN = np.eye(n)
    for N in range(0, max_samples, chunk):
        H = P @ M                       # (chunk, n, ny)
        Gx += np.abs(H).sum(axis=0)
        HO = np.einsum("ij,kjl->kil", C, H)
        Go += np.abs(HO).sum(axis=0)
        T += np.abs(H).max(axis=1).sum(axis=0)
        To += np.abs(HO).max(axis=1).sum(axis=0)
        M = AK @ M
        AN = AK @ AN
        q = float(np.max(np.abs(AN).sum(axis=1))) if n else 0.0
        if q < 1:
            tail, tail_o = q * T / (1 - q), q * np.abs(C).sum(axis=1).max() * T / (1 - q)
            if np.max(tail) <= tol * max(float(np.max(Gx)), 1e-300) and np.max(tail_o) <= tol * max(float(np.max(Go)), 1e-300):
                return Gx + tail[None, :], Go + tail_o[None, :]
    raise VerificationError("l1 gain: impulse response did not decay within the sample budget")


def _frac_for(bound: float, bits: int) -> int:
    """Largest frac with bound < 2**(bits-1-frac): the format holds the bound with headroom > 0."""
    return bits - 1 - (math.floor(math.log2(bound)) + 1)


def _sig(name, unit, bits, bound, source, l1=None, sim=None, frac=None) -> Signal:
    return Signal(name=name, unit=unit, ctype=f"int{bits}_t",
                  frac=_frac_for(bound, bits) if frac is None else frac, bound=float(bound),
                  source=source, l1_bound=None if l1 is None else float(l1),
                  simulated_peak=None if sim is None else float(sim))


def _acc_limit(word: int, acc: int) -> int:
    """Largest accumulator magnitude a row may reach: 2**31 - 1 (32-bit), 2**62 (64-bit, so that
    the split product of the Cortex-M0 stays within [-2**62, 2**62])."""
    return (1 << (acc - 1)) - 1 if acc == 32 else (1 << (acc - 2))


def _row(dst: str, coefs: Sequence[float], srcs: Sequence[str], signals: dict, word: int,
         acc: int, dst_frac: int, *, split: bool = False, ef: bool = False,
         wide: bool = False, delta: bool = False) -> tuple[Row, int]:
    """Quantize one product sum; returns (row, frac of the destination actually reachable).

    ``word``/``acc``: coefficient and accumulator bits of the row. F is the largest with every
    |coef_int| <= 2**(word-1) - 1 and the worst case over all integer values of the sources
    sum |coef_int| * 2**(bits(src)-1) (+ the rounded fine group, + the error-feedback residue
    2**(shift-1)) + 2**(shift-1) within the accumulator limit (2**31 - 1 for 32 bits, 2**62 for
    64). If F < dst_frac the destination gets frac F (coarser) and shift 0.
    ``split``: the terms of the upper inputs and those of the states are scaled apart; the group
    whose coefficients allow the finer scaling is summed in a second accumulator and round-shifted
    to the row's (see :class:`Row`); ``ef``: error feedback of the rounding residue.
    """
    if delta:
        coefs = [c - 1.0 if src == dst else c for c, src in zip(coefs, srcs)]
    cmax = (1 << (word - 1)) - 1
    amax = _acc_limit(word, acc)
    fr = [signals[s].frac for s in srcs]
    half = [1 << (signals[s].bits - 1) for s in srcs]
    nz = [k for k, c in enumerate(coefs) if c != 0.0]
    if not nz:
        raise VerificationError(f"row {dst}: all coefficients are zero")
    fine = [k for k in nz if split and srcs[k] in UPPER_INPUTS]
    main = [k for k in nz if k not in fine]
    if not main:
        fine, main = [], nz
    top = lambda ks: min(fr[k] + math.floor(math.log2(cmax / abs(coefs[k]))) for k in ks)  # noqa: E731
    if fine and top(fine) < top(main):
        # the group whose coefficients allow the finer scaling is the one formed apart
        fine, main = main, fine
    q = lambda k, F: int(round(coefs[k] * 2.0 ** (F - fr[k])))  # noqa: E731
    F = top(main)
    while True:
        ints = {k: q(k, F) for k in main}
        df = min(dst_frac, F)
        shift = F - df
        worst = sum(abs(ints[k]) * half[k] for k in main) + ((1 << (shift - 1)) if shift else 0)
        if ef and shift:
            worst += 1 << (shift - 1)
        fine_ints, k_fine = {}, 0
        if fine:
            # the finest scaling of the input group whose own sum stays within the accumulator
            Ff = max(top(fine), F)
            while Ff > F:
                fi = {k: q(k, Ff) for k in fine}
                kk = Ff - F
                fw = sum(abs(fi[k]) * half[k] for k in fine) + (1 << (kk - 1))
                if all(abs(v) <= cmax for v in fi.values()) and fw <= amax:
                    fine_ints, k_fine = fi, kk
                    worst += (fw >> kk) + 1
                    break
                Ff -= 1
            if not k_fine:      # no finer scaling possible: the inputs join the main group
                fine_ints = {}
                ints.update({k: q(k, F) for k in fine})
                worst += sum(abs(ints[k]) * half[k] for k in fine)
        if all(abs(v) <= cmax for v in ints.values()) and worst <= amax:
            break
        F -= 1
    order = [k for k in range(len(coefs)) if k in ints and ints[k] != 0]
    terms = tuple((ints[k], srcs[k], float(coefs[k])) for k in order)
    fterms = tuple((fine_ints[k], srcs[k], float(coefs[k])) for k in range(len(coefs))
                   if k in fine_ints and fine_ints[k] != 0)
    if not terms and not fterms:
        raise VerificationError(f"row {dst}: every coefficient rounds to zero at word length {word}")
    if delta and df != dst_frac:
        raise VerificationError(f"row {dst}: the delta form cannot reach the state format")
    return Row(dst=dst, terms=terms, acc_frac=F, shift=shift, fine_terms=fterms,
               fine_shift=k_fine if fterms else 0, ef=bool(ef and shift), wide=wide,
               delta=delta), df


def _upper_matrices(dd) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, Bd, Cd/phi, Dd/phi): the upper controller with its output in A of current reference."""
    phi = dd.design.params.motor.phi
    return (np.asarray(dd.Ad, float), np.asarray(dd.Bd, float), np.asarray(dd.Cd, float) / phi,
            np.asarray(dd.Dd, float) / phi)


def state_blocks(A) -> list[list[int]]:
    """The blocks of a realization: connected components of the coupling graph of A (states i and
    j coupled when A[i, j] or A[j, i] is non-zero), each sorted, in order of their first state.
    A row of one block reads only states of that block (and the inputs)."""
    A = np.asarray(A)
    n = A.shape[0]
    seen: set = set()
    out = []
    for i in range(n):
        if i in seen:
            continue
        comp, todo = set(), [i]
        while todo:
            k = todo.pop()
            if k in comp:
                continue
            comp.add(k)
            todo.extend(j for j in range(n) if (A[k, j] != 0 or A[j, k] != 0) and j not in comp)
        seen |= comp
        out.append(sorted(comp))
    return out


def _target_A(precision: str, i_max: float, target_rel: float | None) -> float:
    return (TARGET_REL[precision] if target_rel is None else float(target_rel)) * i_max


def _upper_rows(A, B, C, D, S: dict, word: int, acc: int, blocks, levels, precision: str):
    """Quantize the upper controller with the arithmetic ``levels`` (one per block); updates the
    state formats in ``S`` (wide states: 32 bits; coarsened states). Returns (state rows, output
    row)."""
    nk = A.shape[0]
    lvl = {i: levels[b] for b, blk in enumerate(blocks) for i in blk}
    if word == 32 and any("wide" in L for L in levels):
        raise ConfigError("arithmetic", "wide", "wide blocks exist for fixed16 only")
    for i in range(nk):
        if "wide" in lvl[i]:
            s = S[f"x{i}"]
            S[f"x{i}"] = _sig(s.name, s.unit, 32, s.bound, s.source + " (int32: wide block)",
                              s.l1_bound, s.simulated_peak)
    srcs = [f"x{j}" for j in range(nk)] + list(UPPER_INPUTS)
    # state rows first: a state whose coefficients cannot reach its format gets a coarser one,
    # which changes the scaling of every row reading it, so iterate until nothing changes
    for _ in range(nk + 1):
        changed = False
        state_rows = []
        for i in range(nk):
            L = lvl[i]
            wide = "wide" in L
            r, f = _row(f"x{i}", list(A[i]) + list(B[i]), srcs, S, 32 if wide else word,
                        64 if wide else acc, S[f"x{i}"].frac, split="split" in L, ef="ef" in L,
                        wide=wide, delta="delta" in L)
            if f != S[f"x{i}"].frac:
                s = S[f"x{i}"]
                S[f"x{i}"] = Signal(s.name, s.unit, s.ctype, f, s.bound, s.source + " (coarsened)",
                                    s.l1_bound, s.simulated_peak)
                changed = True
            state_rows.append(r)
        if not changed:
            break
    out_wide = word == 16 and any(S[f"x{j}"].bits == 32 for j in range(nk) if C[0, j] != 0)
    out_row, f_out = _row("i_ref", list(C[0]) + list(D[0]), srcs, S, 32 if out_wide else word,
                          64 if out_wide else acc, S["i_ref"].frac,
                          split=any("split" in L for L in levels), wide=out_wide)
    if f_out != S["i_ref"].frac:
        raise VerificationError(f"--precision {precision}: the upper output row cannot reach the "
                                f"i_ref format {S['i_ref'].qformat} (coefficients too large for the "
                                "word); use fixed32 or the modal realization")
    return state_rows, out_row


def _quantized(rows, out_row, S: dict, nk: int):
    """(Aq, Bq, Cq, Dq) in SI that integer rows realize: coef_int * 2**(frac_src - F_group)."""
    srcs = [f"x{j}" for j in range(nk)] + list(UPPER_INPUTS)
    idx = {s: j for j, s in enumerate(srcs)}

    def vec(r: Row) -> np.ndarray:
        v = np.zeros(len(srcs))
        for c, s, _, F in r.all_terms:
            v[idx[s]] += c * 2.0 ** (S[s].frac - F)
        return v
    M = np.array([vec(r) for r in rows]).reshape(nk, len(srcs))
    for i, r in enumerate(rows):
        if r.delta:
            M[i, i] += 1.0
    o = vec(out_row)
    return M[:, :nk], M[:, nk:], o[None, :nk], o[None, nk:]


def _error_parts(A, B, C, D, rows, out_row, S: dict, ranges: Ranges, states=None,
                 tol: float = 1e-6) -> dict:
    """l1 bounds (A) of the i_ref error of integer rows against the float controller.

    Error system, state xi = x_q + w - x (real units; w the rounding residual of each state row,
    |w_i| <= half an LSB of x_i): xi+ = Aq xi + (K - Aq) w + (Aq - A) x + (Bq - B) y + Bq d + g,
    i_ref error = Cq (xi - w) + (Cq - C) x + (Dq - D) y + Dq d + g_o - w_o, with K = diag(error
    feedback of row i), |d_j| <= half an LSB of input j, |g_i| <= half of 2**-F_i (rounding of a
    fine input group), g_o, w_o the same for the output row. The bound is the l1 gain of that
    system times those amplitudes (x from the reference x+ = A x + B y, |y_j| <= range j).
    ``states``: only the errors of those states (a block: they read no other state) and no direct
    terms; None: the whole system. ``tol``: relative accuracy of the l1 sums
    (:func:`l1_gains`; their rigorous tail is included, so any tol gives an upper bound).
    Returns {"total", "direct"} (A).
    """
    nk = A.shape[0]
    Aq, Bq, Cq, Dq = _quantized(rows, out_row, S, nk)
    half = lambda s: 0.5 * S[s].resolution  # noqa: E731
    R = np.array([ranges.stroke, ranges.body_velocity])
    hy = np.array([half("stroke"), half("body_velocity")])
    ho = half("i_ref") + (0.5 * 2.0 ** -out_row.acc_frac if out_row.fine_terms else 0.0)
    direct = float(np.abs(Dq - D)[0] @ R + np.abs(Dq)[0] @ hy + ho)
    ix = list(range(nk)) if states is None else list(states)
    n = len(ix)
    sub = np.ix_(ix, ix)
    A_, Aq_ = A[sub], Aq[sub]
    B_, Bq_ = B[ix], Bq[ix]
    C_, Cq_ = C[:, ix], Cq[:, ix]
    K = np.diag([1.0 if rows[i].ef else 0.0 for i in ix])
    hx = np.array([half(f"x{i}") for i in ix])
    gx = np.array([0.5 * 2.0 ** -rows[i].acc_frac if rows[i].fine_terms else 0.0 for i in ix])
    Z = np.zeros
    Aa = np.block([[A_, Z((n, n))], [Aq_ - A_, Aq_]])
    Ba = np.block([[B_, Z((n, 2)), Z((n, n)), Z((n, n))], [Bq_ - B_, Bq_, K - Aq_, np.eye(n)]])
    Ca = np.hstack([Cq_ - C_, Cq_])
    Da = np.hstack([Z((1, 2)), Z((1, 2)), -Cq_, Z((1, n))])
    if states is None:
        Da[:, :2], Da[:, 2:4] = Dq - D, Dq
    amp = np.concatenate([R, hy, hx, gx])
    _, Go = l1_gains(Aa, Ba, Ca, Da, tol=tol)
    total = float(Go[0] @ amp) + (ho if states is None else 0.0)
    return {"total": total, "direct": direct}


# extra Cortex-M0 instructions per state row, measured on S1's upper step (bench/codegen_targets.py:
# ef +4, split+ef +5, delta+ef +23 -- gcc expands the larger, finely scaled delta coefficients into
# long shift-and-add chains; wide: the split 32 x 32 products, ~35 per term)
LEVEL_COST = {"plain": 0, "split": 3, "ef": 4, "split+ef": 5, "delta+ef": 23, "delta+split+ef": 25,
              "wide+split": 120, "wide+split+ef": 125}


def _choose_levels(A, B, C, D, S: dict, ranges: Ranges, word: int, acc: int, blocks, precision: str,
                   target: float) -> tuple:
    """The cheapest assignment of :data:`ARITH_LEVELS` to the blocks (cost :data:`LEVEL_COST`,
    roughly instructions per state row on a Cortex-M0) whose error shares (l1 bound of each
    block's errors, :func:`_error_parts`, the other blocks exact) plus the direct part sum to at
    most ``target``, or (for up to two assignments whose sum is within 1.25 x target) whose joint
    bound does; where none does, the assignment with the smallest sum. Blocks are
    independent (a row of one block reads no state of another), so the sum is a rigorous bound
    and each share is computed once per level. A block's levels are tried cheapest first, and no
    further once its share is negligible (1 % of the target)."""
    import itertools
    allowed = [L for L in ARITH_LEVELS if word == 16 or "wide" not in L]
    base = ["plain"] * len(blocks)

    def part(levels, blk):
        S2 = dict(S)
        rows, out = _upper_rows(A, B, C, D, S2, word, acc, blocks, levels, precision)
        try:
            return _error_parts(A, B, C, D, rows, out, S2, ranges, blk, tol=1e-6)
        except VerificationError:       # the quantized block is not Schur stable
            return {"total": math.inf, "direct": math.inf}
    options = []
    direct = None
    for b, blk in enumerate(blocks):
        opts = []
        for L in allowed:
            if word == 16 and "wide" not in L and opts and opts[-1][1] > 50 * target:
                continue    # narrow arithmetic is far off for this block: only wide can help
            lv = list(base)
            lv[b] = L
            pr = part(lv, blk)
            if direct is None:
                direct = pr["direct"]
            opts.append((L, pr["total"]))
            if pr["total"] <= 0.01 * target:
                break
        options.append(opts)
    combos = sorted(itertools.product(*options),
                    key=lambda cb: (sum(LEVEL_COST[L] * len(blk) for (L, _), blk in zip(cb, blocks)),
                                    sum(c for _, c in cb)))
    joint_left = 2
    for cb in combos:           # cheapest first
        est = direct + sum(c for _, c in cb)
        if est <= target:
            return tuple(L for L, _ in cb)
        if est <= 1.25 * target and joint_left:
            # the sum of the shares ignores that the blocks' errors share inputs; the joint
            # bound of the whole realization (what is reported) may still meet the target
            joint_left -= 1
            lv = tuple(L for L, _ in cb)
            S2 = dict(S)
            rows, out = _upper_rows(A, B, C, D, S2, word, acc, blocks, lv, precision)
            if _error_parts(A, B, C, D, rows, out, S2, ranges)["total"] <= target:
                return lv
    return tuple(L for L, _ in min(combos, key=lambda cb: sum(c for _, c in cb)))


def _anti_windup_rows(dd, S: dict, state_rows, out_row, word: int, acc: int, i_max: float,
                      f_ea: int, e_meas_mul: int, precision: str) -> dict:
    """The fixed-point anti-windup correction (FixedPlan ``aw_*`` fields; adds signal "du_aw").

    du (A, format du_aw) is the difference of two i_ref-format integers (limited - unlimited
    accumulator, or clamped measured current - last i_ref), rounded to its own format: its range
    is the largest unlimited |i| the state and input formats allow (sum |C_j| full scale_j +
    sum |D_j| full scale_j) + i_max, at least 2 i_max. Each state i with L_i != 0 gets one row
    phi L_i du rounded to its format (:func:`_row`: the accumulator bound is proved as for the
    linear rows) and added to the new state with saturation (status OVERFLOW). The linear rows
    are not touched: an unsaturated step is bit for bit the one without anti-windup.
    """
    aw = getattr(dd, "anti_windup", None)
    if aw is None or not aw.active:
        return {}
    nk = len(state_rows)
    phi = float(dd.design.params.motor.phi)
    _, _, C, D = _upper_matrices(dd)
    fs = lambda name: 2.0 ** (S[name].bits - 1 - S[name].frac)  # noqa: E731
    i_bound = (sum(abs(C[0, j]) * fs(f"x{j}") for j in range(nk))
               + sum(abs(D[0, j]) * fs(n) for j, n in enumerate(UPPER_INPUTS)))
    du_bound = max(i_bound + i_max, 2.0 * i_max)
    f_ref = S["i_ref"].frac
    S["du_aw"] = _sig("du_aw", "A", word, du_bound, "anti-windup: limited - unlimited i_ref",
                      frac=min(_frac_for(du_bound, word), f_ref))
    rows = []
    for i in range(nk):
        Li = float(aw.L[i]) * phi
        if Li == 0.0:
            continue
        wide = state_rows[i].wide
        r, f = _row(f"x{i}", [Li], ["du_aw"], S, 32 if wide else word, 64 if wide else acc,
                    S[f"x{i}"].frac, wide=wide)
        if f != S[f"x{i}"].frac:
            raise VerificationError(f"--precision {precision}: the anti-windup gain of x{i} cannot reach "
                                    "the state format")
        rows.append((i, r))
    if rows and not any(r.wide for _, r in rows):
        # one rounding shift for every row (the smallest; the others' coefficients lose those
        # bits): the C then runs the rows as one loop with a constant shift (code size on the M0)
        sh = min(r.shift for _, r in rows)
        if sh >= 1:
            f_du = S["du_aw"].frac
            rows = [(i, Row(dst=r.dst, terms=((int(round(float(aw.L[i]) * phi * 2.0 ** (S[f"x{i}"].frac + sh - f_du))),
                                               "du_aw", r.terms[0][2]),),
                            acc_frac=S[f"x{i}"].frac + sh, shift=sh))
                    for i, r in rows]
            rows = [(i, r) for i, r in rows if r.terms[0][0] != 0]
    return {"aw_rows": tuple(rows), "aw_du_shift": f_ref - S["du_aw"].frac,
            "aw_applied_shift": f_ea - S["du_aw"].frac, "aw_iref_shift": f_ea - f_ref,
            "aw_i_max_meas_q": min(int(round(i_max * 2.0 ** S["i_meas"].frac)), (1 << (word - 1)) - 1)}


def plan_fixed(dd, precision: str, *, ranges: Ranges | None = None, tighten: str = "none",
               margin: float = 2.0, check: bool = True, arithmetic: str = "auto",
               target_rel: float | None = None) -> FixedPlan:
    """Choose every Q format and quantize every coefficient of the emitted design.

    Parameters
    ----------
    dd : discrete design as emitted (attributes Ad, Bd, Cd, Dd (SI, force N out), ts_upper,
        ts_lower, current_loop, design, optionally ranges), e.g. :func:`codegen.emit.discrete_design`.
    precision : "fixed16" or "fixed32".
    ranges : default :meth:`Ranges.for_design`.
    tighten : "none" (guaranteed l1 state ranges) or "simulated" (min(l1, margin x peak along the
        float closed loop on the bump and the class-C road)).
    margin : factor (>= 1) on the simulated peaks.
    check : run :func:`check_quantized` and refuse (VerificationError, exit 2) an unstable result.
    arithmetic : "auto" (each block of the realization gets the cheapest arithmetic of
        :data:`ARITH_LEVELS` whose error share meets the target) or "plain" (every block in plain
        word arithmetic: the coarser, cheaper setting).
    target_rel : target of the guaranteed i_ref error bound as a fraction of i_max (default
        :data:`TARGET_REL` of the precision: 1 % for fixed16, 1e-4 for fixed32).
    """
    if precision not in PRECISIONS:
        raise ConfigError("--precision", precision, "allowed one of " + ", ".join(PRECISIONS))
    if tighten not in TIGHTEN:
        raise ConfigError("tighten", tighten, "allowed one of " + ", ".join(TIGHTEN))
    if arithmetic not in ARITHMETIC:
        raise ConfigError("arithmetic", arithmetic, "allowed one of " + ", ".join(ARITHMETIC))
    if target_rel is not None and (isinstance(target_rel, bool) or not isinstance(target_rel, (int, float))
                                   or not (math.isfinite(target_rel) and target_rel > 0)):
        raise ConfigError("target_rel", target_rel, "allowed a positive, finite number")
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not (math.isfinite(margin) and margin >= 1):
        raise ConfigError("margin", margin, "allowed a finite number >= 1")
    ranges = ranges or Ranges.for_design(dd)
    word = 16 if precision == "fixed16" else 32
    acc = 2 * word
    A, B, C, D = _upper_matrices(dd)
    nk = A.shape[0]
    R = np.array([ranges.stroke, ranges.body_velocity])
    aw = getattr(dd, "anti_windup", None)
    aw_bound = aw.state_bound if aw is not None and aw.active and aw.state_bound is not None else None
    try:
        Gx, _ = l1_gains(A, B, C, D)
        xb_l1 = Gx @ R
    except VerificationError:
        if aw_bound is None:
            raise
        xb_l1 = None        # open-loop-unstable controller: only the conditioned bound exists
    if aw_bound is not None:
        # with the anti-windup the state follows (Ad - L Cd) xi + (Bd - L Dd) y + L u_applied in
        # every regime: its l1 bound is the guarantee; the format also keeps the linear bound's
        # range (max of the two), so that the unsaturated arithmetic is that of the plain controller
        xb_aw = np.asarray(aw_bound, float)
        xb_l1 = xb_aw if xb_l1 is None else np.maximum(xb_l1, xb_aw)
    sim = simulated_peaks(dd) if tighten == "simulated" else None

    S: dict[str, Signal] = {}
    S["stroke"] = _sig("stroke", "m", word, ranges.stroke, "plausibility range")
    S["body_velocity"] = _sig("body_velocity", "m/s", word, ranges.body_velocity, "plausibility range")
    for i in range(nk):
        b, src = float(xb_l1[i]), "l1 guarantee" + (" (with anti-windup)" if aw_bound is not None else "")
        if sim is not None and margin * sim["x"][i] < b:
            b, src = margin * float(sim["x"][i]), f"simulated peak x {margin:g}"
        S[f"x{i}"] = _sig(f"x{i}", "-", word, b, src, l1=xb_l1[i],
                          sim=None if sim is None else sim["x"][i])
    i_max = float(dd.current_loop.i_max)
    S["i_ref"] = _sig("i_ref", "A", word, i_max, "limit i_max")
    S["i_meas"] = _sig("i_meas", "A", word, ranges.current, "plausibility range")
    blocks = state_blocks(A)
    if arithmetic == "plain":
        levels = tuple("plain" for _ in blocks)
    else:
        levels = _choose_levels(A, B, C, D, S, ranges, word, acc, blocks, precision,
                                _target_A(precision, i_max, target_rel))
    state_rows, out_row = _upper_rows(A, B, C, D, S, word, acc, blocks, levels, precision)
    i_max_q = int(round(i_max * 2.0 ** S["i_ref"].frac))
    lim = lambda name: min(int(round(getattr(ranges, name) * 2.0 ** S[name].frac)), (1 << (word - 1)) - 1)  # noqa: E731

    # ---- current loop ---------------------------------------------------------------------
    cl = dd.current_loop
    k1, k2 = (float(v) for v in cl.Kd)
    u_max = float(cl.u_max)
    S["u"] = _sig("u", "V", word, ranges.voltage, "2 x supply (U is clamped to the supply)")
    sigma_bound = (u_max + abs(k1) * ranges.current) / abs(k2) * 1.25
    S["sigma"] = _sig("sigma", "A s", 32, 2 * sigma_bound, "(U_max + k1 I_range) / k2 x 1.25 x 2")
    narrow = 16 if word == 16 else 0
    S["sigma_n"] = Signal("sigma_n", "A s", f"int{word}_t", S["sigma"].frac - narrow, S["sigma"].bound,
                          "sigma rounded to the word for the gain product")
    u_row, f_u = _row("u_unsat", [-k1, -k2], ["i_meas", "sigma_n"], S, word, acc, S["u"].frac)
    if f_u != S["u"].frac or u_row.shift < 1:
        raise VerificationError(f"--precision {precision}: the current-loop gains do not fit the "
                                "voltage format with a guard bit")
    u_max_q = int(round(u_max * 2.0 ** S["u"].frac))
    S["e"] = _sig("e", "A", word, ranges.current + i_max, "i_meas - i_ref (I_range + i_max)")
    f_ea = max(S["i_meas"].frac, S["i_ref"].frac)
    e_meas_mul, e_ref_mul = 1 << (f_ea - S["i_meas"].frac), 1 << (f_ea - S["i_ref"].frac)
    e_shift = f_ea - S["e"].frac
    du_bound = abs(k1) * ranges.current + abs(k2) * sigma_bound + u_max
    S["du"] = _sig("du", "V", word, du_bound, "k1 I_range + k2 sigma_max + U_max (U_unsat - U)",
                   frac=min(_frac_for(du_bound, word), S["u"].frac))
    du_shift = S["u"].frac - S["du"].frac
    ts = float(cl.ts)
    kaw = float(cl.kaw_d) if cl.anti_windup == "back-calculation" else 0.0
    if cl.anti_windup == "clamping":
        raise ConfigError("current_loop.anti_windup", cl.anti_windup,
                          "fixed point implements back-calculation or none")
    sig_row, f_s = _row("sigma_inc", [ts, ts * kaw] if kaw else [ts], ["e", "du"] if kaw else ["e"],
                        S, word, acc, S["sigma"].frac)
    if f_s != S["sigma"].frac:
        raise VerificationError(f"--precision {precision}: the integrator increment cannot reach "
                                "the sigma format")
    sigma_max_q = int(round(sigma_bound * 2.0 ** S["sigma"].frac))
    amax = (1 << (acc - 1)) - 1
    inc_max = ((sum(abs(c) for c, _, _ in sig_row.terms) * (1 << (word - 1))
                + ((1 << (sig_row.shift - 1)) if sig_row.shift else 0)) >> sig_row.shift) + 1
    e_acc_max = (1 << (word - 1)) * (e_meas_mul + e_ref_mul) + (1 << max(e_shift - 1, 0))
    for what, v in (("sigma + increment", sigma_max_q + inc_max),
                    ("sigma narrowing", sigma_max_q + (1 << max(narrow - 1, 0))),
                    ("current error", e_acc_max), ("sigma (int32)", sigma_max_q + amax - (1 << 31) + 1)):
        if v > amax:
            raise VerificationError(f"--precision {precision}: {what} could overflow the accumulator")
    aw_part = _anti_windup_rows(dd, S, state_rows, out_row, word, acc, i_max, f_ea, e_meas_mul, precision)
    notes = [
        "integer q stands for q * 2^-frac; Qm.n with m = word - 1 - n (m may be negative)",
        "upper-state ranges: " + ("l1 (peak-to-peak) guarantee for inputs within the plausibility "
                                  "ranges (inputs beyond them are rejected: status RANGE)"
                                  if tighten == "none" else
                                  f"min(l1 guarantee, {margin:g} x simulated peak on bump and class-C road)"),
        "i_ref is formed directly from the accumulator and clamped to +/- i_max (status SATURATED)",
        "current-loop sigma is int32 for both word lengths" + (
            "; the gain product uses sigma rounded to int16" if narrow else ""),
    ]
    plan = FixedPlan(precision=precision, word=word, acc=acc, nk=nk, ts_upper=float(dd.ts_upper),
                     ts_lower=ts, ranges=ranges, signals=S, stroke_lim_q=lim("stroke"),
                     body_velocity_lim_q=lim("body_velocity"), upper_output_row=out_row,
                     upper_state_rows=tuple(state_rows), i_max_q=i_max_q,
                     blocks=tuple(tuple(b) for b in blocks), block_levels=tuple(levels),
                     target_rel=TARGET_REL[precision] if target_rel is None else float(target_rel),
                     arithmetic=arithmetic,
                     i_meas_lim_q=min(int(round(ranges.current * 2.0 ** S["i_meas"].frac)), (1 << (word - 1)) - 1),
                     sigma_narrow_shift=narrow, cl_u_row=u_row, u_max_q=u_max_q,
                     e_meas_mul=e_meas_mul, e_ref_mul=e_ref_mul, e_shift=e_shift, du_shift=du_shift,
                     cl_sigma_row=sig_row, sigma_max_q=sigma_max_q, anti_windup=cl.anti_windup,
                     notes=tuple(notes), **aw_part)
    if check:
        chk = check_quantized(dd, plan)
        plan.checks.update(chk)
        if not chk["stable"]:
            raise VerificationError(
                f"--precision {precision}: the quantized closed loop is unstable (max |z| = "
                f"{chk['closed_loop_max_abs_pole_quantized']:.6f} upper loop, "
                f"{chk['current_loop_max_abs_pole_quantized']:.6f} current loop); use a longer word")
    return plan


# ---------------------------------------------------------------------------------------------
# the quantized design: effective coefficients, poles, margins, norms
# ---------------------------------------------------------------------------------------------

def quantized_upper(plan: FixedPlan) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, Bd, Cd, Dd) the integer code realizes, in SI (state in real units, output in A):
    coefficient_int * 2**(frac_src - F) with F the scaling of the term's group."""
    return _quantized(plan.upper_state_rows, plan.upper_output_row, plan.signals, plan.nk)


def quantized_current_gains(plan: FixedPlan) -> tuple[float, float, float, float]:
    """(k1, k2, ts, ts kaw) the integer current loop realizes (SI)."""
    s = plan.signals
    u = {src: c * 2.0 ** (s[src].frac - plan.cl_u_row.acc_frac) for c, src, _ in plan.cl_u_row.terms}
    inc = {src: c * 2.0 ** (s[src].frac - plan.cl_sigma_row.acc_frac) for c, src, _ in plan.cl_sigma_row.terms}
    return -u.get("i_meas", 0.0), -u.get("sigma_n", 0.0), inc.get("e", 0.0), inc.get("du", 0.0)


def i_ref_error_bound(dd, plan: FixedPlan) -> float:
    """Guaranteed bound (A) on |i_ref(integer C) - i_ref(float controller)| for every input
    sequence within the plausibility ranges, fed as SI values and quantized to the input formats.

    The l1 gain of the quantization-error system of the realized structure (coefficient
    quantization, input quantization, state rounding with or without error feedback, rounding of
    the fine input groups and of i_ref; :func:`_error_parts`) times those errors' amplitudes; the
    i_max clamp is 1-Lipschitz, so it holds after the clamp too. Assumes no state saturates
    (true for the l1 ranges). Covers the upper controller's linear arithmetic: along a sequence on
    which i_ref is never limited (the anti-windup rows never run); while limited both controllers
    follow their conditioned dynamics (docs/design-notes.md#upper-anti-windup). The current loop
    is compared in closed loop.
    """
    A, B, C, D = _upper_matrices(dd)
    return _error_parts(A, B, C, D, plan.upper_state_rows, plan.upper_output_row, plan.signals,
                        plan.ranges)["total"]


def check_quantized(dd, plan: FixedPlan) -> dict:
    """Poles, stability margin and H-infinity norm of the quantized vs the float design.

    Upper loop: ZOH-sampled generalized plant with an ideal current loop (force = phi i_ref, no
    clamp), :func:`codegen.discretize.discrete_closed_loop`; norm from held road velocity to the
    performance output by :func:`codegen.discretize.dhinf_norm`. Current loop: the exact motor
    discretization (ad, bd) with the effective integer gains.
    """
    from ..discretize import dhinf_norm, discrete_closed_loop
    from ..plant import plant
    params = dd.design.params
    phi = params.motor.phi
    p = plant(params, dd.design.scheme)
    ts = float(dd.ts_upper)
    out: dict = {}
    mats = {"float": _upper_matrices(dd), "quantized": quantized_upper(plan)}
    for tag, (a, b, c, d) in mats.items():
        cl_ = discrete_closed_loop(p, a, b, phi * c, phi * d, ts)
        rho = float(np.max(np.abs(np.linalg.eigvals(cl_.A))))
        out[f"controller_poles_{tag}"] = [[float(z.real), float(z.imag)] for z in
                                          sorted(np.linalg.eigvals(a), key=lambda z: (z.real, z.imag))]
        out[f"closed_loop_max_abs_pole_{tag}"] = rho
        out[f"hinf_norm_{tag}"] = dhinf_norm(cl_.A, cl_.Bw, cl_.Cz, cl_.Dz)[0] if rho < 1 else math.inf
    out["closed_loop_stability_margin_quantized"] = 1.0 - out["closed_loop_max_abs_pole_quantized"]
    out["closed_loop_stability_margin_float"] = 1.0 - out["closed_loop_max_abs_pole_float"]
    out["hinf_norm_ratio"] = out["hinf_norm_quantized"] / out["hinf_norm_float"]
    cl = dd.current_loop
    for tag, (k1, k2, tse) in {"float": (cl.Kd[0], cl.Kd[1], cl.ts),
                               "quantized": quantized_current_gains(plan)[:3]}.items():
        Acl = np.array([[cl.ad - cl.bd * k1, -cl.bd * k2], [tse, 1.0]])
        out[f"current_loop_max_abs_pole_{tag}"] = float(np.max(np.abs(np.linalg.eigvals(Acl))))
    out["stable"] = bool(out["closed_loop_max_abs_pole_quantized"] < 1
                         and out["current_loop_max_abs_pole_quantized"] < 1)
    if np.max(np.abs(np.linalg.eigvals(mats["quantized"][0]))) < 1:
        out["i_ref_error_bound_A"] = i_ref_error_bound(dd, plan)
        out["i_ref_error_bound_note"] = ("guaranteed |i_ref(C) - i_ref(float)| for every input "
                                         "sequence within the plausibility ranges (l1 gain of the "
                                         "quantization-error system)")
        # a guarantee looser than the current limit says nothing: flag the word length
        i_max = dd.current_loop.i_max
        out["i_ref_error_bound_meaningful"] = bool(out["i_ref_error_bound_A"] < i_max)
        target = plan.target_rel * i_max
        out["i_ref_error_bound_target_A"] = target
        out["i_ref_error_bound_met"] = bool(out["i_ref_error_bound_A"] <= target)
        out["arithmetic"] = {f"x{b[0]}..x{b[-1]}" if len(b) > 1 else f"x{b[0]}": L
                             for b, L in zip(plan.blocks, plan.block_levels)}
        if not out["i_ref_error_bound_meaningful"]:
            out["warning"] = (f"the guaranteed i_ref error ({out['i_ref_error_bound_A']:.3g} A) exceeds "
                              f"i_max ({i_max:.3g} A): coefficients or states are too coarse at "
                              f"{plan.precision} for this realization; prefer fixed32")
        elif not out["i_ref_error_bound_met"]:
            out["warning"] = (f"the guaranteed i_ref error ({out['i_ref_error_bound_A']:.3g} A) exceeds "
                              f"the {plan.precision} target {plan.target_rel:g} x i_max ({target:.3g} A) "
                              + ("with plain word arithmetic (arithmetic=plain)" if plan.arithmetic == "plain"
                                 else "with the finest arithmetic available for this realization"))
    return out


# ---------------------------------------------------------------------------------------------
# simulated ranges (codegen.simulate, the project's simulator)
# ---------------------------------------------------------------------------------------------

def _float_controllers(dd):
    from ..discretize import DiscreteStateSpace
    from ..simulate import DiscreteLower, DiscreteUpper
    params = dd.design.params
    dss = DiscreteStateSpace(np.asarray(dd.Ad), np.asarray(dd.Bd), np.asarray(dd.Cd),
                             np.asarray(dd.Dd), float(dd.ts_upper))
    return DiscreteUpper(dss, params), DiscreteLower(dd.current_loop)


def _roads(params, road_s: float):
    from .. import road
    return (road.bump(params), road.iso8608(params.road.iso_class, params.road.speed_kmh, road_s,
                                             params.road.seed))


def simulated_peaks(dd, road_s: float = 10.0) -> dict:
    """Peaks of the upper states along the float closed loop on the bump and ``road_s`` s of the
    configured ISO road (the controller's inputs taken at the upper instants)."""
    from ..simulate import simulate
    A, B, C, D = _upper_matrices(dd)
    params = dd.design.params
    peaks = np.zeros(A.shape[0])
    ratio = int(round(dd.ts_upper / dd.ts_lower))
    for rd in _roads(params, road_s):
        up, lo = _float_controllers(dd)
        r = simulate(params, rd, up, lo)
        ys = r.states[:-1:ratio * r.substeps, :2]
        x = np.zeros(A.shape[0])
        for y in ys:
            x = A @ x + B @ y
            peaks = np.maximum(peaks, np.abs(x))
    return {"x": peaks}

