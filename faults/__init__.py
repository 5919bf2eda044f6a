"""Fault injection: the scenario vocabulary, the fault types per target and the engine."""

__all__ = [
    "actuator",
    "base",
    "can",
    "engine",
    "link",
    "process",
    "sensor",
    "spec",
    "triggers",
    "units",
    "world",
]
