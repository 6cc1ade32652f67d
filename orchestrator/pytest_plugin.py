"""pytest plugin: regression case files (``regress_*.toml``) collected and run as test items.

Registered through the ``pytest11`` entry point ``airbearing``, so it is active in every
pytest run of an environment where airbearing is installed. Loading it imports nothing but
pytest and the standard library; the case-file reader is imported when a case file is
collected and the simulator when a case runs.

Each case file is one test item named after the case (``regress_foo.toml::foo``), so
pytest's selection (``-k foo``), reports (``--junitxml``) and parallel runs (pytest-xdist,
where installed) apply. A failing item shows each failing check once, a line each: case,
metric or signal, time of the largest difference, baseline, now, tolerance.

Options
-------
``--airbearing-update``
    Write or rewrite the baselines of the collected cases; the changes are listed at the
    end of the run (and stored in each item's ``user_properties``).
``--airbearing-baselines DIR``
    Baseline folder (default beside each case file).
``--airbearing-fmu-dir DIR``
    Build folder of the project's FMUs (default ``$AIRBEARING_BUILD_DIR`` or ``build/fmus``).

ini settings (``pytest.ini``, or ``[tool.pytest.ini_options]`` in ``pyproject.toml``)
---------------------------------------------------------------------------------------
``airbearing_case_files``
    File name patterns of case files (default ``regress_*.toml``).
``airbearing_markers``
    Markers given to every case item (e.g. ``integration``), for ``-m`` selection.
"""

from __future__ import annotations

import fnmatch
import math
from pathlib import Path
from typing import Optional

import pytest

_DEFAULT_PATTERN = "regress_*.toml"
_CHANGES = "airbearing_changes"


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("airbearing", "airbearing regression cases")
    group.addoption("--airbearing-update", action="store_true", default=False,
                    help="write or rewrite the baselines of the collected regression cases")
    group.addoption("--airbearing-baselines", default=None, metavar="DIR",
                    help="baseline folder of the regression cases (default beside each case file)")
    group.addoption("--airbearing-fmu-dir", default=None, metavar="DIR",
                    help="build folder of the airbearing FMUs")
    group.addoption("--airbearing-isolate", default=None, metavar="NAME,...|all|default",
                    help="run these components' FMUs in worker processes of their own, as airbearing regress "
                         "--isolate: an FMU that crashes or hangs fails its case, and the other cases run")
    group.addoption("--airbearing-step-timeout", type=float, default=None, metavar="SECONDS",
                    help="longest wall time of an FMU call (an isolated FMU past it fails its case)")
    parser.addini("airbearing_case_files", "file name patterns of airbearing regression case files",
                  type="args", default=[_DEFAULT_PATTERN])
    parser.addini("airbearing_markers", "markers given to every airbearing regression case item",
                  type="args", default=[])


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "airbearing_case: an airbearing regression case file (added by the plugin)")
    config.pluginmanager.register(_UpdateSummary(), "airbearing-update-summary")
    for option in ("airbearing_fmu_dir", "airbearing_baselines"):  # found now, not as a traceback in every case
        value = config.getoption(option)
        if value and Path(value).exists() and not Path(value).is_dir():
            raise pytest.UsageError(f"--{option.replace('_', '-')} {value} is a file; it names a folder")
    timeout = config.getoption("airbearing_step_timeout")
    if timeout is not None and not (timeout > 0 and math.isfinite(timeout)):
        raise pytest.UsageError(f"--airbearing-step-timeout {timeout!r} must be a positive number of seconds")
    isolate = config.getoption("airbearing_isolate")
    if isolate is not None and not isolate.strip(" ,"):
        raise pytest.UsageError("--airbearing-isolate names no component: give NAME,..., all or default")
    config._airbearing_case_names = {}


def pytest_collect_file(file_path: Path, parent: pytest.Collector) -> Optional["CaseFile"]:
    patterns = parent.config.getini("airbearing_case_files")
    if any(fnmatch.fnmatch(file_path.name, p) for p in patterns):
        return CaseFile.from_parent(parent, path=file_path)
    return None


class CaseFile(pytest.File):
    """A case file: one item, the case."""

    def collect(self):
        from .regress_case import load_case

        from .regress_case import claim_baseline

        baselines = self.config.getoption("airbearing_baselines")
        case = load_case(self.path, Path(baselines) if baselines else None)
        # two case files of one name in one baselines folder would write over each other's baseline
        claim_baseline(self.config._airbearing_case_names, case)
        item = CaseItem.from_parent(self, name=case.name, case=case)
        item.add_marker("airbearing_case")
        for marker in self.config.getini("airbearing_markers"):
            item.add_marker(marker)
        yield item

    def repr_failure(self, excinfo):
        from .regress_case import CaseFileError

        if isinstance(excinfo.value, CaseFileError):
            return str(excinfo.value)
        return super().repr_failure(excinfo)


class CaseFailed(Exception):
    """A case's checks failed, or it could not compare; ``args[0]`` holds the lines."""


class CaseItem(pytest.Item):
    """One regression case run through :func:`orchestrator.regress.regress`."""

    def __init__(self, *, case, **kwargs):
        super().__init__(**kwargs)
        self.case = case

    def runtest(self) -> None:
        from .regress import failure_lines, regress

        fmu_dir = self.config.getoption("airbearing_fmu_dir")
        update = self.config.getoption("airbearing_update")
        (report,) = regress([self.case], update=update, fmu_dir=Path(fmu_dir) if fmu_dir else None,
                            isolate=self.config.getoption("airbearing_isolate"),
                            step_timeout=self.config.getoption("airbearing_step_timeout"))
        if update and report.error is None:
            self.user_properties.append((_CHANGES, "\n".join(report.changed) or "unchanged"))
        lines = failure_lines(report)
        if lines:
            raise CaseFailed(lines)

    def repr_failure(self, excinfo, style=None):
        from .errors import CosimError
        from .regress import RegressionError
        from .regress_case import CaseFileError
        from .scenario import ScenarioError

        if isinstance(excinfo.value, CaseFailed):
            return "\n".join(excinfo.value.args[0])
        if isinstance(excinfo.value, (RegressionError, CaseFileError, ScenarioError, CosimError)):
            return f"{self.case.name}: {excinfo.value}"
        return super().repr_failure(excinfo, style=style)

    def reportinfo(self):
        return self.path, 0, f"airbearing case {self.case.name}"


class _UpdateSummary:
    """Lists, at the end of a run with ``--airbearing-update``, what each case's baseline changed."""

    def __init__(self) -> None:
        self.changes: list[tuple[str, str]] = []

    @pytest.hookimpl
    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        if report.when == "call":
            self.changes.extend((report.nodeid, v) for k, v in report.user_properties if k == _CHANGES)

    @pytest.hookimpl
    def pytest_terminal_summary(self, terminalreporter) -> None:
        if not self.changes:
            return
        terminalreporter.section("airbearing baselines written")
        for nodeid, text in self.changes:
            terminalreporter.write_line(nodeid)
            for line in text.splitlines():
                terminalreporter.write_line(f"  {line}")
