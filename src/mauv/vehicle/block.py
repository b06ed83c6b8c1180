"""The plant as a simulation block: RK4 at its own rate, throttles and an external wrench in."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import jax.numpy as jnp

from mauv.core.block import Block
from mauv.vehicle.plant import OUTPUT_LABELS, plant_step, rest_state
from mauv.vehicle.params import VehicleParams
from mauv.vehicle.rigid_body import kinetic_energy

#: Health codes of :class:`PlantBlock`.
ENERGY_BLOW_UP = 1


@dataclass(frozen=True)
class PlantBlock(Block):
    """Vehicle plant block. Params: :class:`VehicleParams`. Inputs: ``throttle`` (n), ``wrench`` (6).

    Outputs: the signals of :func:`mauv.vehicle.plant.plant_derivative`, describing the state at
    the start of each tick. ``rate_hz`` is the integration rate (default 1 kHz).
    """

    rate_hz: float | None = 1000.0
    inputs: ClassVar[tuple[str, ...]] = ("throttle", "wrench")
    output_labels: dict = field(default_factory=lambda: dict(OUTPUT_LABELS), compare=False, hash=False)

    def init(self, params: VehicleParams, key):
        return rest_state(params)

    def step(self, params: VehicleParams, state, inputs, t):
        return plant_step(params, state, inputs["throttle"], inputs["wrench"], 1.0 / self.rate_hz)

    def health(self, params: VehicleParams, state):
        energy = kinetic_energy(params.m_rb + params.m_a, state.velocity)
        return jnp.where(energy > params.energy_limit, jnp.int32(ENERGY_BLOW_UP), jnp.int32(0))

    def describe_fault(self, code: int) -> str:
        if code == ENERGY_BLOW_UP:
            return "kinetic energy exceeded the design's energy_limit (runaway energy)"
        return super().describe_fault(code)


@dataclass(frozen=True)
class DisturbedPlantBlock(PlantBlock):
    """:class:`PlantBlock` with a third input ``rotor_accel`` (n, rad/s²): an external rotor
    acceleration ω̇_ext added to the rotor lag (:func:`mauv.vehicle.plant.plant_derivative`), e.g.
    the per-rotor speed-loop noise of :class:`mauv.sim.disturbance.ProcessDisturbance`."""

    inputs: ClassVar[tuple[str, ...]] = ("throttle", "wrench", "rotor_accel")

    def step(self, params: VehicleParams, state, inputs, t):
        return plant_step(params, state, inputs["throttle"], inputs["wrench"], 1.0 / self.rate_hz, inputs["rotor_accel"])
