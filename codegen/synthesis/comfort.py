"""Comfort mode: an H2 (RMS) design for ISO 2631-1 W_k ride comfort on an ISO 8608 road, with the
recovered power in the design (docs/design-notes.md#comfort-energy-design).

Augmented plant (design model)
------------------------------
``design.comfort.current_loop_model`` (default true): the lower layer is in the design model
(:func:`current_loop_plant`). States xa = [x (4, the quarter car of :mod:`codegen.plant`), I (A),
xw (W_k design filter)], control input the force command u = phi i_ref (N); the continuous PI
current loop of :mod:`codegen.current_loop` to first order in s / wn, tau_d I' = u / phi - I -
(phi / k2) v', with tau_d = (R + k1) / k2 + Ts_upper / 2 (the loop's lag and the hold's half
sample). The force on the car is phi I, the winding voltage U = phi v + R I + L I' is affine in xa
and u, and the recovered power uses the real current. The controller y -> u is proper (a D term)
and of the design model's order.

``current_loop_model = false``: an ideal current loop behind an input filter: states [x, u (N),
xw], control input nu (N/s) with u' = -a_u u + nu (:data:`INPUT_LEAK`, a leaky integrator at the
plant input, so the emitted controller has no pure integrator to wind up while the force is
clipped), so that the winding voltage U = phi v + (R / phi) u + (L / phi) du/dt
(:func:`codegen.plant.voltage_output`) is an output affine in the LMI variables; the recovered
controller y -> nu gets the filter appended (:func:`append_integrator`).

The road velocity is white at constant speed with intensity q = S_w / 2 (m^2/s), S_w = (2 pi n0)^2
Gd(n0) V the one-sided PSD of ISO 8608 (:mod:`codegen.road`); the disturbance input of the design
model is unit-intensity white noise scaled by sqrt(q). The measurement is y = [stroke, body
velocity], as in every other mode.

H2 channels (each a generalized-H2 output LMI sharing X, Y with the covariance LMI
:meth:`codegen.synthesis.lmi._Problem.stability`):

- comfort: W_k(s) body acceleration (m/s^2), the design approximation of W_k (``wk_design_order``);
- stroke: ``stroke_weight`` x stroke / hmax;
- force: ``force_weight`` x u / umax;
- loss: sqrt(``energy_weight``) x [sqrt(cs) v, sqrt(R) / phi u] (sqrt W): the *exact* power identity
  P_regen = ku q / 2 - cs E[v^2] - (R / phi^2) E[u^2] (stationary, white road velocity) turns the
  recovered power into a constant minus a positive semidefinite quadratic form of the closed-loop
  covariance, so minimising the loss channel maximises recovered power and a bound on it
  (``min_power_w``) is a convex constraint;
- voltage: U (V), constrained to E[U^2] <= ``voltage_rms_max``^2 (Gaussian: saturation fraction
  2 (1 - Phi(U_max / voltage_rms_max))).

Objective: E[a_wk^2] + E[stroke term^2] + E[force term^2] + energy_weight x (ku q / 2 - P_regen)
(every term an upper bound from the LMIs, tight at the optimum). Optional: the per-channel
generalized-H2 peak constraints at the design energy rho (the rigorous form, shared X, Y) and an
H-infinity bound on the scheme's performance output.

The controller (y -> u, N), optionally reduced by balanced truncation (:func:`hankel_and_reduce`),
is verified from its own closed loop with the *full* W_k (8 states) by Lyapunov equations: W_k
RMS, average recovered power with the physical sign (both from the power identity and directly
from -E[u v] - R E[I^2], which must agree), voltage RMS, closed-loop poles, peak bounds. With the
current-loop model the figures reported as predictions are those of the *exact* continuous PI loop
(second order, :func:`current_loop_statistics`), the ideal-loop figures are reported beside them.
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
from dataclasses import dataclass, replace

import cvxpy as cp
import numpy as np
import scipy.linalg as sla
import scipy.signal as sig

from ..energy import wk_analog
from ..errors import ConfigError, InfeasibleDesign, VerificationError
from ..params import Params, override
from ..plant import plant, quarter_car, voltage_output
from .h2 import add_rms_outputs, saturation_fraction
from .lmi import _OK, Scaling, ScaledPlant, _Problem, scaling_for
from .recover import StateSpace, recover
from .verify import closed_loop, gramian
from .verify import min_damping_ratio as _min_damping  # the closed-loop damping check of every mode

WK_ORDERS = (2, 4, 6, 8)
# 2-state design approximation of W_k, k (s + z) / (s^2 + 2 zeta wn s + wn^2): least-squares fit of
# log |W_k| over 0.5-80 Hz (300 log-spaced points); only the gain matters for an RMS objective
WK2 = {"k": 77.8317, "z": 12.6459, "wn": 48.3229, "zeta": 0.752302}
INPUT_LEAK = 1.0  # rad/s: a_u of the input filter u' = -a_u u + nu, far below the 7 rad/s body mode


# ---- road and W_k ---------------------------------------------------------------------------

def road_intensity(params: Params) -> float:
    """q (m^2/s): E[w(t) w(s)] = q delta(t - s) for the configured ISO 8608 road (``params.road``):
    :func:`codegen.road.velocity_intensity` of its class and speed (half the one-sided PSD
    (2 pi n0)^2 Gd(n0) V)."""
    from ..road import velocity_intensity
    return velocity_intensity(params.road.iso_class, params.road.speed_kmh)


def wk_state_space(order: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C, D) of the W_k weighting: 8 = the full ISO 2631-1 filter (band limiting, a-v
    transition, upward step); 6 = without the 100 Hz low-pass; 4 = without the band limiting;
    2 = the second-order gain fit :data:`WK2`.

    Balanced realization (states of comparable size). D = 0 for every order (relative degree >= 1).
    """
    if order not in WK_ORDERS:
        raise ConfigError("design.comfort.wk_design_order", order, "allowed one of 2, 4, 6, 8")
    if order == 2:
        c = WK2
        A, B, C, D = sig.tf2ss([c["k"], c["k"] * c["z"]], [1.0, 2 * c["zeta"] * c["wn"], c["wn"] ** 2])
        return _balance(A, B, C, D)
    z, p, k = wk_analog()
    w1, w2 = 2 * math.pi * 0.4, 2 * math.pi * 100.0
    p = list(p)
    z = list(z)
    if order <= 6:  # drop the 100 Hz pair; its DC gain 1 (k carried w2^2)
        p = [pp for pp in p if abs(abs(pp) - w2) > 1e-6 * w2]
        k = k / w2 ** 2
    if order == 4:  # drop the 0.4 Hz high-pass: its two zeros at 0 and its pair of poles
        p = [pp for pp in p if abs(abs(pp) - w1) > 1e-6 * w1]
        zz = sorted(z, key=abs)
        z = zz[2:]
    A, B, C, D = sig.zpk2ss(np.array(z), np.array(p), k)
    return _balance(A, B, C, D)


def _balance(A, B, C, D):
    Wc = gramian(A, B)
    Wo = gramian(A.T, C.T)
    Lc = np.linalg.cholesky(Wc + 1e-14 * np.eye(len(A)) * np.trace(Wc))
    U, s, Vt = np.linalg.svd(Lc.T @ Wo @ Lc)
    T = Lc @ U / s ** 0.25
    Ti = np.linalg.inv(T)
    return Ti @ A @ T, Ti @ B, C @ T, D


def wk_approximation_error(order: int, f_lo: float = 0.5, f_hi: float = 80.0) -> float:
    """Largest relative gain error |W_approx| / |W_k| - 1 over [f_lo, f_hi] Hz (log grid)."""
    f = np.logspace(math.log10(f_lo), math.log10(f_hi), 400)
    A, B, C, D = wk_state_space(order)
    s = 2j * math.pi * f
    ga = np.array([abs((C @ np.linalg.solve(si * np.eye(len(A)) - A, B) + D)[0, 0]) for si in s])
    from ..energy import wk_gain
    return float(np.max(np.abs(ga / wk_gain(f) - 1.0)))


# ---- augmented plant ------------------------------------------------------------------------

@dataclass(frozen=True)
class Augmented:
    """Design model in SI units: xa' = A xa + B1 w + B2 nu, y = Cy xa; H2 outputs z_k = Cz_k xa + Dz_k nu.

    ``channels`` maps a channel name to (Cz, Dz); ``C2``/``D22`` are the constraint outputs z4
    (stroke / hmax, tyre load / static load, u / umax). B1 is per unit-intensity white noise.
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    Cy: np.ndarray
    channels: dict
    C2: np.ndarray
    D22: np.ndarray
    Chinf: np.ndarray
    Dhinf: np.ndarray
    n_wk: int
    current_loop: bool = False  # True: input u = phi i_ref (N), states [x, I, sigma, xw]; False: nu (N/s)


def augmented_plant(params: Params, scheme: str, weights, wk_order: int) -> Augmented:
    """The comfort design model (module docstring); ``weights`` is ``params.design.comfort``
    (``current_loop_model`` selects :func:`current_loop_plant` or the ideal loop behind the input
    filter)."""
    if getattr(weights, "current_loop_model", False):
        return current_loop_plant(params, scheme, weights, wk_order)
    Ac, B1c, B2c = quarter_car(params)
    A_w, B_w, C_w, _ = wk_state_space(wk_order)
    nw = A_w.shape[0]
    n = 4 + 1 + nw
    acc_row = np.concatenate([Ac[1], [B2c[1, 0]], np.zeros(nw)])  # ddxs = A[1] x + u / ms
    A = np.zeros((n, n))
    A[:4, :4] = Ac
    A[:4, 4] = B2c[:, 0]
    A[4, 4] = -INPUT_LEAK
    A[5:, :] = np.outer(B_w[:, 0], acc_row)
    A[5:, 5:] += A_w
    q = road_intensity(params)
    B1 = np.zeros((n, 1))
    B1[:4, 0] = B1c[:, 0] * math.sqrt(q)
    B2 = np.zeros((n, 1))
    B2[4, 0] = 1.0
    Cy = np.zeros((2, n))
    Cy[0, 0] = Cy[1, 1] = 1.0
    v_row = np.zeros(n)
    v_row[1], v_row[3] = 1.0, -1.0
    u_row = np.zeros(n)
    u_row[4] = 1.0
    m, veh, lim = params.motor, params.vehicle, params.limits
    ch = {"comfort": (np.concatenate([np.zeros(5), C_w[0]])[None, :], np.zeros((1, 1)))}
    if weights.stroke_weight > 0:
        r = np.zeros(n)
        r[0] = weights.stroke_weight / lim.hmax
        ch["stroke"] = (r[None, :], np.zeros((1, 1)))
    if weights.force_weight > 0:
        ch["force"] = ((weights.force_weight / lim.umax * u_row)[None, :], np.zeros((1, 1)))
    if weights.energy_weight > 0 or weights.min_power_w is not None:
        ch["loss"] = (np.vstack([math.sqrt(veh.cs) * v_row, math.sqrt(m.resistance) / m.phi * u_row]),
                      np.zeros((2, 1)))
    Cv, Dv, Ev = voltage_output(params)
    us = m.supply_voltage  # normalised by the supply: entries O(1) like the other channels
    # U = Cv x + Dv u + Ev du/dt, du/dt = -a_u u + nu
    ch["voltage"] = (np.concatenate([Cv[0], Dv[0] - Ev[0] * INPUT_LEAK, np.zeros(nw)])[None, :] / us, Ev / us)
    C2p = np.zeros((3, n))
    C2p[0, 0] = 1.0 / lim.hmax
    C2p[1, 2] = veh.ku / params.tyre_static_load
    C2p[2, 4] = 1.0 / lim.umax
    p = plant(params, scheme)
    Chinf = np.hstack([p.C1, p.D12, np.zeros((p.C1.shape[0], nw))])
    return Augmented(A=A, B1=B1, B2=B2, Cy=Cy, channels=ch, C2=C2p, D22=np.zeros((3, 1)),
                     Chinf=Chinf, Dhinf=np.zeros((p.C1.shape[0], 1)), n_wk=nw)


def loop_lag(params: Params) -> float:
    """tau (s): the first-order lag of the continuous current loop, (R + k1) / k2 = 2 zeta / wn - R / k2
    (:mod:`codegen.current_loop`): I / i_ref = 1 / (1 + tau s + (L / k2) s^2) ~ 1 / (1 + tau s)."""
    from ..current_loop import design_current_loop
    k1, k2 = design_current_loop(params).K
    return (params.motor.resistance + k1) / k2


def design_lag(params: Params) -> float:
    """tau_d (s) of the design model's first-order loop: :func:`loop_lag` plus half an upper-layer
    sample (the mean delay of the zero-order hold behind the 1 kHz controller, first order)."""
    return loop_lag(params) + 0.5 / params.sampling.rate_upper


def current_loop_plant(params: Params, scheme: str, weights, wk_order: int) -> Augmented:
    """Design model with the lower layer in it: states xa = [x (4), I (A), xw], input the force
    command u = phi i_ref (N). The continuous PI loop of :mod:`codegen.current_loop` (the gains the
    emitted lower layer is designed from) gives

        (L / k2) I'' + tau I' + I = i_ref - (phi / k2) v',   tau = (R + k1) / k2,

    and the design keeps it to first order in s / wn (dropping (L / k2) s^2: 0.5 % of the loop's
    gain at 10 Hz, 1.8 % at 20 Hz for the default 150 Hz loop):

        tau_d I' = u / phi - I - (phi / k2) v'   (v' = dxs' - dxu', affine in x and I),

    with tau_d = tau + Ts_upper / 2 (:func:`design_lag`: the zero-order hold of the sampled upper
    layer adds half a sample of delay, first order as well).

    The force on the car is phi I (the real current, lagging the command); the winding voltage is
    the physics U = phi v + R I + L I' (affine in xa and u: a feedthrough, so the controller need
    not be strictly proper and no input integrator is needed; the lag itself is the low-pass that
    the input filter of the ideal-loop model supplied); the recovered power
    -E[phi I v] - R E[I^2] = ku q / 2 - cs E[v^2] - R E[I^2] (the same identity) uses the real
    current. No supply limit (the loop is linear). The verification uses the exact continuous
    loop (:func:`current_loop_statistics`)."""
    from ..current_loop import design_current_loop
    Ac, B1c, B2c = quarter_car(params)
    m, veh, lim = params.motor, params.vehicle, params.limits
    k2 = design_current_loop(params).K[1]
    tau = design_lag(params)
    A_w, B_w, C_w, _ = wk_state_space(wk_order)
    nw = A_w.shape[0]
    n = 5 + nw
    A = np.zeros((n, n))
    A[:4, :4] = Ac
    A[:4, 4] = B2c[:, 0] * m.phi
    dv_row = A[1, :] - A[3, :]        # v' = dxs' - dxu' (the road enters only xu - xg)
    A[4, :] = -(m.phi / k2) * dv_row / tau
    A[4, 4] -= 1.0 / tau
    B2 = np.zeros((n, 1))
    B2[4, 0] = 1.0 / (m.phi * tau)
    acc_row = A[1, :].copy()
    A[5:, :] = np.outer(B_w[:, 0], acc_row)
    A[5:, 5:] += A_w
    B1 = np.zeros((n, 1))
    B1[:4, 0] = B1c[:, 0] * math.sqrt(road_intensity(params))
    Cy = np.zeros((2, n))
    Cy[0, 0] = Cy[1, 1] = 1.0
    e = lambda i, g=1.0: np.eye(1, n, i)[0] * g
    v_row = e(1) - e(3)
    zero = np.zeros((1, 1))
    ch = {"comfort": (np.concatenate([np.zeros(5), C_w[0]])[None, :], zero)}
    if weights.stroke_weight > 0:
        ch["stroke"] = (e(0, weights.stroke_weight / lim.hmax)[None, :], zero)
    if weights.force_weight > 0:
        ch["force"] = (e(4, weights.force_weight * m.phi / lim.umax)[None, :], zero)
    if weights.energy_weight > 0 or weights.min_power_w is not None:
        ch["loss"] = (np.vstack([math.sqrt(veh.cs) * v_row, e(4, math.sqrt(m.resistance))]), np.zeros((2, 1)))
    us = m.supply_voltage  # normalised by the supply: entries O(1) like the other channels
    Uc = m.phi * v_row + e(4, m.resistance) + m.inductance * A[4, :]   # U = phi v + R I + L I'
    ch["voltage"] = ((Uc / us)[None, :], m.inductance * B2[4:5, :] / us)
    C2p = np.zeros((3, n))
    C2p[0, 0] = 1.0 / lim.hmax
    C2p[1, 2] = veh.ku / params.tyre_static_load
    C2p[2, 4] = m.phi / lim.umax
    p = plant(params, scheme)
    Chinf = np.hstack([p.C1, p.D12 * m.phi, np.zeros((p.C1.shape[0], nw))])
    return Augmented(A=A, B1=B1, B2=B2, Cy=Cy, channels=ch, C2=C2p, D22=np.zeros((3, 1)),
                     Chinf=Chinf, Dhinf=np.zeros((p.C1.shape[0], 1)), n_wk=nw, current_loop=True)


def _scaling(params: Params, nw: int, current_loop: bool = False) -> tuple[np.ndarray, float, np.ndarray]:
    """State, input and measurement scales: stroke / hmax, tyre / static deflection, then
    ideal loop: u / umax, nu / (umax x 2 pi 10 Hz); current loop: I / (umax / phi),
    sigma / (umax / (phi wn)) (wn the loop's natural frequency: the I-sigma block becomes
    [[., -wn], [wn, 0]]-like), u / umax. The W_k states are balanced already."""
    base = scaling_for(params)
    if current_loop:
        # I / (0.1 umax / phi): the covariance bound X of the current state is O(1e3) at 1 x umax / phi
        # and the solver then stops at a 3 % worse W_k (measured on the default design)
        Tx = np.diag(np.concatenate([np.diag(base.Tx), [0.1 * params.limits.umax / params.motor.phi], np.ones(nw)]))
        return Tx, params.limits.umax, base.Ty
    Tx = np.diag(np.concatenate([np.diag(base.Tx), [params.limits.umax], np.ones(nw)]))
    su = params.limits.umax * 2 * math.pi * 10.0
    return Tx, su, base.Ty


# ---- LMI problem ----------------------------------------------------------------------------

# Regularizer weight relative to design.tie_break with the current-loop model: the H2 problem has no
# measurement noise (a singular filtering problem whose infimum needs high-gain observers), so the
# regularizer ~ |Bh| + tr Y (O(1e4)) is what stops the solver; at 1e-2 it cost 0.5 % of W_k RMS
# at 11 W (0.7238 -> 0.7205 m/s^2 predicted; equilibrated solve). With the unequilibrated solve
# (FAST_SETTINGS) 1e-4 gives designs that reach further towards the infimum, and the best-comfort
# design then drives the force to its limit on the paper's bump (peak force ratio 1.00001, bump
# constraints missed; 3e-4 and 5e-4 too); 1e-3 keeps it at 0.90 with W_k within 0.03 % of the
# equilibrated 1e-4 designs or better (docs/design-notes.md#comfort-energy-design, "Solve time")
REGULARIZER_SCALE = 1e-3


# clarabel settings of the comfort LMIs (docs/design-notes.md#comfort-energy-design, "Solve time").
# Tried first: no Ruiz equilibration. Equilibrated, the solver's scaled duality gap is tiny (1e-8)
# while the objective still creeps towards the infimum (the problem has no measurement noise), so it
# runs 75-184 iterations and stops wherever the gap first dips below the tolerance; unequilibrated it
# reaches a lower objective in 30-40 iterations and ends "almost solved" (reduced tolerances) when
# its steps stall, with a verified W_k 0.05-0.6 % below the equilibrated one on the front's designs.
# One thread: the same iterates as faer's threads (measured), cheaper on a loaded 2-core machine
# and nothing run-to-run about it.
FAST_SETTINGS = {"equilibrate_enable": False, "max_threads": 1}
# The fallback when the unequilibrated solve fails (its steps stall before the reduced tolerances,
# e.g. the most-power bound of a front, energy weight 1): the equilibrated solve
FALLBACK_SETTINGS = {"max_threads": 1}


class _ComfortProblem(_Problem):
    """:class:`~codegen.synthesis.lmi._Problem` solved to ``tolerance`` (``design.comfort.
    solver_tolerance``): the comfort LMIs approach an infimum (no measurement noise) and the solver's
    stopping point sets how close (the verification is exact whatever the solver's accuracy).

    clarabel runs with :data:`FAST_SETTINGS` and, if that ends in anything but an (almost) solved
    status, once more with :data:`FALLBACK_SETTINGS`: deterministic, as both are.
    ``iterations`` is the total of interior-point iterations, ``attempts`` the settings used.
    """

    tolerance: float = 3e-9
    iterations: int | None = None
    attempts: tuple = ()
    _compiled: tuple | None = None  # (objective, cvxpy Problem) of the last solve

    def solve(self, objective, solver: str) -> tuple[str, float]:
        if solver != "clarabel":
            return super().solve(objective, solver)
        import warnings
        if self._compiled is None or self._compiled[0] is not objective:
            self._compiled = (objective, self.problem(objective))  # re-solved: cvxpy keeps its canonicalization
        prob = self._compiled[1]
        t0 = time.perf_counter()
        tol = self.tolerance
        status, its, used = "", 0, []
        for settings in (FAST_SETTINGS, FALLBACK_SETTINGS):
            used.append(settings)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    # a new clarabel solver every attempt: cvxpy's warm start would update the solver
                    # of the previous solve (an earlier design, or the first attempt) and build the
                    # new settings on top of its old ones, so the fallback could run unequilibrated
                    # again where clarabel allowed a data update (it does not with these cones)
                    prob.solve(solver=cp.CLARABEL, warm_start=False,
                               **{"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol, "max_iter": 300,
                                  **settings})
                its += prob.solver_stats.num_iters
                status = str(prob.status)
            except cp.error.SolverError as exc:
                status = f"solver_error: {exc}".splitlines()[0]
            if status in _OK:
                break
        self.iterations, self.attempts = its, tuple(used)
        return status, time.perf_counter() - t0

@dataclass
class ComfortLmi:
    """What the LMIs returned (scaled variables in ``sol``) and the bounds per channel."""

    sol: object
    bounds: dict          # channel -> LMI bound of E[z'z] (SI units squared)
    objective: float
    sp: ScaledPlant
    Tx: np.ndarray


@dataclass
class _Compiled:
    """One comfort LMI problem, built once and solved for any demand (:func:`solve_comfort`): the
    problem, its objective, the channels' bounds and the demand as cvxpy Parameters."""

    pb: _ComfortProblem
    objective: cp.Expression
    h2: cp.Expression        # the weighted H2 objective without the tie-break term
    Wv: dict
    sp: ScaledPlant
    Tx: np.ndarray
    demand: dict            # name -> cp.Parameter (an empty dict: the demand built in as constants)


# Comfort problems built in this thread, by :func:`_problem_key`: a front redesigns the same problem
# for another power demand (or energy weight, or voltage budget), and cvxpy then reuses its
# canonicalization (the demand enters as Parameters; the solver data are those of a fresh build,
# value for value; docs/design-notes.md#h2-outputs). Per thread: a problem is not solved by two
# threads at once.
_COMPILED = threading.local()
COMPILED_KEEP = 4  # problems kept per thread (least recently used dropped); 0: a fresh build every time


def _problem_key(params: Params, scheme: str, aug: Augmented, rho: float, region) -> tuple:
    """What shapes the comfort LMIs apart from the demand: every parameter but the values of
    ``energy_weight``, ``min_power_w`` and ``voltage_rms_max`` (their presence counts), the
    scheme, rho, the region and the design model's data."""
    cw = params.design.comfort
    shape = override(params, "design.comfort", energy_weight=float(cw.energy_weight > 0),
                     min_power_w=None if cw.min_power_w is None else 0.0,
                     voltage_rms_max=None if cw.voltage_rms_max is None else 1.0)
    data = hashlib.sha256()
    for M in (aug.A, aug.B1, aug.B2, aug.Cy, aug.C2, aug.D22, aug.Chinf, aug.Dhinf,
              *(m for ch in aug.channels.values() for m in ch)):
        data.update(np.ascontiguousarray(M, float).tobytes())
    return (shape, scheme, rho, region, tuple(aug.channels), aug.current_loop, data.hexdigest())


def _demand(params: Params, voltage_scale: float) -> dict:
    """The values that change between the designs of a front: ``energy_weight`` (m^2/s^4/W),
    ``loss_max`` (W: ku q / 2 - ``min_power_w``, the largest power not recovered; 0 when unset) and
    ``voltage_bound`` ((RMS voltage budget / supply)^2, -; 0 when unset)."""
    cw = params.design.comfort
    # the loss allowed, ku q / 2 - min_power_w, is computed here as it always was (not by cvxpy from
    # a Parameter min_power_w): the LMI data then agree to the last bit with a build from constants
    return {"energy_weight": cw.energy_weight,
            "loss_max": 0.0 if cw.min_power_w is None else max_power_bound(params) - cw.min_power_w,
            "voltage_bound": 0.0 if cw.voltage_rms_max is None else
            (voltage_scale * cw.voltage_rms_max / params.motor.supply_voltage) ** 2}


def _build_comfort(params: Params, aug: Augmented, rho: float, region, demand: dict | None = None) -> _Compiled:
    """The comfort LMIs (module docstring) on ``aug``; the demand (:func:`_demand`) as cvxpy
    Parameters, or with ``demand`` given built in as those constants."""
    ds, cw = params.design, params.design.comfort
    Tx, su, Ty = _scaling(params, aug.n_wk, aug.current_loop)
    Ti, Tyi = np.linalg.inv(Tx), np.linalg.inv(Ty)
    sp = ScaledPlant(A=Ti @ aug.A @ Tx, B1=Ti @ aug.B1, B2=Ti @ aug.B2 * su, C1=aug.Chinf @ Tx,
                     D11=np.zeros((aug.Chinf.shape[0], 1)), D12=aug.Dhinf * su, C2=aug.C2 @ Tx,
                     D22=aug.D22 * su, Cy=Tyi @ aug.Cy @ Tx, scaling=Scaling(Tx=Tx, su=su, Ty=Ty))
    pb = _ComfortProblem(sp, ds.lmi_margin)
    # no separate coupling LMI [[X, I], [I, Y]] > 0: it is a principal block of every H2 channel LMI.
    # P^-1 >= covariance (tau = 1; B1 carries sqrt(q): unit-intensity white input), E[z z'] <= W_k
    Wv = add_rms_outputs(pb, {name: (Cz @ Tx, Dz * su, 1.0, None) for name, (Cz, Dz) in aug.channels.items()},
                         name="h2")
    q = road_intensity(params)
    names = ("energy_weight", "loss_max", "voltage_bound")
    par = {} if demand is not None else {k: cp.Parameter(nonneg=k != "loss_max", name=k) for k in names}
    energy_weight, loss_max, voltage_bound = (par[k] if demand is None else demand[k] for k in names)
    cons_extra = []
    obj = cp.trace(Wv["comfort"])
    for name in ("stroke", "force"):
        if name in Wv:
            obj = obj + cp.trace(Wv[name])
    if "loss" in Wv:
        if cw.energy_weight > 0:
            obj = obj + energy_weight * cp.trace(Wv["loss"])
        if cw.min_power_w is not None:
            cons_extra.append(("min_power", loss_max - cp.trace(Wv["loss"])))   # ku q / 2 - P_min - E[loss]
    if cw.voltage_rms_max is not None:
        cons_extra.append(("voltage", voltage_bound - cp.trace(Wv["voltage"])))
    if cw.peak_constraints:
        pb.peak(ds.peak_form, q / rho)   # |z4_i| <= 1 for int w^2 <= rho (B1 scaled by sqrt q)
    if cw.hinf_bound is not None:
        pb.bounded_real(1.0, cw.hinf_bound ** 2)
    pb.region(region)
    for name, expr in cons_extra:
        pb.add_psd(name, cp.reshape(expr, (1, 1), order="F"))
    objective = obj + ds.tie_break * (REGULARIZER_SCALE if aug.current_loop else 1e-2) * pb.regularizer()
    return _Compiled(pb=pb, objective=objective, h2=obj, Wv=Wv, sp=sp, Tx=Tx, demand=par)


def solve_comfort(params: Params, scheme: str, aug: Augmented, rho: float, region=None,
                  voltage_scale: float = 1.0) -> ComfortLmi:
    """Minimise the weighted H2 objective subject to the optional constraints (module docstring);
    ``region``: the pole region imposed by LMIs (default ``design.pole_region``); ``voltage_scale``:
    the LMIs' RMS-voltage budget is ``voltage_scale`` x ``design.comfort.voltage_rms_max``.

    The problem is built once per thread for each :func:`_problem_key` and re-solved with the
    demand (energy weight, power demand, voltage budget) set in its Parameters: the same solver
    data as a fresh build, without canonicalizing it again."""
    ds, cw = params.design, params.design.comfort
    region = ds.pole_region if region is None else region
    demand = _demand(params, voltage_scale)
    if COMPILED_KEEP > 0:
        cache = _COMPILED.__dict__.setdefault("problems", {})
        key = _problem_key(params, scheme, aug, rho, region)
        c = cache.pop(key, None) or _build_comfort(params, aug, rho, region)
        cache[key] = c                   # most recently used last
        while len(cache) > COMPILED_KEEP:
            cache.pop(next(iter(cache)))
        for k, v in demand.items():
            c.demand[k].value = v
    else:
        c = _build_comfort(params, aug, rho, region, demand)
    pb, Wv, obj, sp, Tx = c.pb, c.Wv, c.h2, c.sp, c.Tx
    pb.tolerance = cw.solver_tolerance
    status, dt = pb.solve(c.objective, ds.solver)
    if status not in _OK:
        # a numerical failure is not a proof of infeasibility: say which one it is
        what = ("the solver failed numerically on the LMIs" if status.startswith("solver_error")
                else "LMIs infeasible")
        raise InfeasibleDesign(f"{scheme} comfort: {what} (solver status {status}); relax "
                               "design.comfort (min_power_w, voltage_rms_max, peak_constraints) or "
                               "design.pole_region", {"scheme": scheme, "mode": "comfort", "feasible": False,
                                                      "rho": rho, "solver": {"name": ds.solver, "status": status}})
    sol = pb.solution(status, ds.solver, dt, gamma=None, t=None)
    bounds = {k: float(np.trace(np.atleast_2d(W.value))) for k, W in Wv.items()}
    return ComfortLmi(sol=sol, bounds=bounds, objective=float(obj.value), sp=sp, Tx=Tx)


def append_integrator(k: StateSpace) -> StateSpace:
    """y -> u of a controller y -> nu followed by the input filter u' = -a_u u + nu (order + 1)."""
    nk = k.A.shape[0]
    A = np.zeros((nk + 1, nk + 1))
    A[:nk, :nk] = k.A
    A[nk, :nk] = k.C[0]
    A[nk, nk] = -INPUT_LEAK
    B = np.vstack([k.B, k.D])
    C = np.zeros((1, nk + 1))
    C[0, nk] = 1.0
    return StateSpace(A=A, B=B, C=C, D=np.zeros((1, 2)))


# ---- order reduction ------------------------------------------------------------------------

def hankel_and_reduce(k: StateSpace, order: int) -> tuple[StateSpace, np.ndarray]:
    """Balanced truncation of ``k`` to ``order`` states (square-root method).

    The anti-stable part (poles with Re >= -1e-9 max|p|, e.g. the input integrator) is kept whole;
    the stable part is balanced and truncated. Returns (reduced controller, Hankel singular values
    of the stable part, descending).
    """
    A, B, C, D = k.A, k.B, k.C, k.D
    n = A.shape[0]
    if order >= n:
        return k, np.zeros(0)
    scale = max(1.0, float(np.max(np.abs(np.linalg.eigvals(A)))))
    T, Z, sdim = sla.schur(A, output="real", sort=lambda re, im: re < -1e-9 * scale)
    # block-diagonalise: A -> [[A11, A12], [0, A22]] -> solve A11 X - X A22 = -A12
    A11, A12, A22 = T[:sdim, :sdim], T[:sdim, sdim:], T[sdim:, sdim:]
    X = sla.solve_sylvester(A11, -A22, -A12)
    V = Z @ np.block([[np.eye(sdim), X], [np.zeros((n - sdim, sdim)), np.eye(n - sdim)]])
    Vi = np.linalg.inv(V)
    At, Bt, Ct = Vi @ A @ V, Vi @ B, C @ V
    As, Bs, Cs = At[:sdim, :sdim], Bt[:sdim], Ct[:, :sdim]
    Au, Bu, Cu = At[sdim:, sdim:], Bt[sdim:], Ct[:, sdim:]
    r = order - (n - sdim)
    if r < 0:
        raise ConfigError("design.comfort.reduced_order", order,
                          f"allowed >= {n - sdim} (the controller's poles on or right of the imaginary axis)")
    Wc = gramian(As, Bs)
    Wo = gramian(As.T, Cs.T)
    Lc = _chol(Wc)
    Lo = _chol(Wo)
    U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    S = np.diag(s[:r] ** -0.5)
    Tl = S @ U[:, :r].T @ Lo.T
    Tr = Lc @ Vt[:r].T @ S
    Ar, Br, Cr = Tl @ As @ Tr, Tl @ Bs, Cs @ Tr
    red = StateSpace(A=sla.block_diag(Ar, Au), B=np.vstack([Br, Bu]), C=np.hstack([Cr, Cu]), D=D.copy())
    return red, s


def _chol(W: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh((W + W.T) / 2)
    return V * np.sqrt(np.maximum(w, 0.0))


# ---- verification (full W_k, Lyapunov) ------------------------------------------------------

@dataclass(frozen=True)
class ComfortVerification:
    """Stationary statistics of the closed loop on the design road (ideal or continuous current
    loop, :func:`comfort_statistics`, :func:`current_loop_statistics`), full W_k.

    rms_body_acc_wk, rms_body_acc (m/s^2), rms_stroke (m), rms_force (N), rms_voltage (V),
    avg_power_regen_w (W, physical sign, from -E[u v] - R E[I^2]), avg_power_identity_w
    (W, ku q / 2 - cs E[v^2] - R E[I^2]: the same quantity by the power identity),
    voltage_saturation_predicted (-, Gaussian), stable.
    """

    rms_body_acc_wk: float
    rms_body_acc: float
    rms_stroke: float
    rms_force: float
    rms_voltage: float
    avg_power_regen_w: float
    avg_power_identity_w: float
    voltage_saturation_predicted: float
    stable: bool


def _statistics(params: Params, A: np.ndarray, B: np.ndarray, rows: dict, wk_order: int) -> ComfortVerification:
    """Stationary statistics of x' = A x + B w (w unit-intensity white; B carries sqrt(q)) with
    the W_k filter on ``rows["acc"]``; rows: acc, u (N), v (m/s), stroke (m), I (A), U (V, or None)."""
    nc = A.shape[0]
    if np.max(np.linalg.eigvals(A).real) >= 0:
        nan = float("nan")
        return ComfortVerification(nan, nan, nan, nan, nan, nan, nan, nan, False)
    A_w, B_w, C_w, _ = wk_state_space(wk_order)
    nw = A_w.shape[0]
    Af = np.block([[A, np.zeros((nc, nw))], [B_w @ rows["acc"], A_w]])
    Bf = np.vstack([B, np.zeros((nw, 1))])
    Sig = gramian(Af, Bf)
    ext = lambda r: np.hstack([r, np.zeros((r.shape[0], nw))])
    cov = lambda r1, r2: float((ext(r1) @ Sig @ ext(r2).T)[0, 0])
    m, veh = params.motor, params.vehicle
    Euu, Evv, EII = cov(rows["u"], rows["u"]), cov(rows["v"], rows["v"]), cov(rows["I"], rows["I"])
    q = road_intensity(params)
    rms_v = math.sqrt(max(cov(rows["U"], rows["U"]), 0.0)) if rows.get("U") is not None else float("inf")
    wk = math.sqrt(max(float((np.hstack([np.zeros(nc), C_w[0]]) @ Sig @ np.hstack([np.zeros(nc), C_w[0]]))), 0.0))
    sat = saturation_fraction(m.supply_voltage, rms_v)  # 1 for an infinite RMS voltage
    return ComfortVerification(
        rms_body_acc_wk=wk, rms_body_acc=math.sqrt(cov(rows["acc"], rows["acc"])),
        rms_stroke=math.sqrt(cov(rows["stroke"], rows["stroke"])), rms_force=math.sqrt(Euu), rms_voltage=rms_v,
        avg_power_regen_w=-cov(rows["u"], rows["v"]) - m.resistance * EII,
        avg_power_identity_w=veh.ku * q / 2 - veh.cs * Evv - m.resistance * EII,
        voltage_saturation_predicted=sat, stable=True)


def _empty() -> StateSpace:
    return StateSpace(A=np.zeros((0, 0)), B=np.zeros((0, 2)), C=np.zeros((1, 0)), D=np.zeros((1, 2)))


def comfort_statistics(params: Params, ctrl: StateSpace | None, wk_order: int = 8) -> ComfortVerification:
    """Lyapunov statistics of (quarter car + ``ctrl`` (y -> u) + W_k of ``wk_order``) on the
    configured ISO 8608 road with an *ideal current loop* (u as commanded, no force clipping);
    ``ctrl`` None is the passive (open-circuit) car. The voltage is that the ideal loop needs,
    U = phi v + R u / phi + (L / phi) du/dt (infinite when du/dt has a white component)."""
    Ac, _, B2c = quarter_car(params)
    ctrl = _empty() if ctrl is None else ctrl
    p = plant(params, "S1")
    cl = closed_loop(p, ctrl)
    A, B = cl.A, cl.B * math.sqrt(road_intensity(params))
    nc = A.shape[0]
    Cu = np.hstack([ctrl.D @ p.Cy, ctrl.C])            # u = Cu xcl (Dy = 0)
    row = lambda *idx: np.array([[1.0 if i in idx else 0.0 for i in range(nc)]])
    rows = {"acc": np.hstack([Ac[1:2], np.zeros((1, nc - 4))]) + B2c[1, 0] * Cu, "u": Cu,
            "v": row(1) - row(3), "stroke": row(0), "I": Cu / params.motor.phi, "U": None}
    # du/dt = Cu (A x + B w) is finite-variance only when Cu B = 0
    if abs(float((Cu @ B)[0, 0])) <= 1e-12 * max(1.0, float(np.abs(Cu).max())):
        Cv, Dv, Ev = voltage_output(params)
        rows["U"] = np.hstack([Cv, np.zeros((1, nc - 4))]) + Dv[0, 0] * Cu + Ev[0, 0] * (Cu @ A)
    return _statistics(params, A, B, rows, wk_order)


def current_loop_closed_loop(params: Params, ctrl: StateSpace) -> tuple[np.ndarray, np.ndarray, dict]:
    """(A, B, rows) of the quarter car + the *continuous* current loop of :mod:`codegen.current_loop`
    (no supply limit) + ``ctrl`` (y -> force command u = phi i_ref, N): L dI/dt = U - R I - phi v,
    sigma' = I - i_ref, U = -k1 I - k2 sigma. States [x (4), I, sigma, xi]; B per unit-intensity
    white road velocity (carries sqrt(q)); rows as :func:`_statistics` takes them."""
    from ..current_loop import design_current_loop
    Ac, B1c, B2c = quarter_car(params)
    m = params.motor
    k1, k2 = design_current_loop(params).K
    nk = ctrl.A.shape[0]
    n = 6 + nk
    Cy = np.eye(2, 4)
    A = np.zeros((n, n))
    A[:4, :4] = Ac
    A[:4, 4] = B2c[:, 0] * m.phi
    A[4, 1], A[4, 3] = -m.phi / m.inductance, m.phi / m.inductance
    A[4, 4] = (-m.resistance - k1) / m.inductance
    A[4, 5] = -k2 / m.inductance
    A[5, 4] = 1.0
    A[5, :4] = -(ctrl.D @ Cy)[0] / m.phi
    A[5, 6:] = -ctrl.C[0] / m.phi
    A[6:, :4] = ctrl.B @ Cy
    A[6:, 6:] = ctrl.A
    B = np.zeros((n, 1))
    B[:4, 0] = B1c[:, 0] * math.sqrt(road_intensity(params))
    row = lambda *idx: np.array([[1.0 if i in idx else 0.0 for i in range(n)]])
    uI = m.phi * row(4)
    rows = {"acc": np.hstack([Ac[1:2], np.zeros((1, n - 4))]) + B2c[1, 0] * uI, "u": uI,
            "v": row(1) - row(3), "stroke": row(0), "I": row(4), "U": -k1 * row(4) - k2 * row(5)}
    return A, B, rows


def current_loop_statistics(params: Params, ctrl: StateSpace, wk_order: int = 8) -> ComfortVerification:
    """As :func:`comfort_statistics` with the *continuous* current loop of :mod:`codegen.current_loop`
    instead of an ideal one (no supply limit, :func:`current_loop_closed_loop`); W_k of ``wk_order``
    (8: the full filter). The force is phi I (the real current), the voltage the loop's output."""
    A, B, rows = current_loop_closed_loop(params, ctrl)
    return _statistics(params, A, B, rows, wk_order)


# ---- the design -----------------------------------------------------------------------------

# Relative tolerance of the constraint checks on the exact continuous current loop for a design made
# on the first-order loop model: the dropped (L / k2) s^2 term and the half-sample lag change the RMS
# voltage and the power by up to 3 % on the default front (22.58 V for a 22 V design budget)
LOOP_MODEL_TOLERANCE = 0.05


def design_model_statistics(params: Params, aug: Augmented, k: StateSpace) -> ComfortVerification:
    """Statistics of the LMIs' own closed loop (design model ``aug`` with the controller ``k``
    y -> its input, W_k design filter): what the LMI bounds promise exactly. Fields as
    :class:`ComfortVerification` (rms_body_acc, rms_stroke, rms_force: NaN, not computed)."""
    A = np.block([[aug.A + aug.B2 @ k.D @ aug.Cy, aug.B2 @ k.C], [k.B @ aug.Cy, k.A]])
    nan = float("nan")
    if np.max(np.linalg.eigvals(A).real) >= 0:
        return ComfortVerification(nan, nan, nan, nan, nan, nan, nan, nan, False)
    S = gramian(A, np.vstack([aug.B1, np.zeros((k.A.shape[0], 1))]))
    var = {}
    for name, (Cz, Dz) in aug.channels.items():
        Cc = np.hstack([Cz + Dz @ k.D @ aug.Cy, Dz @ k.C])
        var[name] = float(np.trace(Cc @ S @ Cc.T))
    us = params.motor.supply_voltage
    rms_v = math.sqrt(var["voltage"]) * us
    p = max_power_bound(params) - var["loss"] if "loss" in var else nan
    return ComfortVerification(
        rms_body_acc_wk=math.sqrt(var["comfort"]), rms_body_acc=nan, rms_stroke=nan, rms_force=nan,
        rms_voltage=rms_v, avg_power_regen_w=p, avg_power_identity_w=p,
        voltage_saturation_predicted=saturation_fraction(us, rms_v), stable=True)


class LoopModelVoltageError(VerificationError):
    """The exact PI current loop needs more RMS voltage than the first-order loop model predicted
    (``ratio`` = RMS voltage on the exact loop / ``design.comfort.voltage_rms_max``)."""

    def __init__(self, message: str, ratio: float):
        self.ratio = ratio
        super().__init__(message)


def _check(params: Params, scheme: str, ctrl: StateSpace, st: ComfortVerification, what: str,
           rel: float, voltage_scale: float = 1.0, exact_loop: bool = False) -> None:
    """VerificationError unless the closed loop is stable and meets the comfort constraints within
    ``rel`` (relative; the LMIs promise them exactly for the full-order controller); the voltage
    against ``voltage_scale`` x ``voltage_rms_max``; on the exact loop (``exact_loop``) a voltage
    above it raises :class:`LoopModelVoltageError`."""
    cw = params.design.comfort
    if not st.stable:
        raise VerificationError(f"{scheme} comfort: {what} closed loop is unstable")
    budget = None if cw.voltage_rms_max is None else voltage_scale * cw.voltage_rms_max
    if budget is not None and st.rms_voltage > budget * (1 + rel):
        msg = (f"{scheme} comfort: {what} RMS winding voltage {st.rms_voltage:.4g} V exceeds "
               + (f"design.comfort.voltage_rms_max = {cw.voltage_rms_max:g} V" if voltage_scale == 1.0
                  else f"the design model's budget {budget:.4g} V"))
        if exact_loop:
            raise LoopModelVoltageError(msg, st.rms_voltage / cw.voltage_rms_max)
        raise VerificationError(msg)
    if cw.min_power_w is not None and st.avg_power_regen_w < cw.min_power_w - rel * max(1.0, abs(cw.min_power_w)):
        raise VerificationError(f"{scheme} comfort: {what} recovered power {st.avg_power_regen_w:.4g} W "
                                f"is below design.comfort.min_power_w = {cw.min_power_w:g} W")


def max_power_bound(params: Params) -> float:
    """ku q / 2 (W): the road's average power input, an upper bound on the recovered power of any
    stabilising linear controller on the design road (power identity, module docstring)."""
    return params.vehicle.ku * road_intensity(params) / 2


def synthesize_comfort(params: Params, scheme: str) -> dict:
    """Comfort-mode design (module docstring): LMIs, recovery, order reduction, verification.

    With ``design.comfort.current_loop_model`` a numerical failure of the solver on the current-loop
    design model (seen with stiff loops, e.g. an inductance of microhenries, where the loop's lag is
    many decades faster than the car) falls back to the ideal-loop model, which such a fast loop
    follows closely; the design then says so in its notes and ``extra["design_model"]``
    ("ideal_loop"), and ``*_current_loop`` keeps the predictions with the PI loop.

    Returns the fields of a :class:`~codegen.synthesis.design.Design` with mode "comfort" (which
    :func:`codegen.synthesis.design.synthesize` builds from them): ``rho``, ``gamma``,
    ``controller``, ``verification``, ``solver``, ``split_condition``, ``notes``, ``extra``. ``extra``
    holds ``design_road`` (``iso_class``, ``speed_kmh``, intensity, power input: the configured
    ``[road]``) and the Lyapunov predictions on it (full W_k) of the design model's loop
    (``design_model``: "current_loop", the exact continuous PI loop, with
    ``design.comfort.current_loop_model``; else "ideal_loop"): ``rms_body_acc_wk_predicted``
    (m/s^2), ``avg_power_regen_w_predicted`` (W), ``rms_voltage_predicted_v`` (V),
    ``voltage_saturation_fraction_predicted``; the same with an ideal loop (``*_ideal_loop``) and
    with the continuous loop (``*_current_loop``); ``controller_order`` (before/after reduction).
    The supply road's figures are added by :meth:`Design.to_json` under ``supply_road``
    (docs/design-notes.md#json-roads).

    Raises
    ------
    ConfigError : ``design.comfort.min_power_w`` above the road's power input ku q / 2.
    InfeasibleDesign : the LMIs have no solution (e.g. a power demand no controller meets).
    VerificationError : the recovered (or reduced) controller misses what the LMIs promised.
    """
    try:
        return _with_filled_budget(params, scheme, *_with_voltage_margin(params, scheme))
    except InfeasibleDesign as exc:
        status = str(((exc.result or {}).get("solver") or {}).get("status", ""))
        if not (params.design.comfort.current_loop_model and status.startswith("solver_error")):
            raise
    out, _ = _with_voltage_margin(override(params, "design.comfort", current_loop_model=False), scheme)
    note = ("the solver failed numerically on the current-loop design model (clarabel solver_error); "
            "designed with the ideal-loop model instead (as with design.comfort.current_loop_model = "
            "false): the *_current_loop predictions are those with the PI current loop")
    return {**out, "notes": (note, *out["notes"])}


VOLTAGE_RETRIES = 2  # redesigns at a tighter model budget when the exact loop needs more voltage
# design.comfort.fill_voltage_budget: redesign when the exact loop uses less than FILL_BELOW of the
# budget, at a model budget scaled by FILL_TARGET x budget / (exact-loop voltage). At S1's power
# the first design's exact loop uses 21.7-22.0 V of 23 V; the redesign 22.5-22.7 V (never above
# 23 V in 8 perturbed solves), docs/design-notes.md#comfort-energy-design
FILL_BELOW = 0.99   # within 1 % of the budget already: nothing worth a second design
FILL_TARGET = 0.995


def _with_filled_budget(params: Params, scheme: str, out: dict, margin_scale: float) -> dict:
    """``out`` (a design by :func:`_with_voltage_margin` at its model-budget scale ``margin_scale``:
    not 1 when it had to tighten the budget, and then there is nothing to fill), or with ``design.comfort.
    fill_voltage_budget`` a redesign that uses the voltage the first one leaves unused: the LMIs
    bound the RMS voltage through a Lyapunov certificate that the stalled solve leaves loose (at
    S1's power the recovered controller's exact loop uses 21.7 V of a 23 V budget), so the budget is
    scaled up by FILL_TARGET x budget / (exact-loop voltage) for one more design, which is kept only
    if its exact loop meets the configured budget itself (no tolerance) and its W_k RMS is lower.
    The budget then holds by verification (exact Lyapunov, continuous loop), not by the LMIs."""
    cw = params.design.comfort
    if not (cw.fill_voltage_budget and cw.voltage_rms_max is not None and cw.current_loop_model):
        return out
    budget, used = cw.voltage_rms_max, out["extra"]["rms_voltage_predicted_v"]
    if margin_scale != 1.0 or used >= FILL_BELOW * budget:
        return out
    scale = FILL_TARGET * budget / used
    try:
        new = _synthesize_comfort(params, scheme, scale)
    except (InfeasibleDesign, VerificationError):  # LoopModelVoltageError included: keep the first
        return out
    e, e0 = new["extra"], out["extra"]
    if e["rms_voltage_predicted_v"] > budget or e["rms_body_acc_wk_predicted"] >= e0["rms_body_acc_wk_predicted"]:
        return out
    note = (f"fill_voltage_budget: the first design's exact PI loop used {used:.4g} V of "
            f"design.comfort.voltage_rms_max = {budget:g} V; redesigned at a model budget of "
            f"{scale * budget:.4g} V: exact loop {e['rms_voltage_predicted_v']:.4g} V, W_k RMS "
            f"{e0['rms_body_acc_wk_predicted']:.4f} -> {e['rms_body_acc_wk_predicted']:.4f} m/s^2 (the budget "
            "holds by the exact-loop verification, the LMIs certify the model budget)")
    return {**new, "notes": (note, *new["notes"])}


def _with_voltage_margin(params: Params, scheme: str) -> tuple[dict, float]:
    """(:func:`_synthesize_comfort`, the model-budget scale it used); where the exact PI loop needs more RMS voltage than the budget
    (the first-order loop model under-predicts it: 11 % on class E at 60 km/h), redesign with the
    model's budget scaled by budget / (exact-loop voltage) less 1 %, up to :data:`VOLTAGE_RETRIES`
    times; the exact loop is then checked against the configured budget, as always."""
    scale = 1.0
    for attempt in range(VOLTAGE_RETRIES + 1):
        try:
            out = _synthesize_comfort(params, scheme, scale)
        except LoopModelVoltageError as exc:
            if attempt == VOLTAGE_RETRIES:
                raise
            scale = 0.99 * scale / exc.ratio
            continue
        if scale == 1.0:
            return out, scale
        note = (f"the first-order current-loop model under-predicts the RMS voltage on this road: designed "
                f"at a model budget of {scale * params.design.comfort.voltage_rms_max:.4g} V so that the "
                f"exact PI loop meets design.comfort.voltage_rms_max = {params.design.comfort.voltage_rms_max:g} V")
        return {**out, "notes": (note, *out["notes"])}, scale
    raise AssertionError("unreachable")


def _synthesize_comfort(params: Params, scheme: str, voltage_scale: float = 1.0) -> dict:
    from .verify import verify
    ds, cw = params.design, params.design.comfort
    pmax = max_power_bound(params)
    if cw.min_power_w is not None and cw.min_power_w >= pmax:
        raise ConfigError("design.comfort.min_power_w", cw.min_power_w,
                          f"allowed below {pmax:.4g} W, the average power the road puts into the car "
                          f"(ku q / 2 for ISO 8608 class {params.road.iso_class} at {params.road.speed_kmh:g} km/h): "
                          "no controller recovers more")
    rho = params.rho
    aug = augmented_plant(params, scheme, cw, cw.wk_design_order)
    pr = ds.pole_region
    zeta_req = math.cos(math.radians(pr.sector_angle_deg)) if pr.sector_angle_deg > 0 else 0.0
    notes = []
    # The damping sector shares X, Y with the H2 channels and costs comfort through that alone
    # (docs/design-notes.md#comfort-energy-design); the requirement itself is checked exactly on the
    # recovered loop, so the sector LMI is imposed only when the loop designed without it misses it.
    cl_model = bool(cw.current_loop_model)
    # the design model's statistics: with the current loop in it, the Lyapunov figures of the
    # loop the two-layer simulation runs (less the sampling and the supply limit)
    stats = current_loop_statistics if cl_model else comfort_statistics

    def damping(k: StateSpace) -> float:
        """Least damping ratio of the ideal-loop closed loop and (current_loop_model) of the
        closed loop with the current loop: the sector LMI speaks for the design model only."""
        z = _min_damping(np.linalg.eigvals(closed_loop(plant(params, scheme), k).A))
        if cl_model:
            z = min(z, _min_damping(np.linalg.eigvals(current_loop_closed_loop(params, k)[0])))
        return z

    relaxed = replace(pr, max_angle_deg=0.0, min_damping_ratio=0.0)
    for region in ((relaxed, pr) if zeta_req > 0 else (pr,)):
        lm = solve_comfort(params, scheme, aug, rho, region, voltage_scale=voltage_scale)
        k_aug, cond = recover(lm.sol, lm.sp)
        full = k_aug if cl_model else append_integrator(k_aug)
        zeta = damping(full)
        if zeta >= zeta_req:
            break
    if zeta < zeta_req * (1 - 1e-3):
        raise VerificationError(f"{scheme} comfort: verified closed-loop damping ratio {zeta:.4g} is below "
                                f"design.pole_region.min_damping_ratio = {zeta_req:.4g}")
    notes.append(f"closed-loop damping ratio {zeta:.3g} >= {zeta_req:g} verified on the recovered loop"
                 + ("" if region is relaxed or zeta_req == 0 else " (sector LMI imposed)"))
    if cl_model:
        # what the LMIs promise, on their own model (first-order loop, W_k design filter) ...
        st_design = design_model_statistics(params, aug, k_aug)
        _check(params, scheme, full, st_design, "recovered (design model)", 1e-3, voltage_scale)
        # ... and on the exact continuous loop within the first-order model's error
        _check(params, scheme, full, stats(params, full, cw.wk_design_order), "recovered (PI current loop)",
               LOOP_MODEL_TOLERANCE, exact_loop=True)
    else:
        st_design = stats(params, full, cw.wk_design_order)
        _check(params, scheme, full, st_design, "recovered", 1e-3, voltage_scale)
    if st_design.rms_body_acc_wk ** 2 > lm.bounds["comfort"] * (1 + 1e-3) + 1e-9:
        raise VerificationError(f"{scheme} comfort: recovered W_k variance {st_design.rms_body_acc_wk ** 2:.6g} "
                                f"exceeds its LMI bound {lm.bounds['comfort']:.6g}")
    st_full = stats(params, full, 8)
    ctrl, st, hsv = full, st_full, np.zeros(0)
    if cw.reduced_order and cw.reduced_order < full.A.shape[0]:
        red, hsv = hankel_and_reduce(full, cw.reduced_order)
        st_red = stats(params, red, 8)
        _check(params, scheme, red, st_red, f"reduced (order {cw.reduced_order})",
               LOOP_MODEL_TOLERANCE + 0.02 if cl_model else 0.02, exact_loop=cl_model)
        zr = damping(red)
        if zr < zeta_req * (1 - 1e-3):
            raise VerificationError(f"{scheme} comfort: the closed loop with the controller reduced to "
                                    f"design.comfort.reduced_order = {cw.reduced_order} has damping ratio "
                                    f"{zr:.4g} < {zeta_req:.4g}")
        ctrl, st = red, st_red
        notes.append(f"controller reduced by balanced truncation from {full.A.shape[0]} to "
                     f"{red.A.shape[0]} states; W_k RMS {st_full.rms_body_acc_wk:.4f} -> {st_red.rms_body_acc_wk:.4f} "
                     f"m/s^2, recovered power {st_full.avg_power_regen_w:.3f} -> {st_red.avg_power_regen_w:.3f} W "
                     "(reduced closed loop verified again)")
    ver = verify(plant(params, scheme), ctrl, rho)
    if not ver.stable:
        raise VerificationError(f"{scheme} comfort: closed loop with the plant of {scheme} is unstable")
    gamma = float(cw.hinf_bound) if cw.hinf_bound is not None else float(ver.hinf_norm)
    if ver.hinf_norm > gamma * (1 + ds.hinf_tolerance):
        raise VerificationError(f"{scheme} comfort: verified H-infinity norm {ver.hinf_norm:.6g} exceeds "
                                f"design.comfort.hinf_bound = {gamma:.6g}")
    st_cl = st if cl_model else current_loop_statistics(params, ctrl)
    st_id = comfort_statistics(params, ctrl) if cl_model else st
    rr = params.road
    # every road-dependent figure sits beside the road it is for: these are on design_road (the
    # configured [road]); the supply road's voltage is under supply_road (docs/design-notes.md#json-roads)
    extra = {
        "design_road": {"iso_class": rr.iso_class, "speed_kmh": rr.speed_kmh,
                        "intensity_m2_s": road_intensity(params), "power_input_w": max_power_bound(params)},
        "design_model": "current_loop" if cl_model else "ideal_loop",
        "rms_body_acc_wk_predicted": st.rms_body_acc_wk,
        "avg_power_regen_w_predicted": st.avg_power_regen_w,
        "rms_body_acc_predicted": st.rms_body_acc,
        "rms_stroke_predicted_m": st.rms_stroke,
        "rms_force_predicted_n": st.rms_force,
        "rms_voltage_predicted_v": st.rms_voltage,
        "voltage_saturation_fraction_predicted": st.voltage_saturation_predicted,
        "rms_body_acc_wk_predicted_current_loop": st_cl.rms_body_acc_wk,
        "avg_power_regen_w_predicted_current_loop": st_cl.avg_power_regen_w,
        "rms_voltage_predicted_current_loop_v": st_cl.rms_voltage,
        "rms_body_acc_wk_predicted_ideal_loop": st_id.rms_body_acc_wk,
        "avg_power_regen_w_predicted_ideal_loop": st_id.avg_power_regen_w,
        "rms_voltage_predicted_ideal_loop_v": st_id.rms_voltage,
        "controller_order": {"before": int(full.A.shape[0]), "after": int(ctrl.A.shape[0])},
        "hankel_singular_values": hsv.tolist(),
        "min_damping_ratio_closed_loop": _min_damping(ver.closed_loop_poles),
        "comfort": {
            "weights": {"stroke_weight": cw.stroke_weight, "force_weight": cw.force_weight,
                        "energy_weight": cw.energy_weight},
            "min_power_w": cw.min_power_w, "voltage_rms_max_v": cw.voltage_rms_max,
            "peak_constraints": cw.peak_constraints, "hinf_bound": cw.hinf_bound,
            "wk_design_order": cw.wk_design_order,
            "wk_design_max_gain_error_1_20hz": wk_approximation_error(cw.wk_design_order, 1.0, 20.0),
            "lmi_bounds": lm.bounds,
            "rms_body_acc_wk_design_filter": st_design.rms_body_acc_wk,
            "avg_power_identity_w": st.avg_power_identity_w,
        },
    }
    sol = lm.sol
    return {"rho": rho, "gamma": gamma, "controller": ctrl, "verification": ver,
            "solver": {"name": sol.solver, "status": sol.status, "solve_time_s": sol.solve_time_s,
                       "max_lmi_residual": sol.max_residual},
            "split_condition": cond, "notes": tuple(notes), "extra": extra}
