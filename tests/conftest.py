"""Shared fixtures: shipped designs built once, JAX compilation cache on."""

from __future__ import annotations

import pytest

from mauv.core.config import enable_compilation_cache

enable_compilation_cache()


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Drop JAX's in-memory executables after every test module. Each XLA:CPU executable keeps
    memory mappings for its code; one pytest process compiling the whole suite's programs passed
    Linux's default vm.max_map_count (65530) at ≈ 830 tests and LLVM crashed (segfault while
    compiling; measured 22 k mappings a third of the way in, and jax.clear_caches() returning a
    process to its baseline). Later modules reload from the persistent compilation cache."""
    yield
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


@pytest.fixture(scope="session")
def r1_params():
    from mauv.vehicle.design import build_params, load_design

    return build_params(load_design("r1"))


@pytest.fixture(scope="session")
def r1_nominal_params():
    """R1 without the advance-velocity effect (bollard thrust at every speed)."""
    from mauv.vehicle.design import build_params, load_design

    return build_params(load_design("r1"), advance_effect=False)
