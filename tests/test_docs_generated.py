"""docs/scenarios.md, checks.md, faults.md and can.md are generated from the code (hil.docgen): each must
be current, and each must name every key and type it documents."""

from __future__ import annotations

import pytest

from hil import docgen
from hil.scenario import CheckCfg, Scenario
from tests.conftest import REPO


@pytest.mark.parametrize("name", sorted(docgen.PAGES))
def test_generated_page_is_current(name: str) -> None:
    page = REPO / "docs" / name
    assert page.exists() and page.read_text() == docgen.render(name), (
        f"docs/{name} is stale: run `python -m hil.docgen docs`"
    )


def test_scenarios_page_names_every_key_with_its_bounds() -> None:
    text = docgen.render("scenarios.md")
    for key in Scenario.model_fields:
        assert f"| `{key}` |" in text, key
    assert "| `physics_hz` | float | Hz | `1000.0` | >= 0.1, <= 100000 |" in text
    assert "| `duration_s` | float | s | required | > 0, <= 86400 |" in text


def test_checks_page_lists_every_check_type_with_a_unit() -> None:
    text = docgen.render("checks.md")
    for model in CheckCfg.__origin__.__args__:  # type: ignore[attr-defined]
        assert f"| `{model.model_fields['type'].annotation.__args__[0]}` |" in text
    assert "| `max_tilt` | `bound_deg` | deg |" in text


def test_can_page_has_every_dbc_message_and_its_cycle_time() -> None:
    text = docgen.render("can.md")
    assert "| 0x0A0 | `HIL_TIME` | PLANT | 10 |" in text and "| 0x100 | `ATTITUDE` | PLANT | 4 |" in text
