"""Bit-true Python models of the emitted fixed-point C (:class:`FixedUpper`,
:class:`FixedCurrentLoop`, :class:`FixedTwoLayer`), operation by operation, and the closed-loop
deviation of those models from the float controller (:func:`closed_loop_deviation`).

The models take the :class:`~codegen.fixedpoint.plan.FixedPlan` the C is rendered from and also
speak the simulator's controller protocol in SI units (:mod:`codegen.simulate`). Arithmetic policy:
:mod:`codegen.fixedpoint.plan`.
"""

from __future__ import annotations

import math

from .plan import (STATUS_NONFINITE, STATUS_OVERFLOW, STATUS_RANGE, STATUS_SATURATED, FixedPlan,
                   _float_controllers, _roads)


# ---------------------------------------------------------------------------------------------
# bit-true model (Python ints) of the emitted C
# ---------------------------------------------------------------------------------------------

def _rsr(v: int, s: int) -> int:
    """Round-half-up right shift, as the C: (v + 2**(s-1)) >> s (Python >> is arithmetic)."""
    return (v + (1 << (s - 1))) >> s if s > 0 else v


def _fits(v: int, bits: int, what: str) -> int:
    if not -(1 << (bits - 1)) <= v <= (1 << (bits - 1)) - 1:
        raise OverflowError(f"{what} = {v} overflows int{bits}")
    return v


def _clamp(v: int, lo: int, hi: int) -> int:
    return hi if v > hi else lo if v < lo else v


def quantize(value: float, frac: int, bits: int) -> int:
    """SI -> integer as the optional conversion file does: round half away from zero, saturate,
    NaN -> 0."""
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    if value != value:
        return 0
    v = value * 2.0 ** frac
    if v >= hi:
        return hi
    if v <= lo:
        return lo
    return int(v + 0.5) if v >= 0 else -int(-v + 0.5)


class FixedUpper:
    """Bit-true model of ``<prefix>_upper_step``; also the simulator's upper protocol in SI.

    ``step_int(stroke_q, body_velocity_q) -> i_ref_q`` performs exactly the emitted integer
    operations (and raises OverflowError if any intermediate left its C type: the proof the C
    cannot overflow, checked on every sample); ``status``/``faults`` as in the C.
    ``step(y) -> i_ref (A)`` converts like the SI file (a non-finite input: 0 A, NONFINITE).
    """

    def __init__(self, plan: FixedPlan):
        self.plan = plan
        self.ts = plan.ts_upper
        nk = plan.nk
        idx = {f"x{j}": j for j in range(nk)}
        idx.update({"stroke": nk, "body_velocity": nk + 1})
        comp = lambda r: (tuple((c, idx[s]) for c, s, _ in r.terms),  # noqa: E731
                          tuple((c, idx[s]) for c, s, _ in r.fine_terms), r.fine_shift, r.shift,
                          r.ef, r.delta, 2 * plan.acc if (r.wide and plan.word == 16) else plan.acc,
                          32 if r.wide else plan.word)
        self._out = comp(plan.upper_output_row)
        self._rows = tuple(comp(r) for r in plan.upper_state_rows)
        self._aw = tuple((i, r.terms[0][0], r.shift, 2 * plan.acc if (r.wide and plan.word == 16) else plan.acc,
                          32 if r.wide else plan.word) for i, r in plan.aw_rows)
        self._fm = plan.signals["i_meas"].frac
        self._fy = (plan.signals["stroke"].frac, plan.signals["body_velocity"].frac)
        self._fi = plan.signals["i_ref"].frac
        self.reset()

    def reset(self) -> None:
        self.x = [0] * self.plan.nk
        self.er = [0] * self.plan.nk      # error-feedback residues (0 where a row has none)
        self.status = 0
        self.faults = 0
        self.i_last = 0                   # the last i_ref (i_ref format): the anti-windup's reference

    def _correct(self, du: int) -> int:
        """Add the anti-windup rows round_shift(c_i du) to the states (saturated: OVERFLOW)."""
        status = 0
        x = list(self.x)
        for i, c, shift, bits, word in self._aw:
            v = _fits(_rsr(_fits(c * du, bits, "anti-windup product"), shift), bits, "anti-windup rounding")
            v = _fits(v + x[i], bits, "anti-windup sum")
            lo, hi = -(1 << (word - 1)), (1 << (word - 1)) - 1
            if v > hi or v < lo:
                v = _clamp(v, lo, hi)
                status |= STATUS_OVERFLOW
            x[i] = v
        self.x = x
        return status

    def applied_int(self, i_meas: int) -> None:
        """``<prefix>_upper_applied``: the measured current (i_meas format) applied in the last period."""
        p = self.plan
        if not self._aw or not -p.i_meas_lim_q <= i_meas <= p.i_meas_lim_q:
            return
        im = _clamp(i_meas, -p.aw_i_max_meas_q, p.aw_i_max_meas_q)
        d = _fits(im * p.e_meas_mul - self.i_last * p.e_ref_mul, p.acc, "applied difference")
        du = _clamp(_rsr(d, p.aw_applied_shift), p.wmin, p.wmax)
        if du != 0:
            st = self._correct(du)
            self.i_last = _clamp(_rsr(im * p.e_meas_mul, p.aw_iref_shift), -p.i_max_q, p.i_max_q)
            self.status |= st
            self.faults |= st

    def applied(self, i_applied: float) -> None:
        """SI protocol of :meth:`applied_int` (A; non-finite: ignored)."""
        if math.isfinite(i_applied):
            self.applied_int(quantize(float(i_applied), self._fm, self.plan.word))

    @staticmethod
    def _sum(terms, v, bits: int) -> int:
        acc = 0
        for c, j in terms:
            acc = _fits(acc + c * v[j], bits, "accumulator")
        return acc

    def _acc(self, row, v, i=None) -> tuple[int, int]:
        """The row's accumulator before the final rounding (main group + rounded fine group +
        error-feedback residue) and the rounded value: (acc, round_shift(acc))."""
        terms, fine, fshift, shift, ef, _, bits, _ = row
        acc = self._sum(terms, v, bits)
        if fine:
            f = self._sum(fine, v, bits)
            _fits(f + (1 << (fshift - 1)), bits, "fine group rounding")
            acc = _fits(acc + _rsr(f, fshift), bits, "accumulator")
        if ef:
            acc = _fits(acc + self.er[i], bits, "accumulator")
        return acc, _fits(_rsr(acc, shift), bits, "rounded accumulator")

    def step_int(self, stroke: int, body_velocity: int) -> int:
        p = self.plan
        _fits(stroke, p.word, "stroke")
        _fits(body_velocity, p.word, "body_velocity")
        if not (-p.stroke_lim_q <= stroke <= p.stroke_lim_q
                and -p.body_velocity_lim_q <= body_velocity <= p.body_velocity_lim_q):
            self.status = STATUS_RANGE
            self.faults |= self.status
            self.i_last = 0
            return 0
        status = 0
        v = self.x + [stroke, body_velocity]
        _, a = self._acc(self._out, v)
        a_unlimited = a
        if a > p.i_max_q or a < -p.i_max_q:
            a = _clamp(a, -p.i_max_q, p.i_max_q)
            status |= STATUS_SATURATED
        xn, en = [], []
        for i, row in enumerate(self._rows):
            _, _, _, shift, ef, delta, bits, word = row
            acc, s = self._acc(row, v, i)
            e = _fits(acc - s * (1 << shift), 32, "residue") if ef else 0
            if delta:
                s = _fits(s + self.x[i], bits, "delta sum")
            lo, hi = -(1 << (word - 1)), (1 << (word - 1)) - 1
            if s > hi or s < lo:
                s = _clamp(s, lo, hi)
                status |= STATUS_OVERFLOW
                e = 0
            xn.append(s)
            en.append(e)
        self.x = xn
        self.er = en
        if self._aw and (status & STATUS_SATURATED):
            du = _clamp(_rsr(a - a_unlimited, p.aw_du_shift), p.wmin, p.wmax)
            if du != 0:
                status |= self._correct(du)
        self.i_last = a
        self.status = status
        self.faults |= status
        return a

    def step(self, y) -> float:
        s, v = float(y[0]), float(y[1])
        if not (math.isfinite(s) and math.isfinite(v)):
            self.status = STATUS_NONFINITE
            self.faults |= self.status
            return 0.0
        w = self.plan.word
        return self.step_int(quantize(s, self._fy[0], w), quantize(v, self._fy[1], w)) * 2.0 ** -self._fi


class FixedCurrentLoop:
    """Bit-true model of ``<prefix>_current_step``; SI protocol ``step(i_ref, i_meas) -> U (V)``."""

    def __init__(self, plan: FixedPlan):
        self.plan = plan
        self.ts = plan.ts_lower
        self._fr = plan.signals["i_ref"].frac
        self._fm = plan.signals["i_meas"].frac
        self._fu = plan.signals["u"].frac
        self.reset()

    def reset(self) -> None:
        self.sigma = 0
        self.status = 0
        self.faults = 0

    def step_int(self, i_ref: int, i_meas: int) -> int:
        p = self.plan
        W, ACC = p.word, p.acc
        _fits(i_ref, W, "i_ref")
        _fits(i_meas, W, "i_meas")
        if not -p.i_meas_lim_q <= i_meas <= p.i_meas_lim_q:
            self.status = STATUS_RANGE
            self.faults |= self.status
            return 0
        status = 0
        i_ref = _clamp(i_ref, -p.i_max_q, p.i_max_q)   # defence in depth, as the float C
        sn = self.sigma
        if p.sigma_narrow_shift:
            sn = _clamp(_rsr(sn, p.sigma_narrow_shift), p.wmin, p.wmax)
        vals = {"i_meas": i_meas, "sigma_n": sn}
        acc = 0
        for c, s, _ in p.cl_u_row.terms:
            acc = _fits(acc + c * vals[s], ACC, "accumulator")
        uu = _fits(_rsr(acc, p.cl_u_row.shift), ACC, "U_unsat")
        u = _clamp(uu, -p.u_max_q, p.u_max_q)
        if u != uu:
            status |= STATUS_SATURATED
        e_acc = _fits(i_meas * p.e_meas_mul - i_ref * p.e_ref_mul, ACC, "current error")
        e = _clamp(_rsr(e_acc, p.e_shift), p.wmin, p.wmax)
        du = _clamp(_rsr(_fits(uu - u, ACC, "U_unsat - U"), p.du_shift), p.wmin, p.wmax)
        vals = {"e": e, "du": du}
        acc = 0
        for c, s, _ in p.cl_sigma_row.terms:
            acc = _fits(acc + c * vals[s], ACC, "accumulator")
        inc = _rsr(acc, p.cl_sigma_row.shift)
        self.sigma = _clamp(_fits(inc + self.sigma, ACC, "sigma + increment"), -p.sigma_max_q, p.sigma_max_q)
        self.status = status
        self.faults |= status
        return u

    def step(self, i_ref: float, i_meas: float) -> float:
        if not (math.isfinite(i_ref) and math.isfinite(i_meas)):
            self.status = STATUS_NONFINITE
            self.faults |= self.status
            return 0.0
        w = self.plan.word
        return self.step_int(quantize(float(i_ref), self._fr, w), quantize(float(i_meas), self._fm, w)) * 2.0 ** -self._fu


class FixedTwoLayer:
    """Bit-true model of ``<prefix>_ctrl_step``: the upper step every ``ratio`` current-loop samples
    (its i_ref held in between), then the current step."""

    def __init__(self, plan: FixedPlan):
        self.upper, self.current = FixedUpper(plan), FixedCurrentLoop(plan)
        self.ratio = plan.ratio
        self.reset()

    def reset(self) -> None:
        self.upper.reset()
        self.current.reset()
        self.i_ref = 0
        self.tick = 0
        self.supply_limited = False
        self.i_meas_last = 0

    def step_int(self, stroke: int, body_velocity: int, i_meas: int) -> int:
        if self.tick == 0:
            if self.supply_limited:      # the supply limited the last period (anti-windup)
                self.upper.applied_int(self.i_meas_last)
            self.supply_limited = False
            self.i_ref = self.upper.step_int(stroke, body_velocity)
        self.tick = self.tick + 1 if self.tick + 1 < self.ratio else 0
        u = self.current.step_int(self.i_ref, i_meas)
        if self.current.status & STATUS_SATURATED:
            self.supply_limited = True
        self.i_meas_last = i_meas
        return u



DEVIATION_MARGIN = 3.0
# floor of the reported (empirical) closed-loop deviation: peak metrics over a long road move by a
# few 1e-3 at fixed16 from the current loop and the input quantization, whatever the upper
# controller's arithmetic (60 s of class-C road: peak force 0.29 % with a 5 s measurement of 0.08 %)
DEVIATION_FLOOR = 5e-3
METRIC_KEYS = ("peak_body_acc", "rms_body_acc", "peak_stroke_ratio", "peak_tyre_load_ratio",
               "peak_force_ratio", "avg_power_regen_w")


def closed_loop_deviation(dd, plan: FixedPlan, road_s: float = 5.0) -> dict:
    """Relative deviation of the closed-loop metrics, bit-true integer controllers vs float, on the
    bump and ``road_s`` s of the configured ISO road (codegen.simulate / codegen.energy.metrics).

    Returns {road: {metric: {"float", "fixed", "rel"}}, "max_rel": largest |rel|}.
    """
    from ..energy import metrics
    from ..simulate import simulate
    params = dd.design.params
    out: dict = {}
    worst = 0.0
    for rd in _roads(params, road_s):
        up, lo = _float_controllers(dd)
        mf = metrics(simulate(params, rd, up, lo), params)
        mq = metrics(simulate(params, rd, FixedUpper(plan), FixedCurrentLoop(plan)), params)
        row = {}
        for k in METRIC_KEYS:
            a, b = float(mf[k]), float(mq[k])
            rel = (b - a) / abs(a) if a != 0 else 0.0
            worst = max(worst, abs(rel))
            row[k] = {"float": a, "fixed": b, "rel": rel}
        out[rd.name] = row
    out["max_rel"] = worst
    out["bound_rel"] = max(DEVIATION_MARGIN * worst, DEVIATION_FLOOR)
    out["bound_kind"] = "empirical (measured on two road stretches, not a proof)"
    out["note"] = (f"metrics of {plan.precision} (bit-true model) vs float along the bump and "
                   f"{road_s:g} s of the ISO road; bound_rel = max({DEVIATION_MARGIN:g} x max_rel, "
                   f"{DEVIATION_FLOOR:g}) is the deviation this word length is reported to stay "
                   "within on other stretches of road (margin for what 5 s did not excite)")
    return out

