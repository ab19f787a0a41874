"""Benchmark: comfort designs of a front's power demands with the LMI problem reused (its demand in
cvxpy Parameters, :func:`codegen.synthesis.comfort.solve_comfort`) against a fresh build per design.

Both paths run in this process, interleaved demand by demand (the machine's load falls on both
alike); printed: the median design time of each path and their ratio, and whether the two paths
gave the same designs (they must: the solver data are the same value for value).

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
        t0 = time.perf_counter()
        out = C.synthesize_comfort(prm, "S1")
        dt = time.perf_counter() - t0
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
    for _ in range(a.rounds):
        for d in demands:
            prm = P.override(base, "design.comfort", min_power_w=d)
            t_fresh, r_fresh = _design(prm, reuse=False)
            t_reuse, r_reuse = _design(prm, reuse=True)
            times[False].append(t_fresh)
            times[True].append(t_reuse)
            same = same and r_fresh == r_reuse
            print(f"min_power_w {d:6.2f} W: fresh {t_fresh:.3f} s, reused {t_reuse:.3f} s, "
                  f"W_k {r_reuse[0]:.6f} m/s^2, power {r_reuse[1]:.4f} W")
    m_fresh, m_reuse = statistics.median(times[False]), statistics.median(times[True])
    print(f"median design: fresh build {m_fresh:.3f} s, reused problem {m_reuse:.3f} s, "
          f"ratio reused / fresh {m_reuse / m_fresh:.3f} (load average {os.getloadavg()[0]:.2f})")
    print("designs identical on both paths: " + ("yes" if same else "NO"))


if __name__ == "__main__":
    main()
