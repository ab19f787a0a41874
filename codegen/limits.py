"""Performance limits: the best ISO 2631-1 W_k ride comfort that *any* controller can reach on the
design road under an RMS winding-voltage budget and a recovered-power demand
(docs/design-notes.md#comfort-limit).

Model (the physics, not a design model)
---------------------------------------
States x = [stroke (m), body velocity (m/s), tyre deflection (m), wheel velocity (m/s), I (A),
xw (8, the full ISO 2631-1 W_k filter on the body acceleration)]; input the winding voltage U (V):
L dI/dt = U - R I - phi v, force u = phi I, v = dxs - dxu; road velocity white with intensity q
(:func:`codegen.synthesis.comfort.road_intensity`). Without a voltage budget the input is the
current I itself (any current waveform, as an unbounded voltage would make it).

The bound (Lagrangian duality)
------------------------------
For every causal controller (linear or not, using the full state: it may know everything the
physics knows) whose closed loop is stationary with E[U^2] <= U_max^2 and recovered power
P = ku q / 2 - E[l] >= P_min (the exact power identity, l = cs v^2 + R I^2), and every
lambda, mu >= 0,

    E[a_wk^2] >= E[a_wk^2] + lambda (E[U^2] - U_max^2) + mu (E[l] - (ku q / 2 - P_min))
              >= J(lambda, mu) - lambda U_max^2 - mu (ku q / 2 - P_min) =: g(lambda, mu),

where J(lambda, mu) is the least long-run average of a_wk^2 + lambda U^2 + mu l over *all*
non-anticipating controllers: for a linear plant driven by white Gaussian noise with the full state
measured this is the LQR optimum q Bw' X Bw (X the stabilising ARE solution), attained by the
linear state feedback U = -K x (the stochastic linear optimal regulator, e.g. Kwakernaak & Sivan,
Linear Optimal Control Systems, 1972, ch. 3). The power identity itself (Ito's formula on the car's
stored energy; the road's power input ku q / 2 is the Ito term of the tyre spring) holds for every
non-anticipating controller. Any (lambda, mu) gives a valid bound; g is concave (an infimum of
affine functions) with gradient dg/dlambda = E_K[U^2] - U_max^2, dg/dmu = E_K[l] - (ku q / 2 - P_min)
for the LQR gain K at (lambda, mu) (the envelope theorem). The maximum is found by solving these
stationarity conditions in the log-multipliers: a 2-D hybrid Powell solve (:func:`_kkt_newton`),
with nested bracketing root searches (outer on mu, inner on lambda, brentq) as the fallback; an
inactive power demand (mu = 0) and an inactive voltage budget (lambda -> 0) are detected. At the
maximiser the active constraints hold with equality for the LQR controller, which therefore
*attains* the bound: there is no duality gap, and the bound is the exact optimum over all causal
controllers under these RMS constraints (the returned ``lqr`` metrics show it to the root-finder's
tolerance).

What is rigorous and what is assumed: see docs/design-notes.md#comfort-limit. In short, the bound
holds for the stationary process of this model over every causal controller; a *peak* voltage
limit |U| <= U_s implies E[U^2] <= U_s^2 (so U_max = the supply bounds every controller that never
exceeds it); a saturation *fraction* f maps to U_max = :func:`saturation_rms` (U_s, f) only for a
Gaussian voltage, i.e. a linear controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla
from scipy.optimize import brentq

from .errors import ConfigError, VerificationError
from .params import Params
from .plant import quarter_car
from .synthesis import h2
from .synthesis.verify import gramian  # the stationary covariance of x' = A x + Bw w, w unit-intensity white

STATE_NAMES = ("stroke", "body_velocity", "tyre_deflection", "wheel_velocity", "current") + tuple(
    f"wk_{i}" for i in range(1, 9))
ROOT_XTOL = 1e-9      # brentq tolerance on log(multiplier): the bound is flat (second order) there
BRACKET_STEP = 0.25   # first bracket step in log(multiplier) (warm starts are close); doubled per step
KKT_RESIDUAL = 1e-9   # |log E[U^2] / U_max^2|, |log E[l] / l_max| accepted from the 2-D Newton solve
SLACK_REL = 1e-10     # a multiplier whose term is below this fraction of J counts as zero (inactive)
BRACKET_RETRIES = 10  # step halvings after an ARE failure before the search stops at the last good point
BRACKET_STEPS = 12    # steps searched on each side of the start: 0.25 (2^12 - 1) = 1024 in log, 445 decades


class LimitError(VerificationError):
    """The performance-limit computation failed (ARE without a stabilising solution, no bracket)."""


@dataclass(frozen=True)
class LimitModel:
    """x' = A x + B uin + Bw w (w unit-intensity white; Bw carries sqrt(q)), uin the voltage U (V) or
    the current I (A) (``input_name``). Outputs as (C, D) rows over (x, uin): ``wk`` (m/s^2),
    ``loss`` (2 rows, sqrt W: [sqrt(cs) v, sqrt(R) I]), ``v`` (m/s), ``I`` (A), ``stroke`` (m).
    ``T``: diagonal state scaling (short-circuit RMS of each state) used to condition the ARE."""

    A: np.ndarray
    B: np.ndarray
    Bw: np.ndarray
    rows: dict
    input_name: str
    power_input_w: float
    q: float
    T: np.ndarray


def limit_model(params: Params, input_name: str = "voltage") -> LimitModel:
    """The physical model of the module docstring; ``input_name`` "voltage" (U, 13 states) or
    "current" (I, 12 states: no motor electrics, for an unbounded voltage)."""
    from .synthesis.comfort import road_intensity, wk_state_space
    Ac, B1c, B2c = quarter_car(params)
    m, veh = params.motor, params.vehicle
    A_w, B_w, C_w, _ = wk_state_space(8)  # the full ISO 2631-1 W_k, balanced realisation, D = 0
    q = road_intensity(params)
    if input_name == "voltage":
        nc = 5
        Ap = np.zeros((5, 5))
        Ap[:4, :4] = Ac
        Ap[:4, 4] = B2c[:, 0] * m.phi
        Ap[4, 1], Ap[4, 3], Ap[4, 4] = -m.phi / m.inductance, m.phi / m.inductance, -m.resistance / m.inductance
        Bp = np.zeros((5, 1))
        Bp[4, 0] = 1.0 / m.inductance
        acc = (np.concatenate([Ac[1], [m.phi * B2c[1, 0]]]), 0.0)
        I_row = (np.eye(5)[4], 0.0)
    elif input_name == "current":
        nc = 4
        Ap, Bp = Ac, B2c * m.phi
        acc = (Ac[1], m.phi * B2c[1, 0])
        I_row = (np.zeros(4), 1.0)
    else:
        raise ValueError(f"input_name {input_name!r}")
    nw = A_w.shape[0]
    n = nc + nw
    A = np.zeros((n, n))
    A[:nc, :nc] = Ap
    A[nc:, :nc] = np.outer(B_w[:, 0], acc[0])
    A[nc:, nc:] = A_w
    B = np.vstack([Bp, B_w * acc[1]])
    Bw = np.zeros((n, 1))
    Bw[:4, 0] = B1c[:, 0] * math.sqrt(q)
    pad = lambda r: np.concatenate([r, np.zeros(n - r.size)])
    v = pad(np.array([0.0, 1.0, 0.0, -1.0]))
    rows = {
        "wk": (np.concatenate([np.zeros(nc), C_w[0]])[None, :], np.zeros((1, 1))),
        "v": (v[None, :], np.zeros((1, 1))),
        "I": (pad(I_row[0])[None, :], np.array([[I_row[1]]])),
        "stroke": (pad(np.array([1.0]))[None, :], np.zeros((1, 1))),
    }
    rows["loss"] = (np.vstack([math.sqrt(veh.cs) * rows["v"][0], math.sqrt(m.resistance) * rows["I"][0]]),
                    np.vstack([[0.0], math.sqrt(m.resistance) * rows["I"][1]]))
    # state scaling: RMS of each state with the winding shorted (U = 0) or I = 0: a stable loop
    S = gramian(A, Bw)
    T = np.diag(np.sqrt(np.maximum(np.diag(S), 1e-30 * np.max(np.diag(S)))))
    return LimitModel(A=A, B=B, Bw=Bw, rows=rows, input_name=input_name,
                      power_input_w=veh.ku * q / 2, q=q, T=T)


@dataclass(frozen=True)
class LqrPoint:
    """The LQR optimum of E[a_wk^2 + mu l + lam uin^2] for one pair of multipliers.

    ``J`` ((m/s^2)^2): the infimum q Bw' X Bw over all causal controllers; ``K`` (1, n): the optimal
    gain, uin = -K x; ``E`` (dict): stationary second moments of the closed loop under K: ``wk``
    (m/s^2)^2, ``loss`` (W), ``uin`` (V^2 or A^2), ``I`` (A^2), ``v`` (m^2/s^2), ``Iv`` (A m/s),
    ``stroke`` (m^2)."""

    lam: float
    mu: float
    J: float
    K: np.ndarray
    E: dict
    exact: bool = True    # False: a multiplier search stopped short (the dual value is valid, not optimal)


def lqr_point(model: LimitModel, lam: float, mu: float) -> LqrPoint:
    """Solve the LQR problem at multipliers ``lam`` (per uin^2) and ``mu`` (per W of loss).

    Raises
    ------
    LimitError : no stabilising ARE solution (e.g. lam = 0 with a voltage input, or both zero with a
        current input), or the closed loop is not stable to working precision.
    """
    T = model.T
    Ti = np.linalg.inv(T)
    A, B, Bw = Ti @ model.A @ T, Ti @ model.B, Ti @ model.Bw
    Cw, Dw = model.rows["wk"]
    Cl, Dl = model.rows["loss"]
    C = np.vstack([Cw, math.sqrt(mu) * Cl]) @ T
    D = np.vstack([Dw, math.sqrt(mu) * Dl])
    Q, S, R = C.T @ C, C.T @ D, D.T @ D + lam
    if not (np.all(np.isfinite(Q)) and float(R[0, 0]) > 0 and math.isfinite(float(R[0, 0]))):
        raise LimitError(f"performance limit: LQR input weight {float(R[0, 0]):.3g} at multipliers "
                         f"lambda = {lam:.3g}, mu = {mu:.3g} is not positive")
    try:
        X = sla.solve_continuous_are(A, B, Q, R, s=S)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise LimitError(f"performance limit: no stabilising ARE solution at lambda = {lam:.3g}, "
                         f"mu = {mu:.3g} ({exc})".splitlines()[0]) from None
    Ks = np.linalg.solve(R, B.T @ X + S.T)
    Acl = A - B @ Ks
    if not np.all(np.isfinite(X)) or np.max(np.linalg.eigvals(Acl).real) >= 0:
        raise LimitError(f"performance limit: the LQR loop at lambda = {lam:.3g}, mu = {mu:.3g} is not "
                         "stable to working precision")
    Sig = gramian(Acl, Bw)
    J = float(np.trace(Bw.T @ X @ Bw))
    K = Ks @ Ti
    Sx = T @ Sig @ T  # covariance in physical units

    def row(name):
        Cr, Dr = model.rows[name]
        return Cr - Dr @ K

    mom = lambda r1, r2: float(np.trace(r1 @ Sx @ r2.T))
    E = {"wk": mom(row("wk"), row("wk")), "loss": mom(row("loss"), row("loss")), "uin": mom(K, K),
         "I": mom(row("I"), row("I")), "v": mom(row("v"), row("v")), "Iv": mom(row("I"), row("v")),
         "stroke": mom(row("stroke"), row("stroke"))}
    return LqrPoint(lam=lam, mu=mu, J=J, K=K, E=E)


def _root_log(f, s0: float, slack=None) -> tuple[float, bool]:
    """(s, exact): s with f(s) = 0 for f decreasing in s (a gradient of a concave dual in
    log-multiplier s): bracket from s0 with doubling steps, then brentq; exact True.

    ``slack(s)``: True when, searching downwards (the constraint slack, f < 0), the multiplier
    exp(s) has become negligible: s is returned, exact (the constraint is inactive; the dual value
    there is within that negligible amount of the optimum). When f fails (LimitError: an ARE at an
    extreme multiplier) the step is halved up to :data:`BRACKET_RETRIES` times; if it still fails,
    or the steps run out after such a failure, the last multiplier that worked is returned with
    exact False: the dual value there is still a valid bound, only not the optimum. Raises
    LimitError when f fails at s0 already or, without any failure, no sign change is found within
    :data:`BRACKET_STEPS` steps."""
    f0 = f(s0)
    if f0 == 0 or (f0 < 0 and slack is not None and slack(s0)):
        return s0, True
    step = BRACKET_STEP if f0 > 0 else -BRACKET_STEP
    a, fa = s0, f0
    hampered = False  # an ARE failed on the way: stop at the last good multiplier rather than raise
    for _ in range(BRACKET_STEPS):
        for _retry in range(BRACKET_RETRIES + 1):
            b = a + step
            try:
                fb = f(b)
                break
            except LimitError:
                step /= 2.0
                hampered = True
        else:
            return a, False
        if fb == 0 or (fb < 0 and slack is not None and slack(b)):
            return b, True
        if (fb > 0) != (fa > 0):
            lo, hi = (a, b) if a < b else (b, a)
            return brentq(f, lo, hi, xtol=ROOT_XTOL), True
        a, fa = b, fb
        step *= 2.0
    if hampered:
        return a, False
    raise LimitError("performance limit: no multiplier found that makes the constraint active "
                     f"(searched log-multipliers {s0:.3g} to {a:.3g})")


def saturation_rms(supply_v: float, fraction: float) -> float:
    """RMS voltage (V) at which a zero-mean *Gaussian* voltage exceeds +/- ``supply_v`` (V) the
    ``fraction`` of the time: P(|U| > U_s) = 2 (1 - Phi(U_s / rms)), so
    rms = U_s / Phi^-1(1 - fraction / 2) (48 V at 5 %: 24.49 V; :func:`codegen.synthesis.h2.saturation_rms`
    after the checks of the arguments). A linear controller on the Gaussian road has a Gaussian
    voltage; a nonlinear one need not."""
    if isinstance(supply_v, bool) or not isinstance(supply_v, (int, float)) or not (
            math.isfinite(supply_v) and supply_v > 0):
        raise ConfigError("supply_v", supply_v, "allowed a positive finite voltage in V")
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction < 1:
        raise ConfigError("fraction", fraction, "allowed a saturation fraction in (0, 1)")
    return float(h2.saturation_rms(supply_v, fraction))


def _check_optional(name: str, value, positive: bool) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or (
            positive and value <= 0):
        raise ConfigError(name, value, "allowed a positive finite number" if positive else
                          "allowed a finite number")
    return float(value)


def _metrics(model: LimitModel, pt: LqrPoint, phi: float, resistance: float) -> dict:
    E = pt.E
    out = {"rms_body_acc_wk": math.sqrt(max(E["wk"], 0.0)),
           "avg_power_regen_w": model.power_input_w - E["loss"],
           "avg_power_regen_direct_w": -phi * E["Iv"] - resistance * E["I"],
           "rms_current_a": math.sqrt(max(E["I"], 0.0)), "rms_stroke_m": math.sqrt(max(E["stroke"], 0.0)),
           "gain": pt.K[0].tolist(),
           "states": list(STATE_NAMES if model.input_name == "voltage" else STATE_NAMES[:4] + STATE_NAMES[5:])}
    out["rms_voltage_v"] = math.sqrt(max(E["uin"], 0.0)) if model.input_name == "voltage" else float("inf")
    return out


def _inner_lambda(model: LimitModel, mu: float, umax2: float, s0: float) -> LqrPoint:
    """The LQR point at the lambda maximising g(., mu): E_K[U^2] = U_max^2 when the budget is active
    (for the comfort objective always: the optimal current without a budget has a white derivative,
    an infinite voltage). When it is not (e.g. the least-loss law, a pure damping current, needs
    58.8 V RMS), lambda falls until lambda U_max^2 <= :data:`SLACK_REL` J and that point is taken."""
    cache: dict = {}

    def f(s):
        pt = lqr_point(model, math.exp(s), mu)
        cache[s] = pt
        return math.log(pt.E["uin"]) - math.log(umax2)

    s, exact = _root_log(f, s0, slack=lambda s: math.exp(s) * umax2 <= SLACK_REL * cache[s].J)
    pt = cache[s] if s in cache else lqr_point(model, math.exp(s), mu)
    return pt if exact else replace(pt, exact=False)


def _solve(model: LimitModel, umax2: float | None, loss_max: float | None,
           warm: dict | None = None, free: LqrPoint | None = None) -> tuple[LqrPoint, float]:
    """(LQR point at the maximising multipliers, dual value g) for min E[a_wk^2] subject to
    E[U^2] <= umax2 (None: current input, no budget) and E[l] <= loss_max (None: no demand).

    ``warm``: {"s": log lambda, "t": log mu} to start the bracket searches from, updated with the
    multipliers found (a sequence of neighbouring problems then costs a few ARE solutions each);
    ``free``: the solution without the power demand (mu = 0), if known."""
    if warm is None:
        warm = {}
    warm.setdefault("s", math.log(1e-4))  # ~ J / E[U^2] on the paper's car
    warm.setdefault("t", math.log(1e-2))  # ~ J / E[l]

    def at_mu(mu: float) -> LqrPoint:
        if umax2 is None:
            return lqr_point(model, 0.0, mu)
        p = _inner_lambda(model, mu, umax2, warm["s"])
        warm["s"] = math.log(p.lam)
        return p

    if loss_max is None:
        if umax2 is None:
            raise LimitError("performance limit without a voltage budget and a power demand: the "
                             "infimum is 0 (not attained)")
        pt = free or at_mu(0.0)
    else:
        if umax2 is not None and free is None:
            free = at_mu(0.0)
        if free is not None and free.E["loss"] <= loss_max:
            pt = free  # the power demand is inactive: mu = 0 satisfies the KKT conditions
        else:
            pt = _kkt_newton(model, umax2, loss_max, warm) if umax2 is not None else None
            if pt is None:  # the robust nested search: outer on mu, inner on lambda
                cache: dict = {}

                def f(t):
                    p = at_mu(math.exp(t))
                    cache[t] = p
                    return math.log(p.E["loss"]) - math.log(loss_max)

                t, exact = _root_log(f, warm["t"])
                pt = cache[t] if t in cache else at_mu(math.exp(t))
                pt = pt if exact else replace(pt, exact=False)
                warm["t"] = t
    g = pt.J - (pt.lam * umax2 if umax2 is not None else 0.0) - (pt.mu * loss_max if loss_max is not None else 0.0)
    return pt, g


def _kkt_newton(model: LimitModel, umax2: float, loss_max: float, warm: dict) -> LqrPoint | None:
    """Both constraints active: solve the stationarity conditions of the dual,
    E_K[U^2] = umax2 and E_K[l] = loss_max, in (log lambda, log mu) by MINPACK's hybrid Powell method
    (a finite-difference Jacobian, then Broyden updates: ~10 ARE solutions from a warm start instead
    of ~80 for the nested bracketing). None when it fails (an ARE at an extreme multiplier, no
    convergence, or a residual above :data:`KKT_RESIDUAL`): the caller falls back to the nested
    bracketing, which cannot fail silently."""
    from scipy.optimize import root
    cache: dict = {}

    def F(st):
        key = (float(st[0]), float(st[1]))
        if key not in cache:
            cache[key] = lqr_point(model, math.exp(key[0]), math.exp(key[1]))
        p = cache[key]
        return [math.log(p.E["uin"] / umax2), math.log(p.E["loss"] / loss_max)]

    try:
        sol = root(F, [warm["s"], warm["t"]], method="hybr", options={"xtol": 1e-12})
        if not np.all(np.isfinite(sol.x)):
            return None
        res = F(sol.x)
    except (LimitError, OverflowError, ValueError):
        return None
    if max(abs(r) for r in res) > KKT_RESIDUAL:
        return None
    warm["s"], warm["t"] = float(sol.x[0]), float(sol.x[1])
    return cache[(float(sol.x[0]), float(sol.x[1]))]


def _least_loss(model: LimitModel, umax2: float | None) -> tuple[LqrPoint, float]:
    """(LQR point, dual value) of min E[l] under E[U^2] <= umax2 (None: current input, no budget):
    the LQR problem on the loss alone, W_k weight zero; the dual value bounds E[l] from below."""
    zero_wk = replace(model, rows={**model.rows, "wk": (0.0 * model.rows["wk"][0], model.rows["wk"][1])})
    if umax2 is None:
        pt = lqr_point(zero_wk, 0.0, 1.0)
        return pt, pt.J
    pt = _inner_lambda(zero_wk, 1.0, umax2, math.log(1e-2))  # ~ E[l] / E[U^2]
    return pt, pt.J - pt.lam * umax2


def max_power_limit(params: Params, *, voltage_rms_max: float | None = None) -> dict:
    """Upper bound (W) on the average recovered power of any causal controller with
    E[U^2] <= ``voltage_rms_max``^2 (V; None: no budget) on the design road: ku q / 2 minus the
    dual bound on the least loss E[cs v^2 + R I^2] (attained by the returned LQR law, so it is the
    exact maximum for this model). Returns ``max_power_w`` (W), ``multiplier_voltage`` (W / V^2),
    ``power_input_w`` (W) and ``lqr`` (the LQR law's metrics, as in :func:`comfort_limit`)."""
    vmax = _check_optional("voltage_rms_max", voltage_rms_max, positive=True)
    model = limit_model(params, "voltage" if vmax is not None else "current")
    pt, g = _least_loss(model, None if vmax is None else vmax ** 2)
    return {"max_power_w": model.power_input_w - g, "multiplier_voltage": pt.lam,
            "power_input_w": model.power_input_w,
            "lqr": _metrics(model, pt, params.motor.phi, params.motor.resistance)}


def comfort_limit(params: Params, *, min_power_w: float | None = None,
                  voltage_rms_max: float | None = None) -> dict:
    """Lower bound on the W_k-weighted RMS body acceleration of *any* causal controller on the design
    road (``params.road``) with RMS winding voltage <= ``voltage_rms_max`` (V; None: no budget, the
    current is then free) and average recovered power >= ``min_power_w`` (W; None: no demand).

    The bound is the maximum of the Lagrangian dual (module docstring, proof there and in
    docs/design-notes.md#comfort-limit); the LQR state feedback at the maximising multipliers meets
    the active constraints with equality and attains it.

    Returns
    -------
    dict
        ``rms_body_acc_wk_bound`` (m/s^2; inf when no controller meets both constraints),
        ``feasible``; ``tight`` (False when a multiplier search had to stop short at an
        ill-conditioned ARE: the bound is then valid but below the optimum; ``note`` says why);
        ``voltage_rms_max_v``, ``min_power_w`` (as given); ``multipliers``:
        ``voltage`` ((m/s^2)^2 / V^2) and ``power`` ((m/s^2)^2 / W); ``dual_value`` ((m/s^2)^2);
        ``passive_rms_body_acc_wk`` (m/s^2, open circuit, the same model); ``power_input_w``
        (ku q / 2, W); ``max_power_w`` (W, the most any controller within the voltage budget
        recovers); ``lqr``: the LQR controller at the optimum, ``rms_body_acc_wk`` (m/s^2),
        ``rms_voltage_v`` (V), ``avg_power_regen_w`` (W, by the power identity),
        ``avg_power_regen_direct_w`` (W, -E[u v] - R E[I^2]), ``rms_current_a`` (A),
        ``rms_stroke_m`` (m), ``gain`` (V, or A, per state unit: uin = -gain x), ``states``.
        Without a budget and a demand the bound is 0 (the infimum; not attained) and ``lqr`` None.

    Raises
    ------
    ConfigError : ``voltage_rms_max`` not positive and finite; ``min_power_w`` not finite or at or
        above ku q / 2 (the road's power input, which no controller recovers).
    LimitError : the ARE has no stabilising solution at a multiplier the search needs.
    """
    return comfort_limit_curve(params, [min_power_w], voltage_rms_max=voltage_rms_max)[0]


def comfort_limit_curve(params: Params, min_powers_w, *, voltage_rms_max: float | None = None) -> list[dict]:
    """:func:`comfort_limit` at each power demand of ``min_powers_w`` (W, or None), one voltage budget:
    the model, the passive figure, the most-power bound and the no-demand solution are computed once
    and the multiplier searches warm-started from the neighbouring demand (8 demands: ~0.3 s)."""
    vmax = _check_optional("voltage_rms_max", voltage_rms_max, positive=True)
    pmins = [_check_optional("min_power_w", p, positive=False) for p in min_powers_w]
    model = limit_model(params, "voltage" if vmax is not None else "current")
    for given, p in zip(min_powers_w, pmins):
        if p is not None and p >= model.power_input_w:
            raise ConfigError("min_power_w", given, f"allowed below {model.power_input_w:.4g} W, the "
                              "average power the road puts into the car (ku q / 2): no controller recovers more")
    umax2 = None if vmax is None else vmax ** 2
    phi, R = params.motor.phi, params.motor.resistance
    base = {"voltage_rms_max_v": vmax, "power_input_w": model.power_input_w,
            "passive_rms_body_acc_wk": passive_rms_wk(params)}
    if any(p is not None for p in pmins) or vmax is not None:
        base["max_power_w"] = model.power_input_w - _least_loss(model, umax2)[1]
    warm: dict = {}
    free = _solve(model, umax2, None, warm)[0] if vmax is not None else None
    results: dict[int, dict] = {}
    order = sorted(range(len(pmins)), key=lambda k: -math.inf if pmins[k] is None else pmins[k])
    for k in order:
        pmin = pmins[k]
        out = dict(base, min_power_w=pmin)
        if vmax is None and pmin is None:
            out.update({"rms_body_acc_wk_bound": 0.0, "feasible": True, "dual_value": 0.0, "tight": True,
                        "multipliers": {"voltage": 0.0, "power": 0.0}, "lqr": None,
                        "note": "no voltage budget and no power demand: the infimum is 0 (not attained)"})
        elif pmin is not None and pmin > base["max_power_w"]:
            out.update({"rms_body_acc_wk_bound": math.inf, "feasible": False, "dual_value": math.inf, "tight": True,
                        "multipliers": None, "lqr": None,
                        "note": f"no controller within the voltage budget recovers {pmin:g} W "
                                f"(at most {base['max_power_w']:.4g} W)"})
        else:
            loss_max = None if pmin is None else model.power_input_w - pmin
            try:
                pt, g = _solve(model, umax2, loss_max, warm, free)
            except LimitError as exc:
                if pmin is None or vmax is None:
                    raise
                # dropping the power demand leaves a valid (weaker) bound: report that, and why
                pt, g = replace(free, exact=False), free.J - free.lam * umax2
                out["note"] = f"{exc}; the bound without the power demand is reported (valid, weaker)"
            if not pt.exact and "note" not in out:
                out["note"] = ("the multiplier search stopped at an ill-conditioned ARE (an extreme budget for "
                               "this road): the bound is valid but not the optimum (the LQR law's slack shows by how much)")
            out.update({"rms_body_acc_wk_bound": math.sqrt(max(g, 0.0)), "feasible": True, "dual_value": g,
                        "tight": pt.exact, "multipliers": {"voltage": pt.lam, "power": pt.mu},
                        "lqr": _metrics(model, pt, phi, R)})
        results[k] = out
    return [results[k] for k in range(len(pmins))]


def passive_rms_wk(params: Params) -> float:
    """W_k RMS (m/s^2) of the open-circuit car (I = 0) on the design road, full W_k (Lyapunov)."""
    model = limit_model(params, "current")  # I = 0: the current-input model with zero input
    S = gramian(model.A, model.Bw)
    C = model.rows["wk"][0]
    return math.sqrt(float((C @ S @ C.T)[0, 0]))
