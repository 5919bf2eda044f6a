"""The vehicle model parameters: defined in :mod:`hil.links.model`, where the harness reads them too (it
validates a scenario's ``controller_model`` file without importing the controllers)."""

from hil.links.model import ATTITUDE_AXES, VehicleModel

__all__ = ["ATTITUDE_AXES", "VehicleModel"]
