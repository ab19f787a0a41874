"""Benchmark: comfort designs of a front's power demands with the LMI problem reused (its demand in
cvxpy Parameters, :func:`codegen.synthesis.comfort.solve_comfort`) against a fresh build per design.

Both paths run in this process, interleaved demand by demand (the machine's load falls on both
alike), timed in CPU seconds of this process (less disturbed than wall time on a shared machine;
the solver runs on one thread). The reused path's first design builds the problem (a front's worker
pays that once); printed: the CPU time of the further designs on each path and the median ratio
per demand, the first design's, and whether the two paths gave the same designs (they must: the
solver data are the same value for value).

Usage: python bench/comfort_reuse.py [--demands 2.4,6.4,10.9,14.4] [--rounds 2]
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import _benchpath  # noqa: E402  (must precede `import codegen`: puts the checkout first on sys.path)

del _benchpath

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

from codegen import params as P  # noqa: E402
from codegen.synthesis import comfort as C  # noqa: E402


def _design(prm, reuse: bool) -> tuple[float, tuple]:
    keep = C.COMPILED_KEEP
    C.COMPILED_KEEP = keep if reuse else 0          # 0: every problem dropped, built afresh
    try:
        t0 = time.process_time()
        out = C.synthesize_comfort(prm, "S1")
        dt = time.process_time() - t0
    finally:
        C.COMPILED_KEEP = keep
    x = out["extra"]
    return dt, (x["rms_body_acc_wk_predicted"], x["avg_power_regen_w_predicted"], out["controller"].A.tobytes())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demands", default="2.4,6.4,10.9,14.4", help="power demands (W), comma separated")
    ap.add_argument("--rounds", type=int, default=2, help="passes over the demands")
    a = ap.parse_args()
    base = P.load(None)
    demands = [float(v) for v in a.demands.split(",")]
    C.synthesize_comfort(P.override(base, "design.comfort", min_power_w=demands[0]), "S1")  # imports, JIT
    times = {True: [], False: []}
    same = True
    C._COMPILED.__dict__.clear()    # the reused path starts with a build, as a worker does
    for _ in range(a.rounds):
        for d in demands:
            prm = P.override(base, "design.comfort", min_power_w=d)
            t_fresh, r_fresh = _design(prm, reuse=False)
            t_reuse, r_reuse = _design(prm, reuse=True)
            times[False].append(t_fresh)
            times[True].append(t_reuse)
            same = same and r_fresh == r_reuse
            print(f"min_power_w {d:6.2f} W: CPU fresh {t_fresh:.3f} s, reused {t_reuse:.3f} s, "
                  f"W_k {r_reuse[0]:.6f} m/s^2, power {r_reuse[1]:.4f} W")
    fresh, reused = times[False][1:], times[True][1:]
    ratio = statistics.median(r / f for f, r in zip(fresh, reused))   # per demand: the pair shares the load
    print(f"first design (the reused path builds): CPU fresh {times[False][0]:.3f} s, reused "
          f"{times[True][0]:.3f} s")
    print(f"further designs: CPU fresh build {sum(fresh):.3f} s, reused problem {sum(reused):.3f} s in all; "
          f"ratio reused / fresh {ratio:.3f} (median per demand; load average {os.getloadavg()[0]:.2f})")
    print("designs identical on both paths: " + ("yes" if same else "NO"))


if __name__ == "__main__":
    main()
