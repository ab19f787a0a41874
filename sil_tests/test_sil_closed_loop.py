"""Closed-loop SIL: the generated C controllers (ctypes) in codegen.simulate's loop with the Python
plant, against the same loop with the Python reference controllers of the emitted design.

Metrics of codegen.energy.metrics must agree to 1e-9 relative (double) and 1e-3 relative (float),
on the bump and on 60 s of class-C road. ``energy_balance_rel_error`` is excluded: it is the
residual of the energy bookkeeping itself (a ratio of round-off to energy), not a closed-loop metric.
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
    res_sil = simulate(prm, road, L.upper(), L.lower(), label=scheme, engine="python")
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
