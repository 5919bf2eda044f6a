"""pytest plugin: ``pytest scenarios/`` collects each scenario YAML as a test item that runs it.

Registered through the ``pytest11`` entry point, so any CI that runs pytest runs the HIL suite. Only YAML
files inside a directory named ``scenarios`` are collected (other YAML in a tree is left alone).
Options: ``--hil-out DIR`` (recordings; default a pytest tmp dir), ``--hil-controller NAME|CMD``,
``--hil-seed N``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.scenario import ScenarioError, load_scenario


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("aerial-hil")
    group.addoption("--hil-out", default=None, help="directory for the recordings of collected scenarios")
    group.addoption("--hil-controller", default=None, help="controller for every collected scenario")
    group.addoption("--hil-seed", type=int, default=None, help="seed for every collected scenario")


def pytest_collect_file(parent: pytest.Collector, file_path: Path) -> pytest.Collector | None:
    if file_path.suffix in (".yaml", ".yml") and file_path.parent.name == "scenarios":
        return ScenarioFile.from_parent(parent, path=file_path)
    return None


class ScenarioFile(pytest.File):
    """A scenario file: one item, the run."""

    def collect(self) -> list[pytest.Item]:
        return [ScenarioItem.from_parent(self, name=self.path.stem)]


class ScenarioFailed(Exception):
    """The run's verdict failed (message: the reason and the check table)."""


class ScenarioItem(pytest.Item):
    """Runs one scenario through the harness; fails with the verdict's reason and the check table."""

    def runtest(self) -> None:
        from hil.runner import check_table, run

        try:
            sc = load_scenario(self.path)
        except ScenarioError as exc:
            raise ScenarioFailed(str(exc)) from None
        opt = self.config.getoption
        out = opt("--hil-out")
        out_dir = Path(out) if out else self.config._tmp_path_factory.mktemp(sc.name)  # type: ignore[attr-defined]
        res = run(
            sc, out_dir, seed=opt("--hil-seed"), controller=opt("--hil-controller"), scenario_path=self.path
        )
        self._suite_property(f"recording.{self.name}", str(res.recording))
        self._suite_property(f"realtime_factor.{self.name}", f"{res.realtime_factor:.1f}")
        if not res.verdict.passed:
            rows = "\n".join(
                f"  {n}: measured {m}, bound {b}: {ok}" for n, m, b, ok in check_table(res.verdict.checks)
            )
            raise ScenarioFailed(f"{res.verdict.reason}\n{rows}\nrecording: {res.recording}")

    def _suite_property(self, name: str, value: str) -> None:
        """A suite-level JUnit property (what the ``record_testsuite_property`` fixture does): per-test
        <properties> break the Jenkins junit-4 and xunit junit-10 schemas that CI servers validate."""
        from _pytest.junitxml import xml_key  # pytest's own key for its LogXML; no public accessor

        xml = self.config.stash.get(xml_key, None)
        if xml is not None:
            xml.add_global_property(name, value)

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> str:
        if isinstance(excinfo.value, ScenarioFailed):
            return f"{self.path.name}: {excinfo.value}"
        return str(super().repr_failure(excinfo))

    def reportinfo(self) -> tuple[Path, int, str]:
        return self.path, 0, f"scenario {self.name}"
