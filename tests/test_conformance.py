"""hil check-controller: passes on the shipped laws, fails naming the rule on broken controllers."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.conftest import hil

BAD = f"{sys.executable} tests/data/bad_controller.py"


def _check(
    cmd: str, startup_s: float = 240, timeout: float = 300
) -> tuple[int, dict[str, dict[str, object]]]:
    r = hil("check-controller", "--json", "--startup-timeout", str(startup_s), cmd, timeout=timeout)
    assert r.returncode in (0, 1), r.stdout + r.stderr
    rep = json.loads(r.stdout)
    return r.returncode, {str(x["name"]): x for x in rep["rules"]}


@pytest.mark.timeout(400)
@pytest.mark.parametrize(
    ("mode", "rule", "evidence"),
    [
        ("never_answer", "ticks_answered", "no answer to tick 0 ms within 2 s"),
        ("wrong_stamp", "stamps", "answered tick 1000 with time_boot_ms 1007"),
        ("nan", "setpoint_valid", "non-finite setpoint"),
        ("exit_2s", "ticks_answered", "exited (controller exited (code 0)"),
        ("garbage", "heartbeat", "no HEARTBEAT within"),
    ],
)
def test_broken_controller_fails_naming_the_rule(mode: str, rule: str, evidence: str) -> None:
    # garbage only never sends a HEARTBEAT: a short start-up wait is enough to see that
    code, rules = _check(f"{BAD} {mode}", startup_s=3 if mode == "garbage" else 240)
    assert code == 1
    assert rules[rule]["passed"] is False
    assert evidence in str(rules[rule]["evidence"])


@pytest.mark.timeout(600)
@pytest.mark.parametrize("law", ["baseline", "hybrid-online", "hybrid-explicit"])
def test_shipped_laws_conform(law: str) -> None:
    # the installed console script, as a user types it: the URL and config come from the environment
    code, rules = _check(
        f"{Path(sys.executable).parent / 'hil-controller'} --controller {law}",
        timeout=580,
    )
    failed = {n: r["evidence"] for n, r in rules.items() if r["required"] and r["passed"] is False}
    assert code == 0, failed
    assert rules["internals"]["passed"] is True
    assert "200/200 ticks answered" in str(rules["ticks_answered"]["evidence"])


@pytest.mark.timeout(120)
def test_unknown_controller_is_exit_2_listing_the_registered_names(tmp_path: Path) -> None:
    for spec in ("does-not-exist", "no_such_module:Law", "controllers.baseline:NoSuchClass"):
        r = hil("check-controller", spec)
        assert r.returncode == 2, (spec, r.stdout, r.stderr)
        line = r.stderr.strip()
        assert len(line.splitlines()) == 1 and "Traceback" not in line, line
        assert "baseline, hybrid-explicit, hybrid-online" in line, line
    for spec in ("does-not-exist", "no_such_module:Law"):
        r = hil("run", "scenarios/hover.yaml", "--controller", spec, "--out", str(tmp_path))
        assert r.returncode == 2 and "baseline, hybrid-explicit, hybrid-online" in r.stderr, r.stderr
        assert list(tmp_path.iterdir()) == [], (
            "no stray .controller.json (or anything) left behind (issue 18.12)"
        )
