"""Shared, memoised emissions, compiled libraries and input scenarios of the SIL suite
(imported by the sil_tests modules as ``silcommon``)."""

from __future__ import annotations

import functools

import numpy as np

from codegen import params as P
from codegen import road as R

SCHEMES = ("S1", "S2", "S3")
PRECISIONS = ("double", "float")
COMPILERS = ("gcc", "clang")


@functools.lru_cache(maxsize=None)
def emission(scheme: str, precision: str = "float", **opts):
    from codegen.emit import build
    return build(P.load(None), scheme, precision=precision, **opts)


@functools.lru_cache(maxsize=None)
def library(scheme: str, precision: str = "float", compiler: str = "gcc"):
    from codegen import sil
    return sil.load(emission(scheme, precision), compiler)


@functools.lru_cache(maxsize=None)
def reference_run(scheme: str, road_kind: str):
    """Closed loop of the Python reference controllers (the emitted matrices): gives realistic
    sensor sequences for the open-loop back-to-back tests."""
    from codegen.discretize import DiscreteStateSpace
    from codegen.simulate import DiscreteLower, DiscreteUpper, simulate

    prm = P.load(None)
    dd = emission(scheme, "double").discrete
    up = DiscreteUpper(DiscreteStateSpace(dd.Ad, dd.Bd, dd.Cd, dd.Dd, dd.ts_upper), prm)
    lo = DiscreteLower(dd.current_loop)
    rd = R.bump(prm) if road_kind == "bump" else R.iso8608("C", 30.0, 60.0, seed=0)
    return simulate(prm, rd, up, lo, label=scheme)


def upper_inputs(scheme: str, kind: str) -> np.ndarray:
    """(n, 2) [stroke, body velocity] at the upper rate: from the bump or class-C closed loop, or
    random bounded (uniform within half the plausibility ranges)."""
    dd = emission(scheme, "double").discrete
    if kind == "random":
        rng = np.random.default_rng(1234)
        n = 20000
        return np.column_stack([rng.uniform(-0.5, 0.5, n) * dd.ranges.stroke,
                                rng.uniform(-0.5, 0.5, n) * dd.ranges.body_velocity])
    res = reference_run(scheme, kind)
    step = dd.ratio * res.substeps
    return np.ascontiguousarray(res.states[:-1:step, :2])


def lower_inputs(scheme: str, kind: str) -> np.ndarray:
    """(n, 2) [i_ref, i_meas] at the lower rate (closed loop), or random bounded."""
    dd = emission(scheme, "double").discrete
    if kind == "random":
        rng = np.random.default_rng(4321)
        n = 20000
        return np.column_stack([rng.uniform(-1.2, 1.2, n) * dd.i_max, rng.uniform(-2.0, 2.0, n) * dd.i_max])
    res = reference_run(scheme, kind)
    return np.column_stack([res.lower_i_ref, res.lower_i_meas])


def ctrl_inputs(scheme: str, kind: str) -> np.ndarray:
    """(n, 3) [stroke, body velocity, i_meas] at the lower rate."""
    dd = emission(scheme, "double").discrete
    if kind == "random":
        rng = np.random.default_rng(99)
        n = 20000
        return np.column_stack([rng.uniform(-0.5, 0.5, n) * dd.ranges.stroke,
                                rng.uniform(-0.5, 0.5, n) * dd.ranges.body_velocity,
                                rng.uniform(-2.0, 2.0, n) * dd.i_max])
    res = reference_run(scheme, kind)
    st = res.states[:-1:res.substeps, :2]
    return np.column_stack([st, res.lower_i_meas])


def run_reference_upper(dd, Y):
    """Python reference over Y: (outputs, states before each step, status)."""
    ref = dd.upper_reference()
    out = np.empty(len(Y))
    X = np.empty((len(Y), dd.nk))
    st = np.empty(len(Y), int)
    for k, y in enumerate(Y):
        X[k] = ref.xi
        out[k] = ref.step(y)
        st[k] = ref.status
    return out, X, st


def run_reference_lower(dd, U):
    ref = dd.lower_reference()
    out = np.empty(len(U))
    st = np.empty(len(U), int)
    for k, (a, b) in enumerate(U):
        out[k] = ref.step(a, b)
        st[k] = ref.status
    return out, st


def run_reference_ctrl(dd, V):
    ref = dd.two_layer_reference()
    out = np.empty(len(V))
    for k, v in enumerate(V):
        out[k] = ref.step(v[:2], v[2])
    return out
