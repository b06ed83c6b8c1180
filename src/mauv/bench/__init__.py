"""Benchmarks behind ``mauv bench …``; every figure in docs/benchmarks.md comes from one of them.

- :mod:`mauv.bench.plant` — plant steps per second (``mauv bench plant``);
- :mod:`mauv.bench.estimation` — attitude EKF vs VQF (``mauv bench estimation``).
"""

from __future__ import annotations

import os
import platform
import time


def machine_info() -> dict:
    """Where and when a benchmark ran: the JAX device, cores, machine, Python and JAX versions, date."""
    import jax

    device = jax.devices()[0]
    return {
        "device": f"{device.platform}:{getattr(device, 'device_kind', '')}",
        "cpu_count": os.cpu_count(),
        "devices": len(jax.devices()),  # a batch is split over them (mauv.sim.runner.simulate_batch)
        "machine": platform.machine(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "date": time.strftime("%Y-%m-%d"),
    }
