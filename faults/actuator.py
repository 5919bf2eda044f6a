"""Actuator faults: a rotor losing thrust (``rotor0`` .. ``rotor3``, MuJoCo actuator order).

thrust_loss scales the rotor's delivered thrust by (1 - ``fraction``) through the plant's
``rotor_efficiency``; the rotor's lag state is untouched, so recovery is immediate when the fault ends.
Counter ``thrust_removed_ns``: the thrust impulse taken away (N s), summed over physics steps.
"""

from __future__ import annotations

from faults.base import Fault, RunView


class ThrustLoss(Fault):
    EFFECT_KEYS = ("thrust_removed_ns",)

    @property
    def rotor(self) -> int:
        """Index of the rotor (0-3)."""
        return int(self.spec.target.removeprefix("rotor"))

    def on_start(self, runner: RunView, t_us: int) -> None:
        runner.plant.rotor_efficiency[self.rotor] = 1.0 - self.params.fraction

    def on_stop(self, runner: RunView, t_us: int) -> None:
        runner.plant.rotor_efficiency[self.rotor] = 1.0

    def step(self, runner: RunView, t_us: int) -> None:
        # The lag state before efficiency is what the rotor would have delivered.
        intended = float(runner.plant._rotor[self.rotor])  # noqa: SLF001 - the plant's rotor state
        self.count("thrust_removed_ns", intended * self.params.fraction * runner.dt_us * 1e-6)

    @property
    def wants_step(self) -> bool:
        return self.active


ACTUATOR_FAULTS: dict[str, type[Fault]] = {"thrust_loss": ThrustLoss}
