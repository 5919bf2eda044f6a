"""Fault injection: the scenario vocabulary, the fault types per target, the engine and its checks."""

__all__ = [
    "actuator",
    "base",
    "can",
    "checks",
    "engine",
    "link",
    "process",
    "sensor",
    "spec",
    "triggers",
    "units",
    "world",
]
