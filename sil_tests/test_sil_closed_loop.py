"""Closed-loop SIL: the generated C controllers (ctypes) in codegen.simulate's loop with the Python
plant, against the same loop with the Python reference controllers of the emitted design.

Metrics of codegen.energy.metrics must agree to 1e-9 relative (double) and 1e-3 relative (float),
on the bump and on 60 s of class-C road. ``energy_balance_rel_error`` is excluded: it is the
residual of the energy bookkeeping itself (a ratio of round-off to energy), not a closed-loop metric.

The SIL runs use the simulator's C engine, which calls the generated step functions through their
addresses (``c_step``); ``test_fast_path_equals_generic_python_loop`` checks that path against the
generic Python loop (ctypes calls of ``step``) so that it cannot silently diverge.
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


@pytest.mark.parametrize("precision,rtol", [("double", 1e-9), ("float", 1e-3)])
@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_bump_metrics_equal_python_closed_loop(scheme, precision, rtol):
    m_sil, m_ref = _closed_loops(scheme, precision, R.bump(P.load(None)))
    assert m_ref["peak_body_acc"] > 1.0  # the bump excites the loop
    bad = _compare(m_sil, m_ref, rtol)
    assert not bad, bad


@pytest.mark.slow
@pytest.mark.parametrize("precision,rtol", [("double", 1e-9), ("float", 1e-3)])
@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_class_c_road_60s_metrics_equal_python_closed_loop(scheme, precision, rtol):
    m_sil, m_ref = _closed_loops(scheme, precision, R.iso8608("C", 30.0, 60.0, seed=0))
    assert m_ref["duration_s"] >= 60.0 - 1e-9
    bad = _compare(m_sil, m_ref, rtol)
    assert not bad, bad


def _road(kind: str):
    return R.bump(P.load(None)) if kind == "bump" else R.iso8608("C", 30.0, 10.0, seed=2)


@pytest.mark.parametrize("road_kind", ["bump", "iso8608"])
@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("scheme", ["S1", "S2", "S3"])
def test_fast_path_equals_generic_python_loop(scheme, precision, road_kind):
    """The C engine calling the generated C directly == the Python loop calling it through ctypes.

    Both call the same step functions on their own instances at the same instants with the same
    rounding of the arguments; they differ only in the plant's arithmetic order (numpy's dot product
    vs the kernel's loop, ~1e-16 relative per step), hence 1e-9 of each signal's peak. A controller
    called one sample early or late, or with other arguments, is off by far more (checked below
    with the other precision's C: the smallest change of the controller there is).
    """
    prm = P.load(None)
    road = _road(road_kind)
    L = library(scheme, precision, "gcc")
    fast = simulate(prm, road, L.upper(), L.lower(), label=scheme, engine="c")
    slow = simulate(prm, road, L.upper(), L.lower(), label=scheme, engine="python")
    assert (fast.engine, slow.engine) == ("c", "python")

    def dev(a, b):
        return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))

    pairs = {"states": (fast.states, slow.states), "current": (fast.current, slow.current),
             "i_ref": (fast.lower_i_ref, slow.lower_i_ref), "U": (fast.lower_u, slow.lower_u)}
    bad = {k: dev(a, b) for k, (a, b) in pairs.items() if not dev(a, b) <= 1e-9}
    assert not bad, bad
    m_fast, m_slow = metrics(fast), metrics(slow)
    # energy_magnetic_change_j = L (I_end^2 - I_0^2) / 2 is ~4e-9 J after the bump (I_end ~1e-4 A):
    # in float, a one-ulp difference of the last (tiny) i_ref moves it by ~1e-7 relative; the
    # anti-windup report passes the plant's current to the controller, whose 1e-16 engine
    # difference can flip such an ulp. Compared in J instead (1e-12 J).
    assert abs(m_fast["energy_magnetic_change_j"] - m_slow["energy_magnetic_change_j"]) <= 1e-12
    m_fast.pop("energy_magnetic_change_j")
    m_slow.pop("energy_magnetic_change_j")
    assert not _compare(m_fast, m_slow, 1e-9), _compare(m_fast, m_slow, 1e-9)
    # the tolerance discriminates: the other precision of the same design (1e-6..1e-5) is far outside
    other = library(scheme, "float" if precision == "double" else "double", "gcc")
    alt = simulate(prm, road, other.upper(), other.lower(), label=scheme, engine="c")
    assert dev(alt.lower_u, slow.lower_u) > 100 * 1e-9
