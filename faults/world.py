"""World faults: forces from the environment on the vehicle's CoG (world frame, z up, x towards the wall).

- gust: a constant force ``force_n`` ramped in linearly over ``rise_s``.
- wall_turbulence: the paper's "repelling forces" near the surface: along -x (away from the wall)
  ``max_force_n * exp(-d / decay_m)`` while the front pad's distance d (plant truth, m) is below
  ``range_m``, plus seeded white noise of ``noise_n`` (1 sigma, N) per world axis.

Both add to the plant's ``external_force``, which the engine clears at every physics step before the
active world faults add theirs. Counter ``impulse_ns``: the magnitude of the applied impulse (N s).
"""

from __future__ import annotations

import math

import numpy as np

from faults.base import Fault, RunView


class WorldFault(Fault):
    EFFECT_KEYS = ("impulse_ns",)

    def force(self, runner: RunView, t_us: int) -> np.ndarray:
        """The force (N, world) this fault applies now."""
        return np.zeros(3)

    def step(self, runner: RunView, t_us: int) -> None:
        f = self.force(runner, t_us)
        runner.plant.external_force += f
        self.count("impulse_ns", float(np.linalg.norm(f)) * runner.dt_us * 1e-6)

    @property
    def wants_step(self) -> bool:
        return self.active


class Gust(WorldFault):
    def force(self, runner: RunView, t_us: int) -> np.ndarray:
        p = self.params
        ramp = 1.0 if p.rise_s <= 0 else min(1.0, (t_us - self.start_us) * 1e-6 / p.rise_s)
        return np.asarray(p.force_n, dtype=float) * ramp


class WallTurbulence(WorldFault):
    def force(self, runner: RunView, t_us: int) -> np.ndarray:
        p = self.params
        xs = runner.plant.truth().x_surface
        if xs is None:
            return np.zeros(3)
        d = max(0.0, -xs)
        if d >= p.range_m:
            return np.zeros(3)
        f = np.zeros(3)
        f[0] = -p.max_force_n * math.exp(-d / p.decay_m)
        if p.noise_n > 0:
            f += self.rng.standard_normal(3) * p.noise_n
        return f


WORLD_FAULTS: dict[str, type[Fault]] = {"gust": Gust, "wall_turbulence": WallTurbulence}
