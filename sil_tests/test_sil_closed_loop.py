"""Closed-loop SIL: the generated C controllers (ctypes) in codegen.simulate's loop with the Python
plant, against the same loop with the Python reference controllers of the emitted design.

Metrics of codegen.energy.metrics must agree to 1e-9 relative (double) and 1e-3 relative (float),
on the bump and on 60 s of class-C road. ``energy_balance_rel_error`` is excluded: it is the
residual of the energy bookkeeping itself (a ratio of round-off to energy), not a closed-loop metric.

The SIL runs use the simulator's C engine, which calls the generated step functions through their
addresses (``c_step``); ``test_fast_path_equals_generic_python_loop`` checks that path against the
generic Python loop's operations (ctypes calls of ``step``, numpy's plant recursion) so that it
cannot silently diverge: the controller outputs bit for bit, the plant within a bound derived from
the arithmetic.
"""

from __future__ import annotations

import numpy as np
import pytest

from codegen import params as P
from codegen import road as R
from codegen.discretize import DiscreteStateSpace
from codegen.energy import metrics
from codegen.simulate import DiscreteLower, DiscreteUpper, simulate
from silcommon import emission, library

EXCLUDED = {"energy_balance_rel_error"}


def _compare(m_sil: dict, m_ref: dict, rtol: float) -> list[str]:
    bad = []
    for k, ref in m_ref.items():
        if k in EXCLUDED:
            continue
        got = m_sil[k]
        if isinstance(ref, bool) or isinstance(ref, str):
            if got != ref:
                bad.append(f"{k}: {got!r} != {ref!r}")
        elif isinstance(ref, (int, float, np.floating)):
            if not abs(got - ref) <= rtol * abs(ref) + 1e-300:
                bad.append(f"{k}: {got!r} vs {ref!r} (rel {abs(got - ref) / max(abs(ref), 1e-300):.2e})")
    return bad


def _closed_loops(scheme, precision, road):
    prm = P.load(None)
    dd = emission(scheme, precision).discrete
    L = library(scheme, precision, "gcc")
    res_sil = simulate(prm, road, L.upper(), L.lower(), label=scheme)
    assert res_sil.engine == "c"  # the fast path: the kernel calls the generated C itself
    up = DiscreteUpper(DiscreteStateSpace(dd.Ad, dd.Bd, dd.Cd, dd.Dd, dd.ts_upper), prm)
    up.i_max = dd.i_max  # the limit as emitted (10 significant digits)
    res_ref = simulate(prm, road, up, DiscreteLower(dd.current_loop), label=scheme)
    return metrics(res_sil), metrics(res_ref)


# double: the C and the Python reference differ in summation order only (~1e-16 per step), measured
# <= 4.3e-12 relative over every metric of S1-S3 on the bump (2026-12-15, damped designs): 1e-9.
# float: binary32 coefficients and states (2^-24 relative) amplified by the controller's slowest mode,
# 1 / (1 - max|z|) (docs/design-notes.md#controller-poles-sampling); measured <= 1.5e-5 (S1): 1e-3
@pytest.mark.parametrize("precision,rtol", [("double", 1e-9), ("float", 1e-3)])
@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_bump_metrics_equal_python_closed_loop(scheme, precision, rtol):
    m_sil, m_ref = _closed_loops(scheme, precision, R.bump(P.load(None)))
    assert m_ref["peak_body_acc"] > 1.0  # the bump excites the loop
    bad = _compare(m_sil, m_ref, rtol)
    assert not bad, bad


@pytest.mark.slow
@pytest.mark.parametrize("precision,rtol", [("double", 1e-9), ("float", 1e-3)])   # as for the bump (above)
@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_class_c_road_60s_metrics_equal_python_closed_loop(scheme, precision, rtol):
    m_sil, m_ref = _closed_loops(scheme, precision, R.iso8608("C", 30.0, 60.0, seed=0))
    # the duration is n steps x h: a few ulps of 60 s
    assert m_ref["duration_s"] >= 60.0 - 1e-9
    bad = _compare(m_sil, m_ref, rtol)
    assert not bad, bad


def _road(kind: str):
    return R.bump(P.load(None)) if kind == "bump" else R.iso8608("C", 30.0, 10.0, seed=2)


def _plant_replay_bound(Phi: np.ndarray, Gu: np.ndarray, Gw: np.ndarray, x: np.ndarray, u: np.ndarray,
                        w: np.ndarray) -> np.ndarray:
    """Largest difference, per plant state, between two evaluations of x+ = Phi x + (Gu u + Gw w)
    that differ only in the summation order of the dot products (the C kernel's loop vs numpy).

    Each evaluation is the exact value times (1 + theta) with |theta| <= gamma_n = n u / (1 - n u),
    n = 7 terms, u = 2**-53 (Higham, Accuracy and Stability of Numerical Algorithms, 2nd ed., eq.
    3.5), so one step differs by r <= 2 gamma_7 (|Phi||x| + |Gu u| + |Gw w|). Through the stable
    plant the differences add up to at most sum_k |Phi^k| r (elementwise, k < number of steps).
    """
    n_terms = Phi.shape[1] + 2
    gamma = n_terms * 2.0**-53 / (1 - n_terms * 2.0**-53)
    r = 2 * gamma * np.max(np.abs(x) @ np.abs(Phi).T + np.abs(np.outer(u, Gu)) + np.abs(np.outer(w, Gw)), axis=0)
    P, total = np.eye(Phi.shape[0]), np.eye(Phi.shape[0])
    for _ in range(len(u) - 1):
        P = Phi @ P
        total += np.abs(P)
        if np.max(np.abs(P)) < 1e-18:     # the remaining terms add less than one ulp of the sum (>= 1)
            break
    return total @ r


@pytest.mark.parametrize("road_kind", ["bump", "iso8608"])
@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_fast_path_equals_generic_python_loop(scheme, precision, road_kind):
    """The C engine calling the generated C directly == the generic Python loop's operations.

    The two engines run the same generated step functions; they differ only in the plant's
    arithmetic order (the kernel's loop vs numpy), and a float controller rounds its inputs to
    binary32, where one ulp of difference in the plant can flip a rounding. So the two parts are
    checked apart, each exactly where it can be:

    - the controllers, bit for bit: the generated steps called through ctypes (the Python loop's
      path) with the states the fast path recorded, at the instants the Python loop calls them,
      give the fast path's i_ref and U exactly (a controller called one sample early or late, or
      fed the wrong state, differs);
    - the plant: the fast path's states equal numpy's recursion of the recorded U and road within
      the bound that follows from the arithmetic (:func:`_plant_replay_bound`).
    """
    from codegen.simulate import _plant_matrices
    prm = P.load(None)
    road = _road(road_kind)
    L = library(scheme, precision, "gcc")
    fast = simulate(prm, road, L.upper(), L.lower(), label=scheme, engine="c")
    assert fast.engine == "c"
    m, n = fast.substeps, len(fast.lower_u)
    ratio = int(round(fast.ts_upper / fast.ts_lower))
    x_k = np.column_stack([fast.states, fast.current])[::m][:n]   # plant state at each lower instant
    up, lo = L.upper(), L.lower()
    up.reset()
    lo.reset()
    i_ref, U, hold = np.empty(n), np.empty(n), 0.0
    for k in range(n):
        if k % ratio == 0:
            hold = up.step(x_k[k, :2])
        i_ref[k] = hold
        U[k] = lo.step(hold, x_k[k, 4])
    assert np.array_equal(fast.lower_i_meas, x_k[:, 4])
    assert np.array_equal(fast.lower_i_ref, i_ref), np.max(np.abs(fast.lower_i_ref - i_ref))
    assert np.array_equal(fast.lower_u, U), np.max(np.abs(fast.lower_u - U))
    # the replay is not vacuous: fed the state one lower sample late, the upper controller differs
    late = L.upper()
    late.reset()
    i_late = np.array([late.step(x_k[max(k - 1, 0), :2]) for k in range(0, n, ratio)])
    assert not np.array_equal(i_late, i_ref[::ratio])

    Phi, Gu, Gw, _ = _plant_matrices(prm, None, False, fast.ts_lower / m)
    w = np.ascontiguousarray(road.velocity_avg(fast.t))[:n * m]
    u = np.repeat(fast.lower_u, m)
    x = np.empty((n * m + 1, Phi.shape[0]))
    x[0] = 0.0
    for j in range(n * m):
        x[j + 1] = Phi @ x[j] + (Gu * u[j] + Gw * w[j])
    got = np.column_stack([fast.states, fast.current])
    bound = _plant_replay_bound(Phi, Gu, Gw, x[:-1], u, w)
    dev = np.max(np.abs(got - x), axis=0)
    assert np.all(dev <= bound), (dev, bound)
    # the bound discriminates: U one lower sample late moves the states by far more than it
    x_late = x.copy()
    u_late = np.repeat(np.concatenate([[0.0], fast.lower_u[:-1]]), m)
    for j in range(n * m):
        x_late[j + 1] = Phi @ x_late[j] + (Gu * u_late[j] + Gw * w[j])
    assert np.max(np.abs(x_late - x), axis=0)[4] > 100 * bound[4]
