"""Monte-Carlo verification campaigns of the generated C in the loop, on dask.distributed.

A campaign is a list of *cases*. Each case is self-contained: it carries the emitted C sources as
bytes (compiled on the worker into the SIL cache, :func:`codegen.sil.compile_library`), the
nominal parameters as a dict and everything drawn for it (road class, speed and seed or a bump
height, a parameter point of the ``[robust]`` box, sensor noise levels and offsets, a dropout
probability). Its random sequences (sensor noise, dropouts) come from
``numpy.random.SeedSequence(campaign_seed, spawn_key=(index,))``, so a case gives the same result
on any worker and ``--seed S --only INDEX`` reproduces it alone.

The closed loop of a case is a small C harness linked with the emission: the exact ZOH plant
(quarter car + winding current, the case's parameters) steps at the current-loop rate; the upper
controller reads stroke and body velocity with the case's offset and white noise (a dropped sample
repeats the last reading) and its i_ref feeds the generated current loop, which reads the current
with noise. The metrics are :func:`codegen.energy.metrics` of the true (noise-free) plant.

Pass: every constraint peak <= 1 (stroke, tyre load, force), finite states and no controller fault.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError

RESULT_COLUMNS = ("index", "kind", "iso_class", "speed_kmh", "road_seed", "bump_height_m", "noise_stroke_m",
                  "noise_velocity_m_s", "offset_stroke_m", "offset_velocity_m_s", "noise_current_a",
                  "dropout_prob", "params", "passed", "peak_stroke_ratio", "peak_tyre_load_ratio",
                  "peak_force_ratio", "rms_body_acc_wk", "avg_power_regen_w", "voltage_saturation_fraction",
                  "upper_faults", "finite")


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign draws from (CAMPAIGN.toml keys; units in the names)."""

    scheme: str = "S1"
    mode: str = "paper"
    precision: str = "float"
    cases: int = 100
    seed: int = 0
    duration_s: float = 10.0
    classes: tuple[str, ...] = ("A", "B", "C", "D", "E")
    speeds_kmh: tuple[float, float] = (20.0, 80.0)
    bump_fraction: float = 0.3
    bump_heights_m: tuple[float, ...] = (0.02, 0.05, 0.08, 0.10)
    sample_box: bool = True
    noise_stroke_m: float = 2e-4
    noise_velocity_m_s: float = 5e-3
    offset_stroke_m: float = 1e-3
    offset_velocity_m_s: float = 1e-2
    noise_current_a: float = 0.05
    dropout_prob: float = 0.01


_LIMITS = {"cases": (1, 10**7), "seed": (0, 2**63 - 1), "duration_s": (0.01, 3600.0),
           "bump_fraction": (0.0, 1.0), "noise_stroke_m": (0.0, 0.01), "noise_velocity_m_s": (0.0, 1.0),
           "offset_stroke_m": (0.0, 0.02), "offset_velocity_m_s": (0.0, 1.0), "noise_current_a": (0.0, 10.0),
           "dropout_prob": (0.0, 0.9)}


def load_spec(path: str | Path | None, **overrides) -> CampaignSpec:
    """CAMPAIGN.toml (``[campaign]`` table or top level) -> :class:`CampaignSpec`, validated."""
    data: dict = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError("CAMPAIGN", str(path), f"cannot be read ({exc.strerror})") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError("CAMPAIGN", str(path), f"is not valid TOML ({exc})") from None
        data = data.get("campaign", data)
    data.update({k: v for k, v in overrides.items() if v is not None})
    known = CampaignSpec.__dataclass_fields__
    kw = {}
    for k, v in data.items():
        if k not in known:
            raise ConfigError(f"campaign.{k}", v, "unknown key; allowed keys: " + ", ".join(known))
        default = getattr(CampaignSpec, k)
        if isinstance(default, tuple):
            if not isinstance(v, (list, tuple)) or not v:
                raise ConfigError(f"campaign.{k}", v, "allowed a non-empty array")
            v = tuple(v)
        kw[k] = v
    spec = CampaignSpec(**kw)
    for k, (lo, hi) in _LIMITS.items():
        v = getattr(spec, k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi) or (
                isinstance(lo, int) and not isinstance(v, int)):
            raise ConfigError(f"campaign.{k}", v, f"allowed [{lo:g}, {hi:g}]")
    for c in spec.classes:
        if c not in "ABCDEFGH" or len(c) != 1:
            raise ConfigError("campaign.classes", list(spec.classes), "allowed ISO 8608 classes A-H")
    lo, hi = spec.speeds_kmh if len(spec.speeds_kmh) == 2 else (0, -1)
    if not 0 < lo <= hi <= 300:
        raise ConfigError("campaign.speeds_kmh", list(spec.speeds_kmh), "allowed [lo, hi] in (0, 300] km/h")
    if not all(isinstance(h, (int, float)) and 0 < h <= 0.5 for h in spec.bump_heights_m):
        raise ConfigError("campaign.bump_heights_m", list(spec.bump_heights_m), "allowed heights in (0, 0.5] m")
    if spec.scheme not in ("S1", "S2", "S3"):
        raise ConfigError("campaign.scheme", spec.scheme, "allowed S1, S2 or S3")
    if spec.precision not in ("float", "double"):
        raise ConfigError("campaign.precision", spec.precision, "allowed float or double (SIL)")
    return spec


def make_cases(spec: CampaignSpec, params, emission, only: int | None = None) -> list[dict]:
    """The campaign's cases (or the one ``only``), each a picklable, self-contained dict."""
    from . import robust as R
    files = {k: v for k, v in emission.files.items() if k.endswith((".c", ".h"))}
    dd = emission.discrete
    common = {"files": files, "prefix": emission.prefix, "precision": emission.precision,
              "params": params.to_dict(), "ratio": int(round(dd.ts_upper / dd.ts_lower)),
              "ts_lower": float(dd.ts_lower), "duration_s": float(spec.duration_s), "campaign_seed": spec.seed}
    b = R.box(params) if spec.sample_box else {}
    idx = range(spec.cases) if only is None else [only]
    cases = []
    for i in idx:
        rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(i, 0)))
        kind = "bump" if rng.random() < spec.bump_fraction else "road"
        c = dict(common, index=int(i), kind=kind,
                 iso_class=str(rng.choice(list(spec.classes))),
                 speed_kmh=float(rng.uniform(*spec.speeds_kmh)), road_seed=int(rng.integers(0, 2**31)),
                 bump_height_m=float(rng.choice(list(spec.bump_heights_m))),
                 point={k: float(rng.uniform(lo, hi)) for k, (_, lo, hi) in b.items()},
                 noise_stroke_m=float(spec.noise_stroke_m * rng.random()),
                 noise_velocity_m_s=float(spec.noise_velocity_m_s * rng.random()),
                 offset_stroke_m=float(spec.offset_stroke_m * rng.uniform(-1, 1)),
                 offset_velocity_m_s=float(spec.offset_velocity_m_s * rng.uniform(-1, 1)),
                 noise_current_a=float(spec.noise_current_a * rng.random()),
                 dropout_prob=float(spec.dropout_prob * rng.random()))
        cases.append(c)
    return cases


def harness_source(prefix: str) -> str:
    """C of the closed-loop harness (not part of the product): plant, sensors and the generated steps."""
    p = prefix
    return f"""/* Campaign harness (not part of the product): ZOH plant, sensor faults, generated controller. */
#include <stddef.h>
#include "{p}_ctrl.h"

void campaign_run(size_t n_lower, size_t ratio, const double *Phi, const double *Gu, const double *Gw,
                  const double *w, const double *y_noise, const unsigned char *drop, const double *i_noise,
                  const double *offset, double *out_x, double *out_u, double *out_iref,
                  double *out_imeas, unsigned int *faults);

void campaign_run(size_t n_lower, size_t ratio, const double *Phi, const double *Gu, const double *Gw,
                  const double *w, const double *y_noise, const unsigned char *drop, const double *i_noise,
                  const double *offset, double *out_x, double *out_u, double *out_iref,
                  double *out_imeas, unsigned int *faults)
{{
    {p}_upper_instance up;
    {p}_current_instance cur;
    double s[5] = {{0.0, 0.0, 0.0, 0.0, 0.0}};
    double ns[5];
    double y0 = 0.0, y1 = 0.0, i_ref = 0.0;
    size_t k, j, m, ku = 0u;
    {p}_upper_init(&up);
    {p}_current_init(&cur);
    *faults = 0u;
    for (k = 0u; k < n_lower; ++k) {{
        double i_meas = s[4] + i_noise[k];
        double U;
        if (k % ratio == 0u) {{
            if (drop[ku] == 0u) {{
                y0 = s[0] + offset[0] + y_noise[2u * ku];
                y1 = s[1] + offset[1] + y_noise[2u * ku + 1u];
            }}
            i_ref = (double){p}_upper_step(&up, ({p}_real)y0, ({p}_real)y1);
            *faults |= (unsigned int)up.faults;
            ++ku;
        }}
        U = (double){p}_current_step(&cur, ({p}_real)i_ref, ({p}_real)i_meas);
        out_u[k] = U;
        out_iref[k] = i_ref;
        out_imeas[k] = s[4];
        for (j = 0u; j < 5u; ++j) {{
            double acc = Gu[j] * U + Gw[j] * w[k];
            for (m = 0u; m < 5u; ++m) {{
                acc += Phi[5u * j + m] * s[m];
            }}
            ns[j] = acc;
        }}
        for (j = 0u; j < 5u; ++j) {{
            s[j] = ns[j];
            out_x[5u * k + j] = ns[j];
        }}
    }}
}}
"""


_LIBS: dict[str, ctypes.CDLL] = {}


def _library(case: dict) -> ctypes.CDLL:
    """The case's emission + harness, compiled into the SIL cache and loaded once per process."""
    from .sil import compile_library
    files = dict(case["files"])
    files["campaign_harness.c"] = harness_source(case["prefix"]).encode()
    key = hashlib.sha256(b"".join(n.encode() + b"\0" + files[n] for n in sorted(files))).hexdigest()
    lib = _LIBS.get(key)
    if lib is None:
        lib = ctypes.CDLL(str(compile_library(files)))
        dp = ctypes.POINTER(ctypes.c_double)
        bp = ctypes.POINTER(ctypes.c_ubyte)
        lib.campaign_run.argtypes = [ctypes.c_size_t, ctypes.c_size_t, dp, dp, dp, dp, dp, bp, dp, dp,
                                     dp, dp, dp, dp, ctypes.POINTER(ctypes.c_uint)]
        lib.campaign_run.restype = None
        _LIBS[key] = lib
    return lib


def _ptr(a: np.ndarray, t=ctypes.c_double):
    return a.ctypes.data_as(ctypes.POINTER(t))


def run_case(case: dict) -> dict:
    """Run one case (a pure function of the dict) and return its row of :data:`RESULT_COLUMNS`."""
    import scipy.linalg as sla

    from . import energy as E
    from . import params as P
    from . import road as R
    from . import robust as Rb
    from .simulate import SimResult

    nominal = P.from_dict(case["params"])
    prm = Rb.at_point(nominal, case["point"]) if case["point"] else nominal
    if case["kind"] == "bump":
        prm = P.override(prm, "bump", height=case["bump_height_m"])
        road = R.bump(prm, duration=case["duration_s"], t_start=0.5)
    else:
        road = R.iso8608(case["iso_class"], case["speed_kmh"], case["duration_s"], seed=case["road_seed"])
    h = case["ts_lower"]
    ratio = case["ratio"]
    n = max(1, int(round(case["duration_s"] / h)))
    n_up = (n + ratio - 1) // ratio
    t = np.arange(n + 1) * h
    w = np.ascontiguousarray(road.velocity_avg(t))
    F7 = E.plant_generator(prm, False)
    M = np.zeros((7, 7))
    M[:5, :5], M[:5, 5], M[:5, 6] = F7[:5, :5], F7[:5, 5], F7[:5, 6]
    Ed = sla.expm(M * h)
    Phi, Gu, Gw = (np.ascontiguousarray(Ed[:5, :5]), np.ascontiguousarray(Ed[:5, 5]),
                   np.ascontiguousarray(Ed[:5, 6]))
    rng = np.random.default_rng(np.random.SeedSequence(case["campaign_seed"], spawn_key=(case["index"], 1)))
    y_noise = np.ascontiguousarray(np.column_stack([case["noise_stroke_m"] * rng.standard_normal(n_up),
                                                    case["noise_velocity_m_s"] * rng.standard_normal(n_up)]).reshape(-1))
    drop = np.ascontiguousarray((rng.random(n_up) < case["dropout_prob"]).astype(np.uint8))
    drop[0] = 0
    i_noise = np.ascontiguousarray(case["noise_current_a"] * rng.standard_normal(n))
    offset = np.array([case["offset_stroke_m"], case["offset_velocity_m_s"]])
    out_x, out_u, out_iref, out_im = np.empty((n, 5)), np.empty(n), np.empty(n), np.empty(n)
    faults = ctypes.c_uint(0)
    _library(case).campaign_run(n, ratio, _ptr(Phi), _ptr(Gu), _ptr(Gw), _ptr(w), _ptr(y_noise),
                                _ptr(drop, ctypes.c_ubyte), _ptr(i_noise), _ptr(offset), _ptr(out_x),
                                _ptr(out_u), _ptr(out_iref), _ptr(out_im), ctypes.byref(faults))
    x_all = np.vstack([np.zeros((1, 5)), out_x])
    finite = bool(np.all(np.isfinite(x_all)) and np.all(np.isfinite(out_u)))
    row = {k: case.get(k) for k in RESULT_COLUMNS if k in case}
    row["params"] = ",".join(f"{k}={v:.6g}" for k, v in case["point"].items())
    row.update(upper_faults=int(faults.value), finite=finite)
    if finite:
        z = np.column_stack([x_all[:-1], out_u, w])
        # only the totals are used (metrics -> energy_totals): sum_k z_k' W z_k = <W, Z'Z>, one
        # 7x7 Gram matrix instead of a quadratic form per step (a third of a case's time)
        G = z.T @ z
        se = {name: np.array([float(np.sum(Wm * G))])
              for name, Wm in E.quadrature_matrices(F7, E.power_forms(prm), h).items()}
        res = SimResult(params=prm, road=road, label="campaign", t=t, states=x_all[:, :4].copy(),
                        current=x_all[:, 4].copy(), voltage=np.append(out_u, out_u[-1]),
                        i_ref=np.append(out_iref, out_iref[-1]), road_velocity=np.append(w, w[-1]),
                        lower_i_ref=out_iref, lower_i_meas=out_im, lower_u=out_u, ts_lower=h,
                        ts_upper=h * ratio, substeps=1, open_circuit=False, engine="campaign-harness",
                        step_energy=se)
        m = E.metrics(res, prm)
        for k in ("peak_stroke_ratio", "peak_tyre_load_ratio", "peak_force_ratio", "rms_body_acc_wk",
                  "avg_power_regen_w", "voltage_saturation_fraction"):
            row[k] = float(m[k])
        row["passed"] = bool(m["constraints_ok"] and faults.value == 0)
    else:
        for k in ("peak_stroke_ratio", "peak_tyre_load_ratio", "peak_force_ratio", "rms_body_acc_wk",
                  "avg_power_regen_w", "voltage_saturation_fraction"):
            row[k] = math.inf
        row["passed"] = False
    return {k: row.get(k) for k in RESULT_COLUMNS}


# ---- schedulers ---------------------------------------------------------------------------------

def connect(address: str, timeout_s: float = 5.0):
    """dask Client of an existing scheduler; ConfigError naming the address when unreachable."""
    from distributed import Client
    try:
        return Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError("--scheduler", address, f"unreachable within {timeout_s:g} s "
                                                   f"({type(exc).__name__}); allowed tcp://host:port of a running "
                                                   "dask scheduler") from None


def cluster_client(workers: int, scheduler: str | None = None):
    """(client, cluster or None): a client of ``scheduler`` (an address, :func:`connect`) or of a new
    LocalCluster of ``workers`` processes with one thread each (BLAS single-threaded: dask sets it
    for workers). The caller closes both."""
    import warnings

    from distributed import Client, LocalCluster
    if scheduler is not None:
        return connect(scheduler), None
    with warnings.catch_warnings():
        # no dashboard; the scheduler's HTTP server falls back to a free port when 8787 is taken
        warnings.filterwarnings("ignore", message="Port .* is already in use", category=UserWarning)
        # silence_logs: the workers' WARNING lines (cancelled tasks when the user interrupts) are
        # not the tool's messages; errors still reach stderr
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_cases(cases: list[dict], *, scheduler: str | None = None, workers: int | None = None,
              progress=None) -> list[dict]:
    """Rows of every case in case order. ``scheduler``: "synchronous" (dask's, in this process), an
    address (existing cluster) or None (a LocalCluster of ``workers`` processes, one thread each)."""
    if scheduler == "synchronous":
        import dask
        rows = list(dask.compute(*[dask.delayed(run_case, pure=True)(c) for c in cases], scheduler="synchronous"))
        if progress:
            progress(1.0)
        return rows
    from distributed import as_completed
    client, cluster = cluster_client(workers or os.cpu_count() or 1, scheduler)
    try:
        futs = client.map(run_case, cases, pure=False)
        order = {f.key: i for i, f in enumerate(futs)}
        rows: list = [None] * len(cases)
        for done, fut in enumerate(as_completed(futs), 1):
            rows[order[fut.key]] = fut.result()
            if progress:
                progress(done / len(cases))
        return rows
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ---- results ------------------------------------------------------------------------------------

def write_results(rows: list[dict], out_dir: str | Path) -> Path:
    """results.parquet (pyarrow) in ``out_dir``, written atomically; returns its path."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "results.parquet"
    tmp = out / f".results.parquet.{os.getpid()}.tmp"
    pq.write_table(pa.Table.from_pylist(rows), tmp)
    os.replace(tmp, path)
    return path


def worst_score(row: dict) -> float:
    """Largest constraint ratio of a case (the ranking of the worst cases)."""
    return max(row["peak_stroke_ratio"], row["peak_tyre_load_ratio"], row["peak_force_ratio"])


def summary(rows: list[dict], n_worst: int = 5) -> dict:
    """Counts per kind and class, pass/fail, and the worst cases by largest constraint ratio."""
    groups: dict = {}
    for r in rows:
        g = r["kind"] if r["kind"] == "bump" else f"road {r['iso_class']}"
        d = groups.setdefault(g, {"cases": 0, "passed": 0, "max_ratio": 0.0, "mean_wk": 0.0})
        d["cases"] += 1
        d["passed"] += int(r["passed"])
        d["max_ratio"] = max(d["max_ratio"], worst_score(r))
        d["mean_wk"] += r["rms_body_acc_wk"]
    for d in groups.values():
        d["mean_wk"] /= d["cases"]
    worst = sorted(rows, key=lambda r: (-worst_score(r), r["index"]))[:n_worst]
    return {"cases": len(rows), "passed": sum(int(r["passed"]) for r in rows),
            "failed": sum(1 for r in rows if not r["passed"]), "groups": dict(sorted(groups.items())),
            "worst": worst}
