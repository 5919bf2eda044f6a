"""The controller contract: one module, the page generated from it, the config every scenario writes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jsonschema
import pytest

from hil.commands.contract import reference_page
from hil.controller_process import config_for
from hil.links import contract, protocol
from hil.scenario import load_scenario
from tests.conftest import REPO, SCENARIOS, hil

PAGE = REPO / "docs" / "controller-contract.md"


def test_reference_page_is_current() -> None:
    assert PAGE.read_text() == reference_page(), (
        "regenerate: hil contract --markdown > docs/controller-contract.md"
    )


def test_cli_prints_schema_and_page() -> None:
    r = hil("contract", "--json-schema")
    assert r.returncode == 0, r.stderr
    schema = json.loads(r.stdout)
    assert set(schema["properties"]) == set(contract.ControllerConfig.model_fields)
    r = hil("contract", "--markdown")
    assert r.returncode == 0 and r.stdout == reference_page()


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_writes_a_config_valid_against_the_schema(path: Path) -> None:
    from hil.plant import CONTACT_OFFSET_M
    from hil.sensors import period_us

    sc = load_scenario(path)
    routed, c = sc.links.can_channels(), sc.links.can
    # what CanBridge.open() hands over, without opening the bus
    can = {"interface": c.interface, "channel": c.resolved_channel(), "port": c.port, "route": sorted(routed)}
    cfg = config_for(
        sc,
        control_period_s=period_us(sc.rates.control_hz) / 1e6,
        lockstep=sc.clock.mode == "lockstep",
        can=can if routed else None,
        contact_offset_m=CONTACT_OFFSET_M,
    )
    doc = json.loads(cfg.to_json())
    jsonschema.validate(doc, contract.json_schema())
    assert contract.ControllerConfig.model_validate(doc) == cfg  # what the controller reads back
    if sc.world.obstacles:
        assert len(doc["guards_ned"]) == len(sc.world.obstacles)
        assert doc["guards_ned"][0]["center"][2] < 0  # NED: above the floor is negative down


def test_schema_rejects_a_wrong_config() -> None:
    bad = {"surface": {"x_ned": "far"}, "contact_offset_m": -1}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, contract.json_schema())
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"unknown_key": 1}, contract.json_schema())


def _documented_keys(text: str) -> set[str]:
    sec = text.split("## Config file", 1)[1].split("\n## ", 1)[0]
    return {m.group(1) for m in re.finditer(r"^\| ([a-z_\[\].]+) \|", sec, re.M)} - {"key"}


def test_page_and_readme_list_exactly_the_keys_of_the_code() -> None:
    code = {k for k, *_ in contract.config_keys()}
    assert _documented_keys(PAGE.read_text()) == code
    # the README links the page; any config key it names (surface.*, guards_ned, ...) is one of the code's
    readme = (REPO / "README.md").read_text()
    assert "docs/controller-contract.md" in readme
    top = "|".join(k for k in contract.ControllerConfig.model_fields if k != "can")  # `can` is also a module
    mentioned = set(re.findall(rf"`((?:{top})(?:\[\])?(?:\.[a-z_]+)?)`", readme))
    assert mentioned <= code, mentioned - code
    # and the file a run writes has the same keys as the page
    written = json.loads(contract.ControllerConfig().to_json())
    assert set(written) == {k for k in code if "." not in k}


def test_contract_constants_match_the_plant_and_the_wire() -> None:
    from hil.plant import CONTACT_OFFSET_M, VehicleParams

    v = VehicleParams()
    assert v.mass_kg == contract.NOMINAL_MASS_KG
    assert pytest.approx(4 * v.rotor_max_thrust_n) == contract.THRUST_FULL_SCALE_N
    assert contract.ControllerConfig().contact_offset_m == pytest.approx(CONTACT_OFFSET_M)
    assert protocol.INTERNAL_FIELDS is contract.INTERNAL_FIELDS
    assert len(contract.INTERNAL_FIELDS) <= contract.DEBUG_FLOAT_ARRAY_LEN
    assert len(set(contract.INTERNAL_FIELDS)) == len(contract.INTERNAL_FIELDS)


def test_config_load_names_the_file_and_key(tmp_path: Path) -> None:
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"surface": {"x_ned": "far"}}))
    with pytest.raises(ValueError, match=r"c\.json: surface\.x_ned: "):
        contract.ControllerConfig.load(p)
    p.write_text("{not json")
    with pytest.raises(ValueError, match=r"c\.json"):
        contract.ControllerConfig.load(p)
    assert contract.ControllerConfig.load(None) == contract.ControllerConfig()
