"""Size of a simulation, estimated before anything is allocated: refuse a run over the budget.

Memory grows linearly with the number of plant samples ``duration x rate_lower x substeps`` (the
time series, the energy quadrature and the metrics), measured at about 280 bytes per sample; the
largest rates the config allows (1e6/1e7 Hz) on a 3 s bump are 3e7 samples, about 9 GB, and a
3600 s road at 10 kHz about 10 GB. One run may use :func:`memory_budget` bytes: 2 GiB unless the
environment variable ``GEN_CONTROLLER_MEMORY_BUDGET_MB`` says otherwise.
"""

from __future__ import annotations

import math
import os

from .errors import ConfigError

BYTES_PER_SAMPLE = 300     # peak memory of simulate + metrics per plant sample (measured: ~280 B)
SAMPLES_PER_SECOND = 6e5   # plant samples the C kernel and the metrics process per second (measured)
MEMORY_BUDGET_ENV = "GEN_CONTROLLER_MEMORY_BUDGET_MB"
MEMORY_BUDGET_MB = 2048    # default budget of one run; the environment variable above overrides it


def memory_budget() -> int:
    """Bytes one simulation may use: ``$GEN_CONTROLLER_MEMORY_BUDGET_MB`` MiB, default 2048."""
    text = os.environ.get(MEMORY_BUDGET_ENV, "")
    try:
        mb = float(text) if text else MEMORY_BUDGET_MB
    except ValueError:
        raise ConfigError(MEMORY_BUDGET_ENV, text, "allowed a number of MiB") from None
    if not (math.isfinite(mb) and mb > 0):
        raise ConfigError(MEMORY_BUDGET_ENV, text, "allowed a positive number of MiB")
    return int(mb * (1 << 20))


def check_budget(n_samples: int, field: str, value, rate_lower_hz: float) -> None:
    """Refuse, before anything is allocated, a run whose ``n_samples`` plant samples would need
    more memory than :func:`memory_budget` (estimate: :data:`BYTES_PER_SAMPLE` per sample).

    ``field``/``value`` name the option the message blames (``--duration``, ``--substeps``,
    ``road.duration``); ``rate_lower_hz`` goes into the explanation.
    """
    need, budget = n_samples * BYTES_PER_SAMPLE, memory_budget()
    if need <= budget:
        return
    minutes = n_samples / SAMPLES_PER_SECOND / 60.0
    raise ConfigError(field, value, f"the run would be {n_samples:.3g} plant samples (lower loop "
                      f"{rate_lower_hz:g} Hz), about {need / 2**30:.1f} GiB and {minutes:.0f} min, over the "
                      f"memory budget of {budget / 2**30:.2g} GiB (${MEMORY_BUDGET_ENV}); allowed a shorter "
                      "duration, fewer substeps or a lower sampling.rate_lower")
