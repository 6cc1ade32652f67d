"""System regression tests: cases run end to end and compared with stored baselines.

A case (:class:`~orchestrator.regress_case.RegressionCase`, read from a case file
``regress_<name>.toml``, see ``docs/regression.md``) names a scenario, its overrides, the
quantities compared and their tolerances. :func:`run_case` runs it through
:func:`orchestrator.experiment.run_scenario` (the same path as ``airbearing simulate``, no
plots); :func:`compare_case` compares the run with the case's baseline, two files beside the
case file (or in another folder):

* ``<name>.json``: the summary metrics of :func:`case_metrics`, flattened to scalars
  (``valve_open_time_s[2]`` is the z axis), with the tolerances they were stored under, the
  model names of the components and the versions that made them;
* ``<name>.csv.gz``: the compared signals, every ``every``-th recorded row (default 20), as
  gzip CSV of ``repr`` floats (round-trip exact); a cell is empty where a signal with a
  coarser decimation is not sampled.

The project's own nine cases are ``orchestrator/regression/regress_*.toml``.

Tolerances (:data:`~orchestrator.regress_case.METRIC_TOLERANCES`, ``SIGNAL_TOLERANCE``)
-------------------------------------------------------------------------------------
A value passes when ``|now - baseline| <= abs + rel * |baseline|``; a missing value
(``None``, e.g. a run that never settles) passes only against a missing value.

* counts (valve firings, samples): exact;
* times on the communication grid (settling, dead-band entry): 1e-6 s absolute (a changed
  switching decision moves them by a whole step, 0.05 s);
* every other metric: 1e-6 relative plus a small absolute floor in its unit (1e-9 deg,
  s, ...; 1e-16 rad^2 for variances);
* signals: 1e-8 in the column's unit (rad, rad/s, s; valve commands are -1, 0, +1).

The evidence (chapter-6 runs, FKEq and FKEqb, 60 s, seed 1): the noise is a fixed sequence
for a seed, and the closed loop does not amplify small differences. Perturbing the inertia
``J_xx`` by a relative 1e-14 .. 1e-7 or ``phi0`` by 1e-12 .. 1e-6 rad changed the
trajectories by 3.5 times the perturbation at most (3.5e-12 for 1e-12) and no valve command
at any step; the first changed switching decision needed a relative 1e-6 on ``J_xx`` (FKEq),
and then trajectories differ by 2e-2 rad. A different CPU, libm or BLAS changes results at
the level of rounding (1e-16 relative per operation, 1e-13 after amplification), four orders
of magnitude below the tolerances above and ten below what a changed decision does. A
changed seed moves the settling time by about a second and trajectories by 3e-2 rad.

So a baseline written on one machine passes on another (another CPU, libm, BLAS, Python or
numpy build) as long as no switching decision of the bang-bang controller lands within
rounding of its threshold; a decision that flips is a real difference and fails. In this
process and a fresh one, and after reinstalling the package, the numbers are the same bit
for bit (same seed, same numbers): ``tests/test_regress_reproducible.py`` checks that.

Scenario files and cases may name a swapped component by a special path,
``builtin:c-plant``: the C plant ``AirBearingPlantC`` of ``foreign/build_c_plant.py``, built
here with gcc at run time (:func:`builtin_fmu`, cached beside our own FMUs and rebuilt when
its sources change).
"""

from __future__ import annotations

import contextlib
import csv
import gzip
import hashlib
import importlib.util
import io
import json
import math
import os
import sys
import tempfile
import time as _time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Optional, Sequence
from xml.etree import ElementTree as ET

import numpy as np

from fmus.errors import AirbearingError

from .regress_case import (BUILTIN_PREFIX, METRIC_TOLERANCES, SIGNAL_EVERY, SIGNAL_TOLERANCE, CaseFileError,
                           RegressionCase, SignalRule, Tolerance, builtin_case_dir, builtin_cases, find_cases,
                           load_case, name_matches, unique_cases)
from .scenario import Scenario, ScenarioError, load_scenario

__all__ = ["RegressionCase", "RegressInterrupted", "Check", "CaseRun", "CaseReport", "RegressionError", "CaseFileError",
           "METRIC_TOLERANCES", "SIGNAL_TOLERANCE", "SIGNAL_EVERY", "default_baseline_dir", "builtin_fmu",
           "resolve_builtins", "case_scenario", "run_case", "case_metrics", "compare_case", "Baseline", "read_baseline",
           "write_baseline", "regress", "select_cases", "flatten_metrics", "format_table", "failure_lines",
           "junit_xml", "load_case", "find_cases", "builtin_cases"]

_HERE = Path(__file__).resolve().parent
_PROJECT_ROOT = _HERE.parent
#: largest difference of the time column between baseline and run (s)
TIME_TOLERANCE = 1e-9
#: how a signal's check that could not compare its rows (other rows than the baseline's) begins its note
_ROWS_DIFFER = "not the same rows"


class RegressionError(AirbearingError, RuntimeError):
    """The regression suite cannot run (unreadable baseline, no C compiler...)."""


def default_baseline_dir() -> Path:
    """``orchestrator/regression`` beside this module: the built-in cases and their baselines."""
    return builtin_case_dir()


# -- builtin FMUs ------------------------------------------------------------------------------

def _load_c_builder():
    """``foreign/build_c_plant.py`` is not an installed package: load it by path."""
    name = "airbearing_foreign_build_c_plant"
    if name in sys.modules:
        return sys.modules[name]
    path = _PROJECT_ROOT / "foreign" / "build_c_plant.py"
    if not path.is_file():
        raise RegressionError(f"builtin:c-plant needs {path} (the project's source tree)")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _c_plant(dest: Path) -> Path:
    builder = _load_c_builder()
    h = hashlib.sha256()
    for path in sorted((_PROJECT_ROOT / "foreign").rglob("*")):
        if path.is_file() and path.suffix in (".py", ".c", ".h"):
            h.update(path.relative_to(_PROJECT_ROOT).as_posix().encode())
            h.update(path.read_bytes())
    digest = h.hexdigest()[:12]
    fmu = dest / f"{builder.MODEL_NAME}.fmu"
    stamp = dest / f"{builder.MODEL_NAME}.sha"
    if fmu.is_file() and stamp.is_file() and stamp.read_text().strip() == digest:
        return fmu
    try:
        built = builder.build_c_plant(dest)
    except builder.CPlantBuildError as exc:
        raise RegressionError(f"builtin:c-plant: {exc}") from exc
    stamp.write_text(digest + "\n")
    return built


_BUILTINS = {"c-plant": _c_plant}


def builtin_fmu(name: str, fmu_dir: Optional[Path] = None) -> Path:
    """Build (or reuse) a builtin FMU named by ``builtin:NAME``.

    Parameters
    ----------
    name : str
        ``"c-plant"`` (``AirBearingPlantC``), with or without the ``builtin:`` prefix.
    fmu_dir : Path, optional
        Build folder of our FMUs; the builtin goes to its ``foreign/`` subfolder.

    Raises
    ------
    ScenarioError
        For an unknown name.
    RegressionError
        If it cannot be built.
    """
    from fmus.build import default_build_dir

    key = name[len(BUILTIN_PREFIX):] if name.startswith(BUILTIN_PREFIX) else name
    if key not in _BUILTINS:
        raise ScenarioError(f"unknown builtin FMU {name!r}; known: "
                            + ", ".join(BUILTIN_PREFIX + k for k in _BUILTINS))
    dest = Path(fmu_dir or default_build_dir()) / "foreign"
    dest.mkdir(parents=True, exist_ok=True)
    return _BUILTINS[key](dest)


def resolve_builtins(scenario: Scenario, fmu_dir: Optional[Path] = None) -> Scenario:
    """The scenario with every ``builtin:NAME`` replacement turned into a built FMU's path."""
    if not any(str(p).startswith(BUILTIN_PREFIX) for p in scenario.replace.values()):
        return scenario
    replace = {name: str(builtin_fmu(p, fmu_dir)) if str(p).startswith(BUILTIN_PREFIX) else p
               for name, p in scenario.replace.items()}
    return scenario.with_overrides(replace=replace)


# -- running -----------------------------------------------------------------------------------

def case_scenario(case: RegressionCase, fmu_dir: Optional[Path] = None) -> Scenario:
    """The scenario a case runs: its scenario file (or SSP) with the case's overrides applied.

    Raises
    ------
    ScenarioError
        For a missing or invalid scenario, or an override out of range.
    RegressionError
        If a builtin FMU cannot be built.
    """
    if case.scenario.suffix == ".ssp":
        if not case.scenario.is_file():
            raise ScenarioError(f"case {case.name}: SSP file {case.scenario} does not exist")
        from .ssp import read_ssp

        options = read_ssp(case.scenario).options
        timing = {} if options is None else {
            "start_time": options.start_time, "stop_time": options.stop_time, "step": options.step,
            "algorithm": options.algorithm, "order": list(options.order) if options.order else None}
        scenario = Scenario(name=case.name, system=str(case.scenario), base_dir=case.scenario.parent, **timing)
    else:
        scenario = load_scenario(case.scenario)
    scenario = scenario.with_overrides(
        parameters={**scenario.parameters, **case.parameters},
        replace={**{k: (v if v.startswith(BUILTIN_PREFIX) else str(scenario.resolve(v)))
                    for k, v in scenario.replace.items()}, **case.replace},
        mapping={**{k: str(scenario.resolve(v)) for k, v in scenario.mapping.items()}, **case.mapping},
        **case.overrides)
    scenario.validate()
    return resolve_builtins(scenario, fmu_dir)


def flatten_metrics(metrics: dict, prefix: str = "") -> dict[str, object]:
    """Nested metrics as ``{"a.b[i]": scalar}``; lists are indexed, None kept."""
    out: dict[str, object] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_metrics(value, name + "."))
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                out[f"{name}[{i}]"] = _scalar(v)
        else:
            out[name] = _scalar(value)
    return out


def _scalar(v):
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    f = float(v)
    return f if math.isfinite(f) else None


@dataclass
class CaseRun:
    """What one case produced now.

    Attributes
    ----------
    metrics : dict
        Flattened metrics the case compares.
    signals : dict
        ``"time"`` and every compared recorded column, at every recorded row.
    summary : dict
        The run's ``summary.json`` content.
    error : str, optional
        Why the simulation failed (then ``metrics`` and ``signals`` are empty).
    wall_time_s : float
    available : dict
        ``{"metrics": [...], "signals": [...]}``: every name the run had, compared or not.
    """

    metrics: dict
    signals: dict
    summary: dict
    error: Optional[str] = None
    wall_time_s: float = 0.0
    available: dict = field(default_factory=dict)


def run_case(case: RegressionCase, fmu_dir: Optional[Path] = None,
             progress: Optional[Callable[[int, int, float], None]] = None, isolate=None,
             step_timeout: Optional[float] = None, on_hang: Optional[Callable] = None) -> CaseRun:
    """Run a case's scenario (no plots) and collect the metrics and signals it compares.

    Errors building the system are raised; a failed simulation is returned with ``error`` set.
    ``progress(k, n, t)`` is called after every row (:func:`~orchestrator.experiment.run_scenario`:
    a ``KeyboardInterrupt`` it raises stops the run between two steps and propagates);
    ``isolate``, ``step_timeout`` and ``on_hang`` are ``run_scenario``'s (docs/isolation.md).
    """
    from .experiment import run_scenario

    if not isinstance(case, RegressionCase):
        raise TypeError(f"run_case takes a RegressionCase, not {type(case).__name__}: read a case file with "
                        "orchestrator.regress.select_cases(paths)")

    start = _time.perf_counter()
    scenario = case_scenario(case, fmu_dir)
    with tempfile.TemporaryDirectory(prefix=f"airbearing_regress_{case.name}_") as tmp:
        outcome = run_scenario(scenario, Path(tmp), fmu_dir=fmu_dir, plots=False, progress=progress,
                               isolate=isolate, step_timeout=step_timeout, on_hang=on_hang)
    if outcome.error is not None:
        return CaseRun({}, {}, outcome.summary, error=str(outcome.error),
                       wall_time_s=_time.perf_counter() - start)
    data = outcome.result.as_dict()
    signals = {"time": np.asarray(data["time"], dtype=float)}
    text = [c for c in data if np.asarray(data[c]).dtype.kind not in "biuf"]  # String outputs: not signals
    named = [c for c in text if c in case.signals_compare]
    if named:
        raise RegressionError(f"case {case.name}: signals.compare names {', '.join(named)}, a String output: "
                              "signals are numbers compared within a tolerance; leave it out")
    chosen = [c for c in data if case.compares_signal(c) and c not in text]
    # in the order of the case's patterns, then the recorded order
    rank = {c: min(i for i, p in enumerate(case.signals_compare) if name_matches(c, (p,))) for c in chosen}
    signals.update({c: np.asarray(data[c], dtype=float) for c in sorted(chosen, key=rank.__getitem__)})
    every_metric = {}
    if case.metrics_compare:
        every_metric = flatten_metrics(case_metrics(scenario, data, outcome.summary))
    metrics = {k: v for k, v in every_metric.items() if case.compares_metric(k)}
    return CaseRun(metrics, signals, outcome.summary, wall_time_s=_time.perf_counter() - start,
                   available={"metrics": list(every_metric), "signals": [c for c in data if c != "time"]})


def case_metrics(scenario: Scenario, data: dict, summary: dict) -> dict:
    """:func:`~orchestrator.summary.summarize_loop` against the scenario's own reference.

    ``run_scenario`` measures errors from (0, 0, 0) after 35 s; here the reference is the
    controller's ``phi_ref theta_ref psi_ref`` of the scenario (0 where not set) and the
    steady-state window starts at 35 s or half-way through a shorter run, so a reference
    step (the bench rotation) is measured too. Adds ``peak_rate_deg_s`` (largest true
    body rate per axis).
    """
    from .summary import summarize_loop

    if summary.get("kind") == "generic system" or not isinstance(summary.get("controller"), dict):
        # not our loop: the run's own generic figures (per signal: first, last, min, max, ...)
        return dict(summary.get("metrics") or {})
    reference = tuple(float(scenario.parameters.get(f"controller.{a}_ref", 0.0)) for a in ("phi", "theta", "psi"))
    after = min(35.0, scenario.start_time + 0.5 * (scenario.stop_time - scenario.start_time))
    dead_band = math.radians(summary["controller"]["k_db_deg"])
    metrics = summarize_loop(data, dead_band=dead_band, reference=reference, after=after)
    rates = [data.get(f"plant.w_{x}") for x in ("x", "y", "z")]
    if all(r is not None for r in rates):
        metrics["peak_rate_deg_s"] = [float(np.degrees(np.max(np.abs(r)))) for r in rates]
    return metrics


# -- baselines ---------------------------------------------------------------------------------

@dataclass
class Baseline:
    """A stored baseline: the JSON document and the signals (``None`` where a cell is empty)."""

    doc: dict
    signals: Optional[dict]  # column -> (times, values) of the rows where the column has a value


def _rows(case: RegressionCase, signals: dict) -> list[int]:
    """Row indices stored: the union of every signal's decimation."""
    n = len(signals["time"])
    rows: set[int] = set()
    for col in signals:
        if col != "time":
            rows.update(range(0, n, case.signal_rule(col).every))
    return sorted(rows) if rows else list(range(0, n, case.signal_default.every))


def write_baseline(case: RegressionCase, run: CaseRun) -> tuple[Path, Path]:
    """Store a case's metrics (JSON) and decimated signals (gzip CSV, repr floats).

    Raises
    ------
    RegressionError
        If the run failed.
    """
    if run.error is not None:
        raise RegressionError(f"case {case.name}: the run failed, no baseline written: {run.error}")
    json_path, csv_path = case.baseline_paths
    try:
        json_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RegressionError(f"case {case.name}: the baselines folder {json_path.parent} cannot be made "
                              f"({exc.strerror or exc}): name a folder") from None
    for path in (json_path, csv_path):
        if path.is_dir():
            raise RegressionError(f"case {case.name}: baseline {path} is a folder; remove it to write the baseline")
    cols = list(run.signals)
    trajectory = {"file": csv_path.name, "every": case.signal_default.every,
                  "tolerance": case.signal_default.tolerance.abs, "columns": cols}
    rules = {c: _rule_doc(case.signal_rule(c)) for c in cols
             if c != "time" and case.signal_rule(c) != case.signal_default}
    if rules or case.signal_default.tolerance.rel or case.signal_default.window:
        trajectory["rules"] = {"(default)": _rule_doc(case.signal_default), **rules}
    scenario = case.scenario if case.path is None else Path(os.path.relpath(case.scenario, case.path.parent))
    doc = {
        "case": case.name,
        "scenario": scenario.as_posix(),
        "what": case.description,
        "versions": run.summary.get("versions"),
        "components": {n: c.get("model") for n, c in (run.summary.get("components") or {}).items()},
        "metrics": run.metrics,
        "tolerances": {k: case.metric_tolerance(k).label for k in run.metrics},
        "trajectory": trajectory,
    }
    json_path.write_text(json.dumps(doc, indent=1) + "\n")
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(cols)
    every = {c: (1 if c == "time" else case.signal_rule(c).every) for c in cols}
    for i in _rows(case, run.signals):
        writer.writerow([repr(float(run.signals[c][i])) if i % every[c] == 0 else "" for c in cols])
    # mtime=0: the same content gives the same bytes
    csv_path.write_bytes(gzip.compress(text.getvalue().encode(), mtime=0))
    return json_path, csv_path


def _rule_doc(rule: SignalRule) -> dict:
    out = {"every": rule.every, "tolerance": rule.tolerance.label}
    if rule.window is not None:
        out["window"] = list(rule.window)
    return out


def read_baseline(case: RegressionCase) -> Optional[Baseline]:
    """A case's stored baseline, or None if its JSON file does not exist.

    Raises
    ------
    RegressionError
        For a file that cannot be read, or a baseline of another case.
    """
    json_path, csv_path = case.baseline_paths
    fix = "; run --update to write it again (if the run is the one to trust)"
    for path in (json_path, csv_path):
        if path.is_dir():
            raise RegressionError(f"baseline {path} is a folder, not a baseline file; remove it and run --update")
    if not json_path.is_file():
        return None
    try:
        doc = json.loads(json_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RegressionError(f"baseline {json_path} is not valid JSON: {exc}{fix}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("metrics", {}), dict):
        raise RegressionError(f"baseline {json_path} is not a baseline (no metrics table){fix}")
    odd = [k for k, v in doc.get("metrics", {}).items() if v is not None and not isinstance(v, (int, float, str))]
    if odd:
        raise RegressionError(f"baseline {json_path}: metric {odd[0]} is {doc['metrics'][odd[0]]!r}, not a number or "
                              f"a string (edited by hand?){fix}")
    if doc.get("case") != case.name:
        raise RegressionError(f"baseline {json_path} belongs to case {doc.get('case')!r}, not {case.name!r}")
    if not csv_path.is_file():
        return Baseline(doc, None)
    try:
        rows = list(csv.reader(io.StringIO(gzip.decompress(csv_path.read_bytes()).decode())))
        if not rows:
            raise ValueError("it holds no line")
        cols = rows[0]
        if cols[0] != "time" or any(len(r) != len(cols) for r in rows[1:]):
            raise ValueError("the first column must be time and every row as long as the header")
        table = [[float(x) if x != "" else math.nan for x in r] for r in rows[1:]]
        present = np.array([[x != "" for x in r] for r in rows[1:]], dtype=bool).reshape(-1, len(cols))
    except (OSError, EOFError, UnicodeDecodeError, IndexError, ValueError) as exc:
        raise RegressionError(f"baseline {csv_path} cannot be read: {exc or type(exc).__name__}{fix}") from None
    values = np.array(table, dtype=float).reshape(-1, len(cols))
    t = values[:, 0]
    signals = {c: (t[present[:, j]], values[present[:, j], j]) for j, c in enumerate(cols) if j > 0}
    return Baseline(doc, signals)


# -- comparison --------------------------------------------------------------------------------

@dataclass
class Check:
    """One compared quantity.

    Attributes
    ----------
    case : str
    kind : str
        ``"metric"`` or ``"signal"``.
    quantity : str
        Flattened metric name or signal column.
    baseline, now : object
        The values compared (for a signal: at the largest difference).
    delta : float, optional
        ``now - baseline`` (for a signal: the largest, beyond its bound by the most).
    tolerance : str
    passed : bool
    time : float, optional
        For a signal: the time of the largest difference (s).
    note : str
        Why a check could not compare values (a missing quantity, different rows).
    """

    case: str
    kind: str
    quantity: str
    baseline: object
    now: object
    delta: Optional[float]
    tolerance: str
    passed: bool
    time: Optional[float] = None
    note: str = ""

    @property
    def message(self) -> str:
        """One line: case, quantity, time of the largest difference, baseline, now, tolerance."""
        where = f" at t = {self.time:.6g} s" if self.time is not None else ""
        text = f"{self.case}: {self.kind} {self.quantity}{where}: baseline {_fmt(self.baseline)}, now {_fmt(self.now)}"
        if self.delta is not None:
            text += f", difference {self.delta:+.3g}"
        text += f", tolerance {self.tolerance}"
        return text + (f" ({self.note})" if self.note else "")


@dataclass
class CaseReport:
    """The outcome of one case: its checks, or the error that kept it from comparing."""

    case: RegressionCase
    checks: list = field(default_factory=list)
    error: Optional[str] = None
    changed: list = field(default_factory=list)  # --update: what changed
    wall_time_s: float = 0.0

    @property
    def passed(self) -> bool:
        """No error and every check passed."""
        return self.error is None and all(c.passed for c in self.checks)

    @property
    def failures(self) -> list:
        """The checks that failed, in order (metrics, then signals)."""
        return [c for c in self.checks if not c.passed]


def _compare_value(tol: Tolerance, base, now) -> tuple[Optional[float], bool]:
    if base is None or now is None or isinstance(base, str) or isinstance(now, str):
        return None, base == now
    delta = float(now) - float(base)
    return delta, abs(delta) <= tol.bound(float(base))


def _update_hint(case: RegressionCase) -> str:
    where = f" {case.path}" if case.path is not None else ""
    if case.path is not None and case.baseline_dir.resolve() != case.path.parent.resolve():
        where += f" --baselines {case.baseline_dir}"
    return f"run `airbearing regress{where} --update` (or pytest --airbearing-update) to create it"


def _compare_signal(case: RegressionCase, col: str, now_t, now_v, base_t, base_v,
                    rule: Optional[SignalRule] = None) -> Check:
    rule = rule or case.signal_rule(col)
    label = rule.tolerance.label + (f" in [{rule.window[0]:g}, {rule.window[1]:g}] s" if rule.window else "")
    rows = slice(None, None, rule.every)
    nt, nv = now_t[rows], now_v[rows]
    if len(nt) != len(base_t) or (len(nt) and float(np.max(np.abs(nt - base_t))) > TIME_TOLERANCE):
        return Check(case.name, "signal", col, f"{len(base_t)} rows", f"{len(nt)} rows", None, label, False,
                     note=f"{_ROWS_DIFFER} (every {rule.every}th, {nt[0] if len(nt) else '-'} .. "
                          f"{nt[-1] if len(nt) else '-'} s); run --update if the change is meant")
    keep = np.ones(len(nt), dtype=bool)
    if rule.window is not None:
        keep = (nt >= rule.window[0]) & (nt <= rule.window[1])
    nt, nv, bv = nt[keep], nv[keep], base_v[keep]
    if not len(nt):
        return Check(case.name, "signal", col, "-", "-", None, label, True, note="no row in the window")
    d = nv - bv
    both_nan = np.isnan(nv) & np.isnan(bv)
    d = np.where(both_nan, 0.0, np.where(np.isnan(d), np.inf, d))
    excess = np.abs(d) - (rule.tolerance.abs + rule.tolerance.rel * np.abs(np.nan_to_num(bv)))
    worst = int(np.argmax(excess))
    return Check(case.name, "signal", col, float(bv[worst]), float(nv[worst]), float(d[worst]), label,
                 bool(excess[worst] <= 0.0), time=float(nt[worst]))


def _unmatched(case: RegressionCase, run: CaseRun) -> Optional[str]:
    """A ``compare`` pattern of the case that matches nothing the run has (a typo compares nothing), or a signal
    window outside the run (a window in ms, or past a shortened stop time, compares nothing either)."""
    # a tolerance or ignore pattern with a typo is as silent: it loosens or drops nothing
    for what, key, patterns in (("metrics", "compare", case.metrics_compare),
                                ("signals", "compare", case.signals_compare),
                                ("metrics", "ignore", case.metrics_ignore),
                                ("signals", "ignore", case.signals_ignore),
                                ("metrics", "tolerance", [p for p, _ in case.metric_tolerances]),
                                ("signals", "tolerance", [p for p, _ in case.signal_rules])):
        names = run.available.get(what, [])
        for pattern in patterns:
            if not name_matches_any(names, pattern):
                shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
                return (f"{what}.{key} pattern {pattern!r} matches nothing the run has "
                        f"({what}: {shown or 'none'})")
    t = run.signals.get("time")
    if case.signals_compare and t is not None and len(t):
        t0, t1 = float(t[0]), float(t[-1])
        windows = [("signals.window", case.signal_default.window)]
        windows += [(f"signals.tolerance {pattern!r} window", fields.get("window"))
                    for pattern, fields in case.signal_rules]
        for what, w in windows:
            if w is not None and (w[1] < t0 or w[0] > t1):
                return (f"{what} = [{w[0]:g}, {w[1]:g}] s holds no row of the run ({t0:g} .. {t1:g} s): it would "
                        "compare nothing; give a window inside the run")
        for col in run.signals:  # a window inside the run may still fall between the compared rows
            if col == "time":
                continue
            rule = case.signal_rule(col)
            compared = t[::rule.every]
            if (rule.every_given and len(compared) == 1 and len(t) > 1
                    and (rule.window is None or rule.window[0] <= t0 <= rule.window[1])):
                # an every written in the case that leaves the first row alone: the initial value, which the
                # dynamics do not reach (the default's on a run of 20 rows or fewer is documented)
                return (f"signal {col}: every {rule.every}th of the run's {len(t)} rows is its first row only "
                        f"(t = {t0:g} s, the initial value): it would compare none of the motion; give a smaller "
                        "every (signals.every, or the tolerance's every)")
            if rule.window is not None:
                if not np.any((compared >= rule.window[0]) & (compared <= rule.window[1])):
                    return (f"signal {col}: its window [{rule.window[0]:g}, {rule.window[1]:g}] s holds none of the "
                            f"rows compared (every {rule.every}th: t = {compared[0]:g}, "
                            f"{compared[1] if len(compared) > 1 else compared[0]:g}, ... s): it would compare "
                            "nothing; widen the window or compare more rows (a smaller every)")
    if not run.metrics and len(run.signals) <= 1:
        return ("the case compares no metric and no signal (metrics.compare and signals.compare select nothing, "
                "or ignore drops all): it could never fail; name what it checks")
    return None


def name_matches_any(names: Iterable[str], pattern: str) -> bool:
    """Whether ``pattern`` matches one of ``names``."""
    return any(name_matches(n, (pattern,)) for n in names)


def compare_case(case: RegressionCase, run: CaseRun, baseline: Optional[Baseline]) -> CaseReport:
    """Compare a case's run with its baseline: one :class:`Check` per metric and per signal."""
    report = CaseReport(case, wall_time_s=run.wall_time_s)
    if run.error is not None:
        report.error = f"the run failed: {run.error}"
        return report
    if baseline is not None:
        report.error = _unmatched(case, run)
        if report.error is not None:
            return report
    if baseline is None:
        if not case.scenario.is_file():  # --update would fail on it: say that first
            report.error = f"its scenario {case.scenario} does not exist (and there is no baseline yet)"
            return report
        report.error = f"no baseline {case.baseline_paths[0]}; {_update_hint(case)}"
        return report
    stored = {k: v for k, v in baseline.doc.get("metrics", {}).items() if case.compares_metric(k)}
    for key in dict.fromkeys(list(stored) + list(run.metrics)):
        tol = case.metric_tolerance(key)
        if key not in stored:
            report.checks.append(Check(case.name, "metric", key, "(absent)", run.metrics[key], None, tol.label, False,
                                       note="not in the baseline; run --update to add it"))
        elif key not in run.metrics:
            report.checks.append(Check(case.name, "metric", key, stored[key], "(absent)", None, tol.label, False,
                                       note="the run no longer reports it"))
        else:
            delta, ok = _compare_value(tol, stored[key], run.metrics[key])
            text = isinstance(stored[key], str) or isinstance(run.metrics[key], str)  # compared exactly
            report.checks.append(Check(case.name, "metric", key, stored[key], run.metrics[key], delta,
                                       "text: exact" if text else tol.label, ok))
    if case.signals_compare:
        if baseline.signals is None:
            report.checks.append(Check(case.name, "signal", "(all)", "(absent)", "-", None, "-", False,
                                       note=f"no signal file {case.baseline_paths[1]}; {_update_hint(case)}"))
            return report
        base = {c: v for c, v in baseline.signals.items() if case.compares_signal(c)}
        now_t = run.signals["time"]
        for col in dict.fromkeys(list(base) + [c for c in run.signals if c != "time"]):
            label = case.signal_rule(col).tolerance.label
            if col not in base:
                report.checks.append(Check(case.name, "signal", col, "(absent)", "recorded", None, label, False,
                                           note="not in the baseline; run --update to add it"))
            elif col not in run.signals:
                report.checks.append(Check(case.name, "signal", col, "recorded", "(absent)", None, label, False,
                                           note="the run no longer records it"))
            else:
                report.checks.append(_compare_signal(case, col, now_t, run.signals[col], *base[col]))
        report.checks = _one_check_per_row_change(report.checks)
    return report


def _one_check_per_row_change(checks: list[Check]) -> list[Check]:
    """The signals whose rows differ from the baseline's the same way (a changed step or stop time, a
    hand-edited time column) as one failed check naming them, not one per signal: one cause, one line."""
    def key(c: Check):
        return (c.baseline, c.now, c.note) if c.kind == "signal" and c.note.startswith(_ROWS_DIFFER) else None

    groups: dict = {}
    for c in checks:
        if key(c) is not None:
            groups.setdefault(key(c), []).append(c)
    out = []
    for c in checks:
        group = groups.pop(key(c), None) if key(c) is not None else [c]
        if group is None:  # merged into the first of its group
            continue
        if len(group) > 1:
            names = [x.quantity for x in group]
            shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
            c = replace(c, quantity=f"{len(names)} signals ({shown})",
                        tolerance=c.tolerance if all(x.tolerance == c.tolerance for x in group) else "-")
        out.append(c)
    return out


def _changes(case: RegressionCase, run: CaseRun, baseline: Optional[Baseline]) -> list[str]:
    """What an update changes, as lines (metric, old, new; signal, largest change and its time)."""
    if baseline is None:
        return [f"new baseline ({len(run.metrics)} metrics, {len(run.signals) - 1} signals)"]
    lines = []
    stored = baseline.doc.get("metrics", {})
    for key in dict.fromkeys(list(stored) + list(run.metrics)):
        old, new = stored.get(key, "(absent)"), run.metrics.get(key, "(absent)")
        if old != new:
            line = f"metric {key}: {_fmt(old)} -> {_fmt(new)}"
            if key in stored and key in run.metrics:
                delta, ok = _compare_value(case.metric_tolerance(key), old, new)
                if delta is not None:
                    line += f" (difference {delta:+.3g}, {'within' if ok else 'beyond'} tolerance)"
            lines.append(line)
    base = baseline.signals or {}
    for col in dict.fromkeys(list(base) + [c for c in run.signals if c != "time"]):
        if col not in run.signals:
            lines.append(f"signal {col}: removed")
        elif col not in base:
            lines.append(f"signal {col}: new")
        else:
            exact = replace(case.signal_rule(col), tolerance=Tolerance(0.0, 0.0, "exact"), window=None)
            check = _compare_signal(case, col, run.signals["time"], run.signals[col], *base[col], rule=exact)
            if check.delta is None:
                lines.append(f"signal {col}: rows changed ({check.baseline} -> {check.now})")
            elif check.delta != 0.0:
                lines.append(f"signal {col}: largest change {check.delta:+.3g} at t = {check.time:.6g} s "
                             f"({_fmt(check.baseline)} -> {_fmt(check.now)})")
    return lines


def select_cases(paths: Sequence[str] = (), baseline_dir: Optional[Path] = None) -> list[RegressionCase]:
    """The cases named on a command line: case files, folders searched for them, built-in names.

    No path: the built-in cases. A path that does not exist but is a built-in case's name
    (``chapter6_fkeq``) is that case.

    Raises
    ------
    CaseFileError
        For a path that is neither, or an invalid case file.
    """
    from .regress_case import _path_list

    builtins = {c.name: c for c in builtin_cases(baseline_dir)}
    if paths is None or (isinstance(paths, (list, tuple, str)) and not paths):
        return list(builtins.values())
    cases = []
    for p in _path_list("select_cases", paths):
        p = str(p)
        if not Path(p).exists() and p in builtins:
            cases.append(builtins[p])
        elif not Path(p).exists():
            raise CaseFileError(f"no case file or folder {p} (built-in cases: {', '.join(builtins)})")
        else:
            cases.extend(find_cases([p], baseline_dir))
    return unique_cases(cases)


class RegressInterrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM stopped :func:`regress`: ``reports`` holds the cases done (the one stopped last,
    with its ``error``); the cases after it were not run."""

    def __init__(self, message: str, reports: list, not_run: int) -> None:
        super().__init__(message)
        self.reports, self.not_run = reports, not_run


def regress(cases: Optional[Sequence[RegressionCase]] = None, update: bool = False, fmu_dir: Optional[Path] = None,
            log: Optional[Callable[[str], None]] = None,
            progress: Optional[Callable[[int, int, float], None]] = None, isolate=None,
            step_timeout: Optional[float] = None, on_hang: Optional[Callable] = None) -> list[CaseReport]:
    """Run cases and compare with (or, with ``update``, rewrite) their baselines.

    Parameters
    ----------
    cases : sequence of RegressionCase, optional
        Default the built-in cases (:func:`~orchestrator.regress_case.builtin_cases`).
    update : bool
        Store the new results as baselines; the reports list what changed. A case whose
        run failed keeps its baseline and reports the error.
    fmu_dir : Path, optional
        Build folder of our FMUs.
    log : callable, optional
        Called with a line per case as it starts.
    progress : callable, optional
        ``progress(k, n, t)`` after every row of a case's run; a ``KeyboardInterrupt`` it raises
        (the command line's stop request) stops the run between two steps.
    isolate, step_timeout : optional
        As ``airbearing simulate``'s (docs/isolation.md): an isolated FMU that crashes or hangs
        past ``step_timeout`` fails its case, and the other cases run.
    on_hang : callable, optional
        ``on_hang(case, error, reports)`` from the watchdog when an in-process FMU's step has run
        past ``step_timeout`` (it cannot be interrupted: the command line reports and ends there).

    Returns
    -------
    list of CaseReport

    Raises
    ------
    RegressInterrupted
        On a ``KeyboardInterrupt``: the reports so far, the stopped case's saying so.

    A case that cannot be run as written (an unreadable baseline or scenario, a system that
    cannot be built, a seed out of range) is reported with its ``error``, and the other cases
    are still run: one mistake does not hide the others' results.
    """
    reports = []
    cases = list(builtin_cases() if cases is None else cases)
    for i, case in enumerate(cases):
        if not isinstance(case, RegressionCase):
            raise TypeError(f"regress takes RegressionCase objects, not {type(case).__name__} ({case!r}): read case "
                            "files with orchestrator.regress.select_cases(paths)")
        if log is not None:
            log(f"running {case.name}" + (f": {case.description}" if case.description else ""))
        start = _time.perf_counter()
        try:
            hung = (None if on_hang is None else
                    lambda error, case=case, done=list(reports): on_hang(case, error, done))
            reports.append(_regress_case(case, update, fmu_dir, progress, isolate, step_timeout, hung))
        except KeyboardInterrupt as exc:
            text = str(exc) or "interrupted"
            reports.append(CaseReport(case, error=f"{text}: the run was stopped", wall_time_s=_time.perf_counter()
                                      - start))
            raise RegressInterrupted(text, reports, len(cases) - i - 1) from None
        except AirbearingError as exc:  # the case's own input; other exceptions are bugs and propagate
            text = str(exc)
            prefix = f"case {case.name}: "  # the report's lines name the case already
            reports.append(CaseReport(case, error=text[len(prefix):] if text.startswith(prefix) else text))
    return reports


def _regress_case(case: RegressionCase, update: bool, fmu_dir: Optional[Path], progress=None, isolate=None,
                  step_timeout=None, on_hang=None) -> CaseReport:
    if update:  # two updates of one baseline at once: the last writer won, and both said they wrote it
        with _baseline_lock(case):
            return _regress_case_unlocked(case, update, fmu_dir, progress, isolate, step_timeout, on_hang)
    return _regress_case_unlocked(case, update, fmu_dir, progress, isolate, step_timeout, on_hang)


@contextlib.contextmanager
def _baseline_lock(case: RegressionCase):
    """Hold a lock on the case's baseline while it is run and written (the operating system's, released however
    the holder ends; the lock file is in the temporary folder, keyed by the baseline's path, and removed after:
    nothing in the lab's repository): a second ``--update`` of the same baseline is refused naming the first."""
    from .locks import LockHeld, exclusive

    target = str(case.baseline_paths[0].resolve())
    name = f"airbearing-baseline-{hashlib.sha256(target.encode()).hexdigest()[:24]}.lock"
    try:
        with exclusive(Path(tempfile.gettempdir()) / name, remove=True):
            yield
    except LockHeld as exc:
        raise RegressionError(f"its baseline {case.baseline_paths[0]} is being written by another regress --update "
                              f"({exc.holder}); wait for it, then update again") from None


def _regress_case_unlocked(case: RegressionCase, update: bool, fmu_dir: Optional[Path], progress=None,
                           isolate=None, step_timeout=None, on_hang=None) -> CaseReport:
    try:
        baseline = read_baseline(case)
    except RegressionError:
        if not update:
            raise
        baseline = None  # --update makes it again: a damaged baseline is what it is for
    if baseline is None and not update:  # nothing to compare with: do not run
        return compare_case(case, CaseRun({}, {}, {}), None)
    run = run_case(case, fmu_dir, progress, isolate, step_timeout, on_hang)
    report = compare_case(case, run, baseline)
    if update and run.error is None:
        problem = _unmatched(case, run)
        if problem is None:
            report.changed = _changes(case, run, baseline)
            write_baseline(case, run)
        report.checks, report.error = [], problem
    return report


# -- reports -----------------------------------------------------------------------------------

def _fmt(v) -> str:
    if v is None:
        return "None"
    if isinstance(v, float):
        return f"{v:.10g}"
    return str(v)


def failure_lines(report: CaseReport) -> list[str]:
    """Each failing check of a case once, as one line (or the error that kept it from comparing)."""
    if report.error is not None:
        return [f"{report.case.name}: {report.error}"]
    return [c.message for c in report.failures]


def format_table(reports: Iterable[CaseReport], failures_only: bool = False) -> str:
    """The comparison as a text table: case, quantity, time, baseline, now, difference, tolerance, result."""
    header = ("case", "quantity", "t [s]", "baseline", "now", "difference", "tolerance", "result")
    rows = []
    for rep in reports:
        if rep.error is not None:
            rows.append((rep.case.name, "(run)", "-", "-", "-", "-", "-", f"FAIL: {rep.error}"))
        for c in rep.checks:
            if failures_only and c.passed:
                continue
            rows.append((c.case, f"{c.kind} {c.quantity}", "-" if c.time is None else f"{c.time:.6g}",
                         _fmt(c.baseline), _fmt(c.now), "-" if c.delta is None else f"{c.delta:+.2e}",
                         c.tolerance, "pass" if c.passed else "FAIL"))
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    widths[-1] = len(header[-1])
    line = lambda r: "  ".join(str(x).ljust(w) for x, w in zip(r, widths)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(tuple("-" * w for w in widths))] + [line(r) for r in rows])


def _dotted_folder(path: Path) -> str:
    """A case file's folder as a dotted name (relative to the working folder when inside it), as pytest
    names a test's module: ``tests.systests``."""
    folder = Path(path).resolve().parent
    try:
        folder = folder.relative_to(Path.cwd())
    except ValueError:
        pass
    return ".".join(part for part in folder.parts if part not in ("/", "")) or "."


def junit_file_error(path, message: str, suite: str = "airbearing.regress") -> str:
    """A JUnit XML report of one ``error``: a case file that could not be read, so that no case ran (an earlier
    run's report left in place would show its results as this run's)."""
    clean = _xml_text
    root = ET.Element("testsuites", {"name": suite, "tests": "1", "failures": "0", "errors": "1", "time": "0.000"})
    ts = ET.SubElement(root, "testsuite", {"name": suite, "tests": "1", "failures": "0", "errors": "1",
                                           "skipped": "0", "time": "0.000"})
    tc = ET.SubElement(ts, "testcase", {"classname": suite, "name": clean(Path(str(path)).name), "time": "0.000",
                                        "file": clean(str(path))})
    el = ET.SubElement(tc, "error", {"message": clean(message), "type": "CaseFileError"})
    el.text = clean(message + "\nno case was run")
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _xml_text(text: str) -> str:
    """``text`` with the characters XML 1.0 does not allow (controls but tab and newline, lone surrogates,
    U+FFFE/U+FFFF) written as ``\\xNN`` / ``\\uNNNN``, so that a CI server can read the report."""
    return "".join(c if c in "\t\n\r" or ("\x20" <= c <= "\ud7ff") or ("\ue000" <= c <= "\ufffd")
                   or c >= "\U00010000" else (f"\\x{ord(c):02x}" if ord(c) < 256 else f"\\u{ord(c):04x}")
                   for c in text)


def junit_xml(reports: Sequence[CaseReport], suite: str = "airbearing.regress") -> str:
    """A JUnit XML report: one ``testcase`` per case, failing checks in its ``failure``.

    A case that could not compare (failed run, missing baseline) is an ``error``. The
    ``failure`` message is the first failing check; its text holds every one, a line each.
    """
    failures = sum(1 for r in reports if r.error is None and not r.passed)
    errors = sum(1 for r in reports if r.error is not None)
    total = sum(r.wall_time_s for r in reports)
    clean = _xml_text  # a foreign FMU's String or a file's name may hold characters XML 1.0 has no place for
    root = ET.Element("testsuites", {"name": suite, "tests": str(len(reports)), "failures": str(failures),
                                     "errors": str(errors), "time": f"{total:.3f}"})
    ts = ET.SubElement(root, "testsuite", {"name": suite, "tests": str(len(reports)), "failures": str(failures),
                                           "errors": str(errors), "skipped": "0", "time": f"{total:.3f}"})
    names = [r.case.name for r in reports]
    for rep in reports:
        classname = suite
        if names.count(rep.case.name) > 1 and rep.case.path is not None:  # CI servers key on classname + name
            classname = f"{suite}.{_dotted_folder(rep.case.path)}"
        attrs = {"classname": clean(classname), "name": clean(rep.case.name), "time": f"{rep.wall_time_s:.3f}"}
        if rep.case.path is not None:
            attrs["file"] = clean(str(rep.case.path))
        tc = ET.SubElement(ts, "testcase", attrs)
        lines = [clean(line) for line in failure_lines(rep)]
        if rep.error is not None:
            el = ET.SubElement(tc, "error", {"message": lines[0], "type": "RegressionError"})
            el.text = "\n".join(lines)
        elif lines:
            el = ET.SubElement(tc, "failure", {"message": lines[0], "type": "RegressionFailure"})
            el.text = "\n".join(lines)
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
