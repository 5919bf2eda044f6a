"""The scenario pre-check: reject the common bad scenario (an unknown key, a missing key, a number out of
range) without importing pydantic, with the very line pydantic's validation would give.

It walks the parsed YAML against a table of keys, types and bounds (``hil/assets/scenario_table.json``)
generated from the pydantic models' core schema by ``python -m hil.precheck --write``;
tests/test_precheck.py fails when the table is stale. The table holds pydantic's own message for each
bound. The pre-check answers only when it can account for every error pydantic would report (the
"(+N more)" count included): any value it cannot judge (a type it does not model, a string failing its
pattern, a model validator it has no exact replica of, a fault) makes it step aside, and pydantic
validates as before. A file the pre-check passes is always validated by pydantic, so correctness never
depends on the pre-check.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from hil.errors import InputError

__all__ = [
    "MAX_DEPTH",
    "MAX_ITEMS",
    "MAX_STRING",
    "MISSION_KINDS",
    "NAME_PATTERN",
    "NUMBER_LIMIT",
    "TABLE_PATH",
    "ScenarioError",
    "build_table",
    "check_shape",
    "describe",
    "load_checked",
    "precheck",
    "read_yaml",
    "short",
]

NUMBER_LIMIT = 1e9  # |any number| in the file, also in keys validated outside this module (faults, links)
MAX_DEPTH = 16  # nesting of mappings and lists in the YAML document
MAX_ITEMS = 10_000  # entries of one list or mapping
MAX_STRING = 4_096  # characters of one string
#: a name that becomes part of a file name: no path separators, no control characters, bounded length
NAME_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.+-]{0,63}$"
MISSION_KINDS = ("hover", "dock", "scan", "write", "slide", "waypoints")

TABLE_PATH = Path(__file__).parent / "assets" / "scenario_table.json"

Loc = tuple[str | int, ...]


class ScenarioError(InputError):
    """Bad scenario input; the message is one line: ``file: key: what was expected``."""


def short(value: Any) -> str:
    """``repr(value)``, cut to 80 characters."""
    r = repr(value)
    return r if len(r) <= 80 else r[:77] + "..."


def describe(err: dict[str, Any], fields_at: Callable[[list[Any]], list[str] | None]) -> str:
    """One validation error (pydantic's ``errors()`` entry) as ``key: what was expected``;
    ``fields_at(loc)``: the keys of the model at ``loc``, None when there is none."""
    loc = [p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-"))]
    key = ".".join(str(p) for p in loc) or "(top level)"
    kind = err["type"]
    if kind == "extra_forbidden":
        valid = fields_at(loc[:-1]) or []
        close = difflib.get_close_matches(str(loc[-1]), valid, n=1, cutoff=0.6) if loc else []
        hint = f"did you mean {close[0]!r}? " if close else ""
        return f"{key}: unknown key ({hint}expected one of: {', '.join(valid) or '?'})"
    if kind == "missing":
        return f"{key}: required key is missing"
    if kind == "union_tag_invalid":
        return f"{key}: {err['msg']}"
    if kind == "string_pattern_mismatch":
        what = (
            "a name of at most 64 letters, digits and _ . + - (no path separators, spaces or control characters)"
            if err.get("ctx", {}).get("pattern") == NAME_PATTERN
            else "text without control characters"
        )
        return f"{key}: expected {what} (got {short(err.get('input'))})"
    if kind == "value_error":  # our own validators: the message already says what was expected
        return f"{key}: {err['msg'].removeprefix('Value error, ')}"
    got = err.get("input")
    got_s = "" if isinstance(got, dict | list) else f" (got {short(got)})"
    return f"{key}: {err['msg']}{got_s}"


def first_error(errs: list[dict[str, Any]], fields_at: Callable[[list[Any]], list[str] | None]) -> str:
    """The line for a list of errors: an unknown key first (a misspelt key also makes its correct
    spelling "missing"), then ``(+N more)``."""
    errs = sorted(errs, key=lambda e: e["type"] != "extra_forbidden")
    more = f" (+{len(errs) - 1} more)" if len(errs) > 1 else ""
    return f"{describe(dict(errs[0]), fields_at)}{more}"


def check_shape(data: Any) -> str | None:
    """The first place where the parsed YAML is deeper, longer or stranger than any scenario can be."""
    stack: list[tuple[Any, str, int]] = [(data, "", 0)]
    while stack:
        node, key, depth = stack.pop()
        where = key or "(top level)"
        if depth > MAX_DEPTH:
            return f"{where}: nested deeper than {MAX_DEPTH} levels"
        if isinstance(node, dict):
            if len(node) > MAX_ITEMS:
                return f"{where}: {len(node)} keys (expected at most {MAX_ITEMS})"
            for k, v in node.items():
                if not isinstance(k, str):
                    return f"{where}: key {short(k)} is not a string"
                stack.append((v, f"{key}.{k}" if key else k, depth + 1))
        elif isinstance(node, list):
            if len(node) > MAX_ITEMS:
                return f"{where}: {len(node)} entries (expected at most {MAX_ITEMS})"
            stack.extend((v, f"{key}.{i}", depth + 1) for i, v in enumerate(node))
        elif isinstance(node, str) and len(node) > MAX_STRING:
            return f"{where}: a string of {len(node)} characters (expected at most {MAX_STRING})"
        elif isinstance(node, float | int) and not isinstance(node, bool):
            if not math.isfinite(node):
                return f"{where}: {node} is not a finite number"
            if abs(node) > NUMBER_LIMIT:
                return f"{where}: {short(node)} is out of range (expected |value| <= {NUMBER_LIMIT:g})"
    return None


def read_yaml(path: Path | str) -> Any:
    """The parsed YAML of a scenario file; ScenarioError (one line) when it cannot be read or parsed."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ScenarioError(f"{p}: file not found (expected a scenario YAML file)") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise ScenarioError(
            f"{p}: cannot read ({exc.__class__.__name__}); expected a scenario YAML file"
        ) from None
    try:
        return yaml.safe_load(text)
    except RecursionError:
        raise ScenarioError(f"{p}: nested deeper than {MAX_DEPTH} levels") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "?"
        raise ScenarioError(f"{p}: {where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None


# ---- the pre-check -------------------------------------------------------------------------------------


class _Unsure(Exception):
    """The pre-check cannot tell what pydantic would say here: pydantic decides."""


def _one_surface(v: dict[str, Any]) -> bool:
    return not (v["wall"] is not None and v["pipe_wall"] is not None)


def _exactly_one(v: dict[str, Any]) -> bool:
    return sum(v[k] is not None for k in MISSION_KINDS) == 1


def _lines(v: dict[str, Any]) -> bool:
    z = [float(x) for x in v["z_m"]]
    return not abs(z[1] - z[0]) / float(v["line_spacing_m"]) > 1000


def _divide(v: dict[str, Any]) -> bool:
    rates = {k: float(x) for k, x in v.items()}
    step = 1e6 / rates["physics_hz"]
    if abs(step - round(step)) > 1e-6:
        return False
    for hz in rates.values():
        period = round(1e6 / hz)
        if abs(1e6 / hz - period) > 1e-6 or period % round(step):
            return False
    return True


def _group(v: dict[str, Any]) -> bool:
    if v["interface"] == "udp_multicast":
        return v["channel"] is None  # a group given is checked by hil.links.can: pydantic decides
    return not v["port"]


def _finite(v: float) -> bool:
    return math.isfinite(v)


#: Exact replicas of validators (mode="after"; of a model: its fields' input values, defaults filled in;
#: of a field: its input value): True when the validator surely passes. The key is the
#: validator's qualified name and the hash of its source, so an edited validator has no replica (the
#: pre-check then steps aside) until its replica is checked again and its key updated.
_REPLICAS: dict[str, Callable[[Any], bool]] = {
    "WorldCfg._one_surface:ee1197603481": _one_surface,
    "MissionCfg._exactly_one:0cc617bca539": _exactly_one,
    "ScanMission._lines:4823d8dc0d33": _lines,
    "RatesCfg._divide:cf6710af2072": _divide,
    "CanBusCfg._group:0e0b4ce26ec0": _group,
    "NoStaleContactClaim._finite:5a0727207003": _finite,
}


class _Checker:
    """One walk of a YAML tree against the table, collecting pydantic's errors in pydantic's order."""

    def __init__(self, table: dict[str, Any]) -> None:
        self.models: dict[str, Any] = table["models"]
        self.errs: list[dict[str, Any]] = []

    def check(self, node: dict[str, Any], value: Any, loc: Loc) -> None:
        k = node["k"]
        if k == "model":
            self._model(node["m"], value, loc)
        elif k == "after":
            n = len(self.errs)
            self.check(node["s"], value, loc)
            if len(self.errs) == n:  # pydantic runs a validator only on a value that validated
                replica = _REPLICAS.get(node["v"])
                arg = self._values(node["s"]["m"], value) if node["s"]["k"] == "model" else value
                if replica is None or not replica(arg):
                    raise _Unsure
        elif k == "null":
            if value is not None:
                self.check(node["s"], value, loc)
        elif k in ("float", "int"):
            if not (type(value) is int or (k == "float" and type(value) is float and math.isfinite(value))):
                raise _Unsure
            for op, bound, msg in node["b"]:
                if not _BOUNDS[op](value, bound):
                    self.errs.append({"type": op, "loc": loc, "msg": msg, "input": value})
                    break
        elif k == "str":
            if type(value) is not str or not (node["min"] <= len(value) <= node["max"]):
                raise _Unsure
            if node["pattern"] is not None and re.fullmatch(node["pattern"], value) is None:
                raise _Unsure
        elif k == "lit":
            if type(value) is not str or value not in node["e"]:
                raise _Unsure
        elif k == "tuple":
            if type(value) is not list or len(value) != len(node["i"]):
                raise _Unsure
            for i, (sub, v) in enumerate(zip(node["i"], value, strict=True)):
                self.check(sub, v, (*loc, i))
        elif k == "list":
            if type(value) is not list or not (node["min"] <= len(value) <= node["max"]):
                raise _Unsure
            for i, v in enumerate(value):
                self.check(node["i"], v, (*loc, i))
        elif k == "union":  # smart mode: valid when some member accepts the value as it is
            for sub in node["c"]:
                trial = _Checker.__new__(_Checker)
                trial.models, trial.errs = self.models, []
                try:
                    trial.check(sub, value, loc)
                except _Unsure:
                    continue
                if not trial.errs:
                    return
            raise _Unsure
        elif k == "tagged":
            tag = value.get(node["d"]) if type(value) is dict else None
            if type(tag) is not str or tag not in node["c"]:
                raise _Unsure
            self.check(node["c"][tag], value, (*loc, tag))
        else:
            raise _Unsure

    def _model(self, name: str, value: Any, loc: Loc) -> None:
        model = self.models[name]
        if model["opaque"] or type(value) is not dict:
            raise _Unsure
        fields = model["fields"]
        for key, required, _default, sub in fields:
            if key in value:
                self.check(sub, value[key], (*loc, key))
            elif required:
                self.errs.append({"type": "missing", "loc": (*loc, key), "msg": "Field required"})
        known = {f[0] for f in fields}
        for key, v in value.items():
            if key not in known:
                self.errs.append(
                    {
                        "type": "extra_forbidden",
                        "loc": (*loc, key),
                        "msg": "Extra inputs are not permitted",
                        "input": v,
                    }
                )

    def _values(self, name: str, value: dict[str, Any]) -> dict[str, Any]:
        """The model's fields after validation as a validator sees them (a default where not given;
        a nested model as its input mapping or ``{}`` for a default instance)."""
        return {key: value.get(key, default) for key, _, default, _ in self.models[name]["fields"]}


_BOUNDS: dict[str, Callable[[float, float], bool]] = {
    "greater_than": lambda v, b: v > b,
    "greater_than_equal": lambda v, b: v >= b,
    "less_than": lambda v, b: v < b,
    "less_than_equal": lambda v, b: v <= b,
}


def _fields_at(table: dict[str, Any], loc: list[Any]) -> list[str] | None:
    """hil.scenario's ``_model_at`` over the table: the keys of the model the error's parent is."""
    models, tags = table["models"], table["check_types"]
    model: str | None = table["root"]
    for part in loc:
        if isinstance(part, int):
            continue
        if model is not None and part in models[model]["unwrap"]:
            model = models[model]["unwrap"][part]
        elif isinstance(part, str) and part in tags:
            model = tags[part]
        else:
            return None
    return list(models[model]["unwrap"]) if model is not None else None


def precheck(data: Any, source: str, table: dict[str, Any] | None = None) -> None:
    """Raise ScenarioError with pydantic's line when ``data`` (a mapping that passed :func:`check_shape`)
    surely fails the scenario model on keys or bounds; return None when it found nothing or cannot tell."""
    if table is None:
        table = json.loads(TABLE_PATH.read_text())
    checker = _Checker(table)
    try:
        checker.check(table["schema"], data, ())
    except _Unsure:
        return
    if checker.errs:
        raise ScenarioError(f"{source}: {first_error(checker.errs, lambda loc: _fields_at(table, loc))}")


def load_checked(path: Path | str) -> Any:
    """Read a scenario file and run the checks that need no pydantic (shape, then the pre-check);
    ScenarioError on what they reject, else the parsed YAML for :func:`hil.scenario.parse_scenario`."""
    data = read_yaml(path)
    if isinstance(data, dict) and check_shape(data) is None:
        precheck(data, str(path))
    return data


# ---- the table, generated from the models --------------------------------------------------------------

_LEAF_KEYS = {"type", "ref", "metadata", "serialization"}


def _validator_key(fn: Any) -> str:
    import hashlib
    import inspect

    src = inspect.getsource(fn)
    return f"{fn.__qualname__}:{hashlib.sha256(src.encode()).hexdigest()[:12]}"


def _bound_messages(schema: dict[str, Any]) -> list[list[Any]]:
    """[op, bound, pydantic's message] per bound of a float/int schema, the message from pydantic itself."""
    from pydantic_core import SchemaValidator, ValidationError

    out: list[list[Any]] = []
    for key, op, probe in (
        ("gt", "greater_than", lambda b: b),
        ("ge", "greater_than_equal", lambda b: b - abs(b) - 1),
        ("lt", "less_than", lambda b: b),
        ("le", "less_than_equal", lambda b: b + abs(b) + 1),
    ):
        if key not in schema:
            continue
        bound = schema[key]
        try:
            SchemaValidator({"type": schema["type"], key: bound}).validate_python(probe(bound))  # type: ignore[misc]
        except ValidationError as exc:
            (err,) = exc.errors()
            assert err["type"] == op, err
            out.append([op, bound, err["msg"]])
    return out


def _json_default(value: Any) -> Any:
    from pydantic import BaseModel

    if isinstance(value, BaseModel):
        return {}  # a default instance: not None, and validators here only look at None-ness
    if isinstance(value, tuple | list):
        return [_json_default(v) for v in value]
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {k: _json_default(v) for k, v in value.items()}
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"{value!r}: a default the table cannot hold")


class _Builder:
    def __init__(self) -> None:
        self.models: dict[str, Any] = {}

    def node(self, s: dict[str, Any]) -> dict[str, Any]:
        t = s["type"]
        extra = set(s) - _LEAF_KEYS
        if not s.get("strict"):
            extra.discard("strict")
        if t == "tagged-union":
            extra.discard("from_attributes")  # attributes of objects: YAML gives mappings
        if t == "model":
            return {"k": "model", "m": self.model(s)}
        if t == "function-after":
            inner = s["schema"]
            fn = s["function"]
            if fn.get("type") != "no-info" or extra != {"schema", "function"}:
                return {"k": "opaque"}
            return {"k": "after", "v": _validator_key(fn["function"]), "s": self.node(inner)}
        if t == "nullable" and extra == {"schema"}:
            return {"k": "null", "s": self.node(s["schema"])}
        if t in ("float", "int") and extra <= {"gt", "ge", "lt", "le"}:
            return {"k": t, "b": _bound_messages(s)}
        if t == "str" and extra <= {"pattern", "min_length", "max_length"}:
            return {
                "k": "str",
                "pattern": s.get("pattern"),
                "min": s.get("min_length", 0),
                "max": s.get("max_length", sys.maxsize),
            }
        if t == "literal" and extra == {"expected"} and all(type(e) is str for e in s["expected"]):
            return {"k": "lit", "e": list(s["expected"])}
        if t == "tuple" and extra == {"items_schema"}:
            return {"k": "tuple", "i": [self.node(x) for x in s["items_schema"]]}
        if t == "list" and extra <= {"items_schema", "min_length", "max_length"}:
            return {
                "k": "list",
                "i": self.node(s["items_schema"]),
                "min": s.get("min_length", 0),
                "max": s.get("max_length", sys.maxsize),
            }
        if t == "union" and extra == {"choices"} and all(isinstance(c, dict) for c in s["choices"]):
            return {"k": "union", "c": [self.node(c) for c in s["choices"]]}
        if (
            t == "tagged-union"
            and extra <= {"choices", "discriminator"}
            and isinstance(s["discriminator"], str)
        ):
            return {
                "k": "tagged",
                "d": s["discriminator"],
                "c": {k: self.node(v) for k, v in s["choices"].items()},
            }
        return {"k": "opaque"}

    def model(self, s: dict[str, Any]) -> str:
        cls = s["cls"]
        name = f"{cls.__module__}.{cls.__qualname__}"
        if name in self.models:
            return name
        self.models[name] = None  # placeholder against recursion
        fs = s["schema"]
        ok = (
            fs["type"] == "model-fields"
            and s.get("config", {}).get("extra_fields_behavior") == "forbid"
            and not fs.get("computed_fields")
            and set(fs) - _LEAF_KEYS <= {"fields", "computed_fields", "model_name"}
            and set(s) - _LEAF_KEYS <= {"cls", "schema", "custom_init", "root_model", "config"}
            and not s.get("custom_init")
            and not s.get("root_model")
        )
        fields: list[list[Any]] = []
        for key, f in fs["fields"].items():
            ok = ok and set(f) - _LEAF_KEYS <= {"schema", "frozen"}
            sub = f["schema"]
            if sub["type"] == "default":
                ok = ok and set(sub) - _LEAF_KEYS <= {"schema", "default"}
                fields.append([key, False, _json_default(sub.get("default")), self.node(sub["schema"])])
            else:
                fields.append([key, True, None, self.node(sub)])
        unwrap = _unwrap_targets(cls)
        if [f[0] for f in fields] != list(unwrap):
            ok = False
        self.models[name] = {"fields": fields if ok else [], "unwrap": unwrap, "opaque": not ok}
        return name


def _unwrap_targets(cls: Any) -> dict[str, str | None]:
    """Per field of model ``cls``: the model hil.scenario's ``_model_at`` steps into (None: not a model)."""
    from pydantic import BaseModel

    from hil.scenario import _unwrap

    out: dict[str, str | None] = {}
    for key, info in cls.model_fields.items():
        target = _unwrap(info.annotation)
        is_model = isinstance(target, type) and issubclass(target, BaseModel)
        out[key] = f"{target.__module__}.{target.__qualname__}" if is_model else None
    return out


def _model_class(name: str) -> Any:
    module, _, qualname = name.rpartition(".")
    return getattr(sys.modules[module], qualname)


def build_table() -> dict[str, Any]:
    """The table of keys, types, bounds and messages, from the scenario model's core schema."""
    from hil.scenario import _CHECK_TYPES, Scenario

    b = _Builder()
    schema = b.node(Scenario.__pydantic_core_schema__)  # type: ignore[arg-type]
    # a model _model_at can step into that the schema does not validate directly: its keys only
    todo = [t for m in b.models.values() for t in m["unwrap"].values() if t is not None]
    while todo:
        target = todo.pop()
        if target not in b.models:
            b.models[target] = {"fields": [], "unwrap": _unwrap_targets(_model_class(target)), "opaque": True}
            todo.extend(t for t in b.models[target]["unwrap"].values() if t is not None)
    return {
        "root": "hil.scenario.Scenario",
        "schema": schema,
        "check_types": {tag: f"{c.__module__}.{c.__qualname__}" for tag, c in _CHECK_TYPES.items()},
        "models": b.models,
    }


def dump_table(table: dict[str, Any]) -> str:
    """The table as the text of its file (key order is the models' field order, which the messages use)."""
    return json.dumps(table, indent=1) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m hil.precheck --write``: regenerate the table; ``--check``: exit 1 when it is stale."""
    import argparse

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--write", action="store_true")
    args = p.parse_args(argv)
    text = dump_table(build_table())
    if args.write:
        TABLE_PATH.write_text(text)
        return 0
    return 0 if TABLE_PATH.exists() and TABLE_PATH.read_text() == text else 1


if __name__ == "__main__":
    sys.exit(main())
