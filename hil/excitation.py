"""Identification excitation: a chirp added to the attitude reference the plant's attitude loop receives.

The controller under test keeps flying (it holds position as usual); on top of its roll, pitch and yaw
references (rad, wire NED/FRD Euler ZYX) the harness adds, axis after axis, a logarithmic chirp of a
modest amplitude, faded in and out with a raised-cosine taper. What the attitude loop actually got (setpoint
plus excitation) is what ``/sim/actuator_applied`` records; the excitation alone goes on ``/sim/excitation``
(same sim times, inside the windows only) with the interval mean of the applied reference, so
``hil identify`` can find the windows and use the signal as an instrument.

Scenario key (all times in s of sim time, frequencies in Hz, amplitude in degrees)::

    excitation: {axes: [roll, pitch, yaw], f0_hz: 0.3, f1_hz: 15, amplitude_deg: 4,
                 per_axis_s: 20, start_s: 3, gap_s: 2, bands_hz: {yaw: [0.1, 5]}}
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hil.record import topics

if TYPE_CHECKING:  # faults.base imports numpy; the scenario model (ExcitationCfg) loads without it
    from faults.base import RunView

Axis = Literal["roll", "pitch", "yaw"]
AXES: tuple[Axis, ...] = ("roll", "pitch", "yaw")
_AXIS_INDEX = {"roll": 0, "pitch": 1, "yaw": 2}

SCHEMA_NAME = "hil.Excitation"
SCHEMA: dict[str, Any] = {
    "title": "Identification excitation added to the attitude reference (rad, NED/FRD)",
    "type": "object",
    "properties": {
        "axis": {"type": "string", "enum": list(AXES)},
        "value_rad": {"type": "number"},
        "f_hz": {"type": "number"},
        "window": {"type": "integer"},
        "f0_hz": {"type": "number"},
        "f1_hz": {"type": "number"},
        "amplitude_rad": {"type": "number"},
        "applied_mean_rad": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
        "mean_over_us": {"type": "integer"},
        "physics_dt_us": {"type": "integer"},
    },
}


class ExcitationCfg(BaseModel):
    """Scenario ``excitation:``: log chirps on the attitude references, one axis after the other.

    ``start_s``: sim time (s) of the first window; ``per_axis_s``: length (s) of each axis's window;
    ``gap_s``: quiet time (s) after each window, still recorded with it; ``taper_s``: raised-cosine fade in/out (s);
    ``f0_hz``/``f1_hz``: chirp band; ``bands_hz``: per-axis band overrides (e.g. yaw is slower);
    ``amplitude_deg``: peak amplitude (deg) added to the controller's reference.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    axes: list[Axis] = Field(default_factory=lambda: list(AXES), min_length=1)
    f0_hz: float = Field(0.3, gt=0)
    f1_hz: float = Field(15.0, gt=0)
    bands_hz: dict[Axis, tuple[float, float]] = {}
    amplitude_deg: float = Field(4.0, gt=0, le=10.0)
    per_axis_s: float = Field(20.0, gt=0)
    start_s: float = Field(3.0, ge=0)
    gap_s: float = Field(2.0, ge=0)
    taper_s: float = Field(0.5, ge=0)

    @model_validator(mode="after")
    def _check(self) -> ExcitationCfg:
        for axis in self.axes:
            f0, f1 = self.band(axis)
            if not 0 < f0 < f1:
                raise ValueError(f"band of {axis}: expected 0 < f0_hz < f1_hz, got {f0}, {f1}")
        if 2 * self.taper_s >= self.per_axis_s:
            raise ValueError("taper_s: expected less than half of per_axis_s")
        return self

    def band(self, axis: Axis) -> tuple[float, float]:
        """(f0, f1) in Hz of ``axis``'s chirp."""
        return self.bands_hz.get(axis, (self.f0_hz, self.f1_hz))


@dataclass(frozen=True)
class Window:
    """One axis's excitation window: chirp over [t0_s, t1_s) of sim time (s), log f0_hz -> f1_hz, then
    ``tail_s`` of silence that is still recorded (the response dies out inside the analysed window)."""

    index: int
    axis: Axis
    t0_s: float
    t1_s: float
    f0_hz: float
    f1_hz: float
    amplitude_rad: float
    taper_s: float
    tail_s: float = 0.0

    def value(self, t_s: float) -> tuple[float, float]:
        """(excitation in rad, instantaneous frequency in Hz) at sim time ``t_s``; 0 outside the window."""
        if not self.t0_s <= t_s < self.t1_s:
            return 0.0, 0.0
        tau = t_s - self.t0_s
        dur = self.t1_s - self.t0_s
        k = math.log(self.f1_hz / self.f0_hz)
        # Phase of a log chirp f(tau) = f0 * (f1/f0)^(tau/dur), integrated analytically.
        phase = 2 * math.pi * self.f0_hz * dur / k * (math.exp(k * tau / dur) - 1.0)
        freq = self.f0_hz * math.exp(k * tau / dur)
        gain = 1.0
        if self.taper_s > 0:
            edge = min(tau, dur - tau)
            if edge < self.taper_s:
                gain = 0.5 - 0.5 * math.cos(math.pi * edge / self.taper_s)
        return self.amplitude_rad * gain * math.sin(phase), freq


def schedule(cfg: ExcitationCfg) -> list[Window]:
    """The windows of ``cfg`` in time order."""
    out = []
    t = cfg.start_s
    for i, axis in enumerate(cfg.axes):
        f0, f1 = cfg.band(axis)
        out.append(
            Window(
                i,
                axis,
                t,
                t + cfg.per_axis_s,
                f0,
                f1,
                math.radians(cfg.amplitude_deg),
                cfg.taper_s,
                cfg.gap_s,
            )
        )
        t += cfg.per_axis_s + cfg.gap_s
    return out


class ExcitationHook:
    """RunView step hook: adds the excitation to ``plant.command`` after the setpoint is applied.

    The runner applies a new setpoint only when one falls due, so between setpoints ``plant.command``
    still holds last step's sum; the hook keeps the controller's own reference (``base``) and re-adds
    the excitation to it each physics step. Records ``/sim/excitation`` at the truth rate, at the same
    sim times as ``/sim/actuator_applied``: the excitation at that instant (``value_rad``) and the mean
    roll, pitch, yaw reference (rad, NED/FRD) the loop got over the preceding record interval
    [t - mean_over_us, t) (``applied_mean_rad``). The mean matters: the controller's setpoint is a
    staircase that changes between records, and a point sample every 4 ms misplaces its edges by up to
    one interval, which biases a frequency-domain fit; the interval mean is exact (a known boxcar filter).
    """

    def __init__(self, cfg: ExcitationCfg) -> None:
        self.cfg = cfg
        self.windows = schedule(cfg)
        self._base: tuple[float, float, float, float] | None = None
        self._last: tuple[float, float, float, float] | None = None
        self._sum = [0.0, 0.0, 0.0]  # applied roll, pitch, yaw references summed since the last record
        self._n = 0

    def active(self, t_s: float) -> Window | None:
        """The window (chirp or its recorded tail) covering ``t_s`` (s), if any."""
        for w in self.windows:
            if w.t0_s <= t_s < w.t1_s + w.tail_s:
                return w
        return None

    def __call__(self, runner: RunView) -> None:
        plant = runner.plant
        if plant.command is not self._last:  # a new setpoint (or a reset) since the last step
            self._base = plant.command
        base = self._base
        assert base is not None
        t_us = plant.t_us
        w = self.active(t_us / 1e6)
        value, freq = (0.0, 0.0) if w is None else w.value(t_us / 1e6)
        if w is None:
            out = base
        else:
            cmd = list(base)
            cmd[_AXIS_INDEX[w.axis]] += value
            out = (cmd[0], cmd[1], cmd[2], cmd[3])
        self._last = plant.command = out
        if t_us % runner.truth_period_us == 0:
            if w is not None and self._n > 0:
                self._write(runner, t_us, w, value, freq)
            self._sum = [0.0, 0.0, 0.0]
            self._n = 0
        s = self._sum
        s[0] += out[0]
        s[1] += out[1]
        s[2] += out[2]
        self._n += 1

    def _write(self, runner: RunView, t_us: int, w: Window, value: float, freq: float) -> None:
        n = self._n
        runner.record(
            topics.EXCITATION,
            t_us,
            {
                "axis": w.axis,
                "value_rad": value,
                "f_hz": freq,
                "window": w.index,
                "f0_hz": w.f0_hz,
                "f1_hz": w.f1_hz,
                "amplitude_rad": w.amplitude_rad,
                "applied_mean_rad": [self._sum[0] / n, self._sum[1] / n, self._sum[2] / n],
                "mean_over_us": n * runner.dt_us,
                "physics_dt_us": runner.dt_us,
            },
            (SCHEMA_NAME, SCHEMA),
        )
