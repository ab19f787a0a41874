"""The bench link's cycle maps (susp_hil.h): the drive's inputs over a cycle from the plant's
linear response, checked against a plain step-by-step integration of the plant."""

from __future__ import annotations

import numpy as np
import pytest

from codegen.canbus.plant_node import PlantNode, cycle_maps
from codegen.canbus.nodes import HIL
from codegen.params import load
from codegen.simulate import _plant_matrices

P = load(None)


def _integrate(Phi, Gu, Gw, s0, w, u, m_sub):
    """(N, 2) drive inputs (current, body - wheel velocity) at each sample start, step by step."""
    s = s0.copy()
    y = []
    for j, U in enumerate(u):
        y.append((s[4], s[1] - s[3]))
        for m in range(m_sub):
            s = Phi @ s + Gu * U + Gw * w[j * m_sub + m]
    return np.array(y)


@pytest.mark.parametrize("m_sub", [1, 3])
def test_cycle_maps_reproduce_the_step_by_step_plant(m_sub):
    n_sub = int(round(P.sampling.rate_lower / P.sampling.rate_upper))
    h = 1.0 / P.sampling.rate_lower / m_sub
    Phi, Gu, Gw, _ = _plant_matrices(P, None, False, h)
    F, W, markov, T = cycle_maps(Phi, Gu, Gw, m_sub, n_sub)
    rng = np.random.default_rng(7)
    for _ in range(5):
        s0 = rng.normal(size=Phi.shape[0]) * np.array([0.02, 0.3, 0.005, 0.5, 10.0])[:Phi.shape[0]]
        w = rng.normal(size=n_sub * m_sub) * 0.5          # road velocity, m/s
        u = rng.uniform(-48.0, 48.0, size=n_sub)          # V
        want = _integrate(Phi, Gu, Gw, s0, w, u, m_sub)
        got = (F.reshape(2 * n_sub, -1) @ s0 + W.reshape(2 * n_sub, -1) @ w).reshape(n_sub, 2) + T @ u
        scale = np.abs(want).max(axis=0)
        # one cycle's maps (Markov parameters) vs the step-by-step recursion: summation order over <= 10 steps
        # of 5 terms, ~50 eps; 1e-12 ~ 4500 eps of each signal's scale
        assert np.all(np.abs(got - want) <= 1e-12 * scale + 1e-15), np.abs(got - want).max(axis=0)
    # the voltage acts on the current within one sample and never on the past
    assert markov[0, 0] > 0.0
    assert np.all(np.triu(T[:, 0, :]) == 0.0) and np.all(np.triu(T[:, 1, :]) == 0.0)


def test_bench_frames_are_64_byte_can_fd_with_cycle_and_part_headers():
    stream = bytes(range(200))
    frames = PlantNode._parts(HIL["sense_id"], 123456, stream)
    body = HIL["frame_len"] - HIL["header_len"]
    assert len(frames) == -(-len(stream) // body)
    got = b""
    for p, fr in enumerate(frames):
        assert len(fr) == 72                               # struct canfd_frame
        assert int.from_bytes(fr[0:4], "little") == HIL["sense_id"] and fr[4] == 64
        data = fr[8:72]
        assert int.from_bytes(data[0:4], "little") == 123456 and data[4] == p
        got += data[HIL["header_len"]:]
    assert got[:len(stream)] == stream and not any(got[len(stream):])
