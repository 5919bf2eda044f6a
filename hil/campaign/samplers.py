"""Points of a campaign's parameter space: grid, seeded random, low-discrepancy (scipy.stats.qmc), and
mode_transitions (the fault's start at each mode switch of a nominal run, plus offsets).

A point is ``{dotted path: value}``; relative parameters stay multiples here (``Campaign.resolve``
scales them). The same file and sampler seed always give the same points in the same order.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

from hil.campaign.model import Campaign, CampaignError

__all__ = ["mode_switch_times", "points"]


def _grid(cfg: Campaign, names: list[str]) -> list[dict[str, Any]]:
    grids = []
    for name in names:
        try:
            grids.append(cfg.parameters[name].grid())
        except ValueError as exc:
            raise CampaignError(
                f"{cfg.source}: parameters.{name}: {exc} ({cfg.sampler.kind} sampler)"
            ) from None
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*grids)]


def points(cfg: Campaign, switch_times_s: list[float] | None = None) -> list[dict[str, Any]]:
    """Every point of the campaign, in a fixed order (``max_runs`` is applied by the caller)."""
    s = cfg.sampler
    names = list(cfg.parameters)
    if s.kind == "grid":
        return _grid(cfg, names)
    if s.kind == "mode_transitions":
        if switch_times_s is None:
            raise ValueError("mode_transitions needs the nominal run's switch times")
        starts = sorted({round(t + o, 6) for t in switch_times_s for o in s.offsets_s if t + o >= 0})
        path = f"faults[{s.fault}].trigger"
        others = _grid(cfg, [n for n in names if not n.startswith(path)])
        return [{path: {"kind": "time", "t_s": t}, **o} for t in starts for o in others]
    assert s.n is not None
    if s.kind == "random":
        u = np.random.default_rng(s.seed).random((s.n, len(names)))
    else:
        from scipy.stats import qmc

        eng = qmc.Sobol(len(names), seed=s.seed) if s.kind == "sobol" else qmc.Halton(len(names), seed=s.seed)
        u = eng.random(s.n)
    return [
        {name: cfg.parameters[name].from_unit(float(u[i, j])) for j, name in enumerate(names)}
        for i in range(s.n)
    ]


def mode_switch_times(recording: Path, signal: str, switches: str) -> list[float]:
    """Sim times (s) at which the controller's mode changed in a recording.

    ``signal``: a ``/ctrl/internal`` field (``mode_lon`` ...; 0 = FF, 1 = PI) or ``sim_mode`` (the true
    contact mode on ``/sim/mode``). ``switches``: ``FF->PI``, ``PI->FF`` or ``any``.
    """
    from hil.record import topics
    from hil.record.reader import read_json

    seq: list[tuple[float, str]] = []
    if signal == "sim_mode":
        seq = [(t_us / 1e6, d["mode"]) for t_us, d in read_json(recording, topics.MODE)]
    else:
        for t_us, d in read_json(recording, topics.INTERNAL):
            v = d.get(signal)
            if isinstance(v, int | float) and v == v:
                seq.append((t_us / 1e6, "PI" if v >= 0.5 else "FF"))
    out: list[float] = []
    for (_, a), (t, b) in itertools.pairwise(seq):
        if a != b and (switches == "any" or switches == f"{a}->{b}"):
            out.append(t)
    return out
