"""Fault campaigns: many seeded runs of one base scenario over a parameter space.

``model`` (the campaign file), ``paths`` (dotted scenario paths), ``samplers`` (grid, random, qmc,
mode_transitions), ``backends`` (local warm workers, Ray), ``store`` (per-run records, Parquet),
``execute`` (the campaign loop), ``report`` (failure envelope), ``shrink`` (smallest failing scenario).
"""

__all__: list[str] = []
