"""An SDK law whose step raises at t = 0.3 s: the run must end with the verdict "controller error"."""

from controllers.base import ControlInput, ControlOutput
from hil.links.contract import ControllerConfig


class RaisingLaw:
    name = "raising"

    def reset(self, config: ControllerConfig) -> None:
        self.hover_n = 0.65 * 9.81

    def step(self, inp: ControlInput) -> ControlOutput:
        if inp.t >= 0.3:
            raise ZeroDivisionError("the law divided by zero on purpose")
        return ControlOutput(0.0, 0.0, 0.0, self.hover_n)
