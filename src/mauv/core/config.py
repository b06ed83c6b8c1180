"""Process-wide JAX settings: float64 by default, one CPU device per core, the persistent compilation cache."""

from __future__ import annotations

import os
from pathlib import Path

import jax


def enable_x64(enabled: bool = True) -> None:
    """mauv computes in float64 unless a caller selects float32 for large batches."""
    jax.config.update("jax_enable_x64", enabled)


def use_cpu_cores() -> int:
    """Give JAX one CPU device per core this process may run on (``jax_num_cpu_devices``), so that
    :func:`mauv.sim.runner.simulate_batch` can split a batch over the cores (one device each).

    XLA's single CPU device runs a vmapped batch on about 1.4 of 2 cores here, its threads waiting
    on each other between the loop's small kernels; split over two devices the same batch ran
    2.2× faster (docs/benchmarks.md, "Pipe-network mission"). A single run uses the first device
    and is unaffected. The setting only takes effect before JAX's CPU backend starts (it is set
    when mauv is imported) and is left alone if the caller chose a count (``MAUV_CPU_DEVICES``,
    ``jax_num_cpu_devices`` or ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``).
    Returns the count asked for (0: left alone).
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 0
    if jax.config.jax_num_cpu_devices != -1:  # -1: JAX's default, one device
        return 0
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    text = os.environ.get("MAUV_CPU_DEVICES", str(cores))
    n = int(text) if text.strip().isdigit() else 0
    if n < 1:
        raise ValueError(f"environment variable MAUV_CPU_DEVICES = {text!r}: allowed a whole number ≥ 1 "
                         f"(the CPU devices a batch is split over; this process may use {cores} cores)")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend already started (JAX was used before mauv was imported)
        return 0
    return n


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path:
    """Turn on JAX's persistent compilation cache (``MAUV_JAX_CACHE`` or ``~/.cache/mauv/jax``).

    Compiled scans are reused across processes, which keeps the test suite and repeated CLI runs
    fast. Returns the cache directory.
    """
    cache = Path(path or os.environ.get("MAUV_JAX_CACHE", Path.home() / ".cache" / "mauv" / "jax"))
    cache.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return cache
