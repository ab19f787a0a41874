"""The SIL scenarios once under -fsanitize=address,undefined.

A sanitized shared object cannot be loaded into the (non-sanitized) Python interpreter without
LD_PRELOAD, so the same shim is linked with a ``main`` into a file-fed driver executable
(:func:`codegen.sil.compile_driver`). Every block of every default design (double and float) runs
the inputs of the back-to-back tests (bump and class-C sensor sequences, random bounded inputs) plus
the fault and saturation inputs (NaN, +/-Inf, out of range, demands beyond the limits); the test
fails on any sanitizer report (non-empty stderr or non-zero exit) and checks that the sanitized
outputs equal those of the ctypes library built without sanitizers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from codegen import sil
from silcommon import ctrl_inputs, emission, library, lower_inputs, upper_inputs


def _with_faults(X: np.ndarray, scale: np.ndarray) -> np.ndarray:
    extra = []
    for j in range(X.shape[1]):
        for v in (math.nan, math.inf, -math.inf, 1.5 * scale[j], -1.5 * scale[j], 0.99 * scale[j]):
            row = X[min(5, len(X) - 1)].copy()
            row[j] = v
            extra.append(row)
    return np.vstack([X[:100], np.array(extra), X[100:]])


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
@pytest.mark.parametrize("precision", ["double", "float"])
def test_sil_scenarios_under_asan_ubsan(precision, compiler):
    for scheme in ("S1", "S2", "S3"):
        em = emission(scheme, precision)
        dd = em.discrete
        exe = sil.compile_driver(em.files, compiler, sanitize=True)
        L = library(scheme, precision, compiler)
        blocks = {
            "upper": (L.upper(), [upper_inputs(scheme, k) for k in ("bump", "road", "random")],
                      np.array([dd.ranges.stroke, dd.ranges.body_velocity])),
            "current": (L.lower(), [lower_inputs(scheme, k) for k in ("bump", "random")],
                        np.array([dd.i_max, dd.ranges.current])),
            "ctrl": (L.two_layer(), [ctrl_inputs(scheme, k) for k in ("bump", "random")],
                     np.array([dd.ranges.stroke, dd.ranges.body_velocity, dd.ranges.current])),
        }
        for block, (obj, seqs, scale) in blocks.items():
            X = _with_faults(np.vstack(seqs), scale)
            out, st = sil.run_driver(exe, block, X)  # raises on any sanitizer report
            obj.reset()
            ref, st_ref = obj.run(X)
            assert np.array_equal(st, st_ref), (scheme, block)
            np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)),
                                       err_msg=f"{scheme} {block}")
            assert np.any(st & 1) and np.any(st & 2), "fault paths exercised"


def test_driver_reports_a_sanitizer_error():
    """The harness really detects a report: a deliberately out-of-bounds shim write fails."""
    em = emission("S1", "double")
    files = dict(em.files)
    src = files["regen_s1_upper.c"].decode()
    # inject an out-of-bounds read of the state array into reset (test-only mutation)
    src = src.replace("    s->status = 0u;\n    s->faults = 0u;\n}",
                      "    s->status = 0u;\n    s->faults = (unsigned int)s->xi[REGEN_S1_UPPER_NSTATES + 40];\n}", 1)
    files["regen_s1_upper.c"] = src.encode()
    exe = sil.compile_driver(files, "gcc", sanitize=True)
    with pytest.raises(sil.SilError, match="AddressSanitizer|runtime error"):
        sil.run_driver(exe, "upper", np.zeros((4, 2)))
