"""The units under test: the ``hil-controller`` node, its estimator and the control laws."""

__all__ = ["base", "baseline", "cache", "can_input", "estimator", "model", "node", "registry", "runtime"]
