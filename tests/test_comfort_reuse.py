"""A comfort problem re-solved for another demand (codegen.synthesis.comfort.solve_comfort keeps it
with the demand in cvxpy Parameters) gives the design a fresh build with the demand as constants
gives: the same controller to the last bit, and the problem is built once."""

from __future__ import annotations

import numpy as np

from codegen import params as P
from codegen.synthesis import comfort as C

DEMANDS = (6.417891884055695, 2.4)   # W: a 6-point front's level (its b entry rounds differently
                                     # if cvxpy computes ku q / 2 - P_min) and another
KEEP = C.COMPILED_KEEP                 # the default, read before any test patches it


def _designs(monkeypatch, keep: int) -> tuple[list, int]:
    monkeypatch.setattr(C, "COMPILED_KEEP", keep)
    C._COMPILED.__dict__.clear()
    builds = []
    real = C._build_comfort

    def counting(*a, **k):
        builds.append(1)
        return real(*a, **k)

    monkeypatch.setattr(C, "_build_comfort", counting)
    base = P.load(None)
    out = [C.synthesize_comfort(P.override(base, "design.comfort", min_power_w=d), "S1") for d in DEMANDS]
    monkeypatch.setattr(C, "_build_comfort", real)
    return out, len(builds)


def test_re_solved_problem_gives_the_fresh_build_design(monkeypatch):
    fresh, n_fresh = _designs(monkeypatch, 0)
    reused, n_reused = _designs(monkeypatch, KEEP)
    assert n_fresh == len(DEMANDS) and n_reused == 1
    for f, r in zip(fresh, reused):
        for m in ("A", "B", "C", "D"):
            assert np.array_equal(getattr(f["controller"], m), getattr(r["controller"], m))
        assert f["extra"]["rms_body_acc_wk_predicted"] == r["extra"]["rms_body_acc_wk_predicted"]
        assert f["extra"]["avg_power_regen_w_predicted"] == r["extra"]["avg_power_regen_w_predicted"]
        assert f["solver"]["status"] == r["solver"]["status"]
    C._COMPILED.__dict__.clear()
