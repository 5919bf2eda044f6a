"""The campaign file: a base scenario, overrides, a parameter space over dotted paths, a sampler.

```yaml
name: blackout_envelope
scenario: ../scenarios/dock_position_loss.yaml     # relative to this file
overrides: {duration_s: 20}                        # dotted paths, applied before the parameters
sampler: {kind: random, n: 500, seed: 0}           # grid | random | sobol | halton | mode_transitions
parameters:
  faults[0].trigger.below_m: {low: 0.2, high: 1.5}             # uniform (grid: add n)
  mission.dock.approach_speed_m_s: {values: [0.1, 0.3, 0.5]}   # a list
  noise.mocap_pos_m: {low: 1, high: 10, relative: true}         # multiples of the base value
  seed: {low: 1, high: 1000, integer: true}
```

Validated like a scenario: a bad key or value is an :class:`~hil.errors.InputError` with one line naming
the file and the key; every resolved scenario is validated with :mod:`hil.scenario`'s model.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hil.campaign.paths import get_path, parse_path, set_path
from hil.errors import InputError
from hil.scenario import Scenario, load_scenario, parse_scenario

__all__ = ["Campaign", "CampaignError", "Param", "Sampler", "load_campaign"]


class CampaignError(InputError):
    """Bad campaign input; one line: ``file: key: what was expected``."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Param(_Model):
    """One parameter: a list (``values``), a grid (``low``, ``high``, ``n``) or a distribution
    (``low``/``high`` uniform, ``log`` log-uniform, ``mean``/``std`` normal).

    ``relative``: the values are multiples of the base scenario's value (noise 1-10x). ``integer``: round.
    ``nominal``: where shrinking moves towards (default: the base scenario's value, 1 when relative).
    """

    values: list[Any] | None = None
    low: float | None = None
    high: float | None = None
    n: int | None = Field(None, ge=1)
    log: bool = False
    mean: float | None = None
    std: float | None = Field(None, gt=0)
    relative: bool = False
    integer: bool = False
    nominal: Any = None

    @model_validator(mode="after")
    def _one_kind(self) -> Param:
        kinds = [
            self.values is not None,
            self.low is not None or self.high is not None,
            self.mean is not None,
        ]
        if sum(kinds) != 1:
            raise ValueError("give exactly one of: values, low+high (with n for a grid), mean+std")
        if kinds[0] and not self.values:
            raise ValueError("values: expected a non-empty list")
        if kinds[1]:
            if self.low is None or self.high is None or not self.high >= self.low:
                raise ValueError(f"expected low <= high (got low={self.low}, high={self.high})")
            if self.log and self.low <= 0:
                raise ValueError(f"log: expected low > 0 (got {self.low})")
        if kinds[2] and self.std is None:
            raise ValueError("mean: std is missing")
        return self

    @property
    def is_grid(self) -> bool:
        """A finite set of values (list, or low/high with n)."""
        return self.values is not None or self.n is not None

    def grid(self) -> list[Any]:
        """The finite values; CampaignError-worthy ValueError for a distribution."""
        if self.values is not None:
            return list(self.values)
        if self.n is None:
            raise ValueError("a distribution has no grid: give values or n")
        assert self.low is not None and self.high is not None
        if self.n == 1:
            return [self.finish(self.low)]
        if self.log:
            a, b = math.log(self.low), math.log(self.high)
            return [self.finish(math.exp(a + (b - a) * i / (self.n - 1))) for i in range(self.n)]
        return [self.finish(self.low + (self.high - self.low) * i / (self.n - 1)) for i in range(self.n)]

    def from_unit(self, u: float) -> Any:
        """The value at quantile ``u`` in [0, 1) (what the random and qmc samplers draw)."""
        if self.is_grid:
            g = self.grid()
            return g[min(int(u * len(g)), len(g) - 1)]
        if self.mean is not None:
            from scipy.stats import norm

            assert self.std is not None
            return self.finish(float(norm.ppf(min(max(u, 1e-12), 1 - 1e-12), self.mean, self.std)))
        assert self.low is not None and self.high is not None
        if self.log:
            a, b = math.log(self.low), math.log(self.high)
            return self.finish(math.exp(a + (b - a) * u))
        return self.finish(self.low + (self.high - self.low) * u)

    def finish(self, v: float) -> float | int:
        return int(round(v)) if self.integer else float(v)


class Sampler(_Model):
    """How points are drawn: ``grid`` (every combination), ``random`` (seeded), ``sobol`` / ``halton``
    (scipy.stats.qmc, seeded scramble), ``mode_transitions`` (fault ``fault`` starts at each mode switch of
    a nominal run plus each of ``offsets_s``; the other parameters are crossed as a grid)."""

    kind: Literal["grid", "random", "sobol", "halton", "mode_transitions"] = "grid"
    n: int | None = Field(None, ge=1)
    seed: int = 0
    fault: int = Field(0, ge=0)
    offsets_s: list[float] = [0.0]
    switches: Literal["FF->PI", "PI->FF", "any"] = "FF->PI"
    signal: Literal["mode_lon", "mode_lat", "mode_alt", "sim_mode"] = "mode_lon"

    @model_validator(mode="after")
    def _n(self) -> Sampler:
        if self.kind in ("random", "sobol", "halton") and self.n is None:
            raise ValueError(f"{self.kind}: n (number of runs) is missing")
        return self


class Campaign(_Model):
    """A campaign file, validated; ``base`` (the scenario with ``overrides``) is set by :func:`load_campaign`."""

    name: str
    description: str = ""
    scenario: str
    overrides: dict[str, Any] = {}
    sampler: Sampler = Sampler()
    parameters: dict[str, Param] = {}
    max_runs: int | None = Field(None, ge=1)

    # filled by load_campaign: absolute base scenario path and its data with the overrides applied
    source: str = ""
    base_path: str = ""
    base_data: dict[str, Any] = {}

    def base(self) -> Scenario:
        return parse_scenario(copy.deepcopy(self.base_data), f"{self.source}: scenario")

    def nominal(self, path: str) -> Any:
        """The value shrinking moves ``path`` towards."""
        p = self.parameters[path]
        if p.nominal is not None:
            return p.nominal
        if p.relative:
            return 1.0
        return get_path(self.base_data, path)

    def resolve(self, point: dict[str, Any]) -> tuple[dict[str, Any], int]:
        """The scenario data for one point (parameter path -> value, relative ones as multiples) and its
        seed; CampaignError naming the parameter when the result is not a valid scenario."""
        data = copy.deepcopy(self.base_data)
        for path, value in point.items():
            p = self.parameters.get(path)
            v = value
            if p is not None and p.relative:
                v = value * get_path(self.base_data, path)
            try:
                set_path(data, path, v)
            except KeyError as exc:
                raise CampaignError(f"{self.source}: parameters.{path}: {exc.args[0]}") from None
        try:
            parse_scenario(data, "")
        except InputError as exc:
            raise CampaignError(f"{self.source}: resolved scenario{exc}") from None
        return data, int(data.get("seed", 0))


def _describe(err: dict[str, Any]) -> str:
    key = ".".join(str(p) for p in err["loc"]) or "(top level)"
    if err["type"] == "extra_forbidden":
        return f"{key}: unknown key"
    if err["type"] == "missing":
        return f"{key}: required key is missing"
    got = err.get("input")
    got_s = "" if isinstance(got, dict | list) else f" (got {got!r})"
    return f"{key}: {err['msg']}{got_s}"


def _scenario_dump(sc: Scenario) -> dict[str, Any]:
    """Every key of the validated scenario as plain data, so a dotted path to a default value exists."""
    return sc.model_dump(mode="json")


def load_campaign(path: Path | str) -> Campaign:
    """Load and validate a campaign file and its base scenario; CampaignError (one line) on bad input."""
    p = Path(path)
    try:
        raw = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise CampaignError(f"{p}: file not found (expected a campaign YAML file)") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise CampaignError(
            f"{p}: cannot read ({exc.__class__.__name__}); expected a campaign YAML"
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "?"
        raise CampaignError(f"{p}: {where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(raw, dict):
        raise CampaignError(f"{p}: top level: expected a mapping of keys, got {type(raw).__name__}")
    for k in ("source", "base_path", "base_data"):
        if k in raw:
            raise CampaignError(f"{p}: {k}: unknown key")
    try:
        cfg = Campaign.model_validate(raw)
    except ValidationError as exc:
        errs = exc.errors()
        more = f" (+{len(errs) - 1} more)" if len(errs) > 1 else ""
        raise CampaignError(f"{p}: {_describe(dict(errs[0]))}{more}") from None
    for key in [*cfg.parameters, *cfg.overrides]:
        try:
            parse_path(key)
        except ValueError as exc:
            raise CampaignError(f"{p}: {key}: {exc}") from None
    base_file = (p.parent / cfg.scenario).resolve()
    base = load_scenario(base_file)
    data = _scenario_dump(base)
    if data.get("controller_model") and not Path(data["controller_model"]).is_absolute():
        data["controller_model"] = str((base_file.parent / data["controller_model"]).resolve())
    for key, value in cfg.overrides.items():
        try:
            set_path(data, key, value)
        except KeyError as exc:
            raise CampaignError(f"{p}: overrides.{key}: {exc.args[0]}") from None
    try:
        parse_scenario(data, "")
    except InputError as exc:
        raise CampaignError(f"{p}: overrides{exc}") from None
    for key, prm in cfg.parameters.items():
        try:
            base_value = get_path(data, key)
        except KeyError as exc:
            raise CampaignError(f"{p}: parameters.{key}: {exc.args[0]} in the base scenario") from None
        if prm.relative and not isinstance(base_value, int | float):
            raise CampaignError(
                f"{p}: parameters.{key}: relative needs a number in the base scenario (got {base_value!r})"
            )
    cfg = cfg.model_copy(update={"source": str(p), "base_path": str(base_file), "base_data": data})
    if cfg.sampler.kind == "mode_transitions" and cfg.sampler.fault >= len(data.get("faults", [])):
        raise CampaignError(f"{p}: sampler.fault: the base scenario has no faults[{cfg.sampler.fault}]")
    return cfg
