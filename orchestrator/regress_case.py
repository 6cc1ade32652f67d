"""Regression case files: a scenario to run, what to compare and how closely.

A case file is a TOML file, by convention ``regress_<name>.toml``; the smallest one holds a
single line::

    scenario = "my_scenario.toml"

which runs that scenario (a path relative to the case file) and compares every metric of
the run's summary and every recorded signal with the project's default tolerances
(:data:`METRIC_TOLERANCES`, :data:`SIGNAL_TOLERANCE`, every :data:`SIGNAL_EVERY`-th row).
Every field is described in ``docs/regression.md``; in short::

    scenario = "lab_loop.toml"          # a scenario TOML file or an .ssp file
    description = "one line for people"
    stop_time = 5.0                     # like `airbearing simulate --stop-time` (also step, seed)
    set = { "plant.J_xx" = 2.3, "plant.phi0" = "-10 deg" }   # like --set
    replace = { plant = "fmus/OtherPlant.fmu" }              # like --replace, relative to this file
    mapping = { plant = "other_plant_names.toml" }           # like --mapping

    [metrics]
    compare = ["*"]                     # name patterns (default all)
    ignore = ["estimation_error"]
    tolerance = { "settling_time_s" = { abs = 0.05 } }

    [signals]
    compare = ["plant.*", "controller.u_*"]
    every = 20                          # compare every 20th recorded row
    abs = 1e-8                          # default bound of every signal
    tolerance = { "estimator.*" = { abs = 1e-6, rel = 1e-9, every = 5, window = [1.0, 5.0] } }

A value passes when ``|now - baseline| <= abs + rel * |baseline|``. Patterns are names with
``*`` as the only wildcard (brackets are literal: ``final_error_deg[2]``); a pattern also
matches every name it is a prefix of up to a ``.`` or ``[`` (``estimation_error`` matches
``estimation_error.rms_all_deg[0]``). In ``tolerance`` tables the first matching pattern, in
the file's order, applies; a metric that none matches gets the default policy.

The case's name is its file name without ``regress_`` and ``.toml``; its baseline is
``<name>.json`` and ``<name>.csv.gz`` beside the case file (or in another folder given to
:func:`load_case`).

Default tolerances
------------------
The evidence behind each number is in the docstring of :mod:`orchestrator.regress`.

* counts (valve firings, samples): exact;
* times on the communication grid (settling, dead-band entry): 1e-6 s absolute;
* every other metric: 1e-6 relative plus a small absolute floor in its unit (1e-9 deg, s,
  ...; 1e-16 rad^2 for variances);
* signals: 1e-8 absolute in the signal's unit, every 20th recorded row, the whole run.

This module reads files only (no numpy, no FMUs): the pytest plugin imports it to collect
case files.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence

from fmus.errors import AirbearingError, is_path

__all__ = ["RegressionCase", "CaseFileError", "Tolerance", "SignalRule", "load_case", "find_cases",
           "builtin_cases", "builtin_case_dir", "case_name", "unique_cases", "name_matches", "METRIC_TOLERANCES",
           "SIGNAL_TOLERANCE", "SIGNAL_EVERY", "CASE_FILE_PATTERN", "BUILTIN_PREFIX"]

#: file name pattern of case files (``airbearing regress FOLDER`` and the pytest plugin)
CASE_FILE_PATTERN = "regress_*.toml"
#: a replacement FMU path ``builtin:NAME`` is built at run time (``builtin:c-plant``)
BUILTIN_PREFIX = "builtin:"
_BUILTIN_DIR = Path(__file__).resolve().parent / "regression"


class CaseFileError(AirbearingError, ValueError):
    """A case file that cannot be read or holds an invalid entry (the message names file and key)."""


@dataclass(frozen=True)
class Tolerance:
    """``|now - baseline| <= abs + rel * |baseline|``.

    Attributes
    ----------
    abs : float
        Absolute bound in the quantity's unit.
    rel : float
        Bound relative to ``|baseline|``.
    label : str
        How it is shown in reports (default from the numbers).
    """

    abs: float = 0.0
    rel: float = 0.0
    label: str = ""

    def __post_init__(self) -> None:
        for what in ("abs", "rel"):
            v = getattr(self, what)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise CaseFileError(f"tolerance {what} = {v!r} must be a finite number >= 0")
        if not self.label:
            parts = [f"{_short(v)} {what}" for v, what in ((self.rel, "rel"), (self.abs, "abs")) if v]
            object.__setattr__(self, "label", " + ".join(parts) if parts else "exact")

    def bound(self, baseline: float) -> float:
        """The largest allowed ``|now - baseline|``."""
        return self.abs + self.rel * abs(baseline)


def _short(x: float) -> str:
    """``1e-06`` -> ``1e-6``, ``0.05`` -> ``0.05``."""
    return f"{x:g}".replace("e-0", "e-").replace("e+0", "e+")


def _policy(label: str, abs_: float, rel: float, prefixes: tuple[str, ...] = (), contains: str = "") \
        -> tuple[tuple[str, ...], str, Tolerance]:
    return prefixes, contains, Tolerance(abs_, rel, label)


#: the default policy for metrics: (key prefixes, key substring, tolerance) in order, first match
METRIC_TOLERANCES: tuple[tuple[tuple[str, ...], str, Tolerance], ...] = (
    _policy("count: exact", 0.0, 0.0, prefixes=("valve_firings[", "residuals_after.samples", "rows")),
    _policy("grid time: 1e-6 s", 1e-6, 0.0,
            prefixes=("settling_time", "dead_band_entry_s", "steady_state_from_s", "end_time_s")),
    _policy("variance: 1e-6 rel + 1e-16", 1e-16, 1e-6, contains="rad2"),
    _policy("1e-6 rel + 1e-9", 1e-9, 1e-6),
)
#: default bound of every signal, in its unit (rad, rad/s, s; valve commands are -1, 0, +1)
SIGNAL_TOLERANCE = Tolerance(1e-8, 0.0, "1e-8 abs")
#: default decimation: every 20th recorded row (1 s at the 0.05 s step)
SIGNAL_EVERY = 20


def default_metric_tolerance(key: str) -> Tolerance:
    """The project's tolerance for a flattened metric name (:data:`METRIC_TOLERANCES`)."""
    for prefixes, contains, tol in METRIC_TOLERANCES:
        if (not prefixes or key.startswith(prefixes)) and contains in key:
            return tol
    raise AssertionError("the last policy entry matches every key")


def _pattern_regex(pattern: str) -> re.Pattern:
    body = ".*".join(re.escape(part) for part in pattern.split("*"))
    return re.compile(rf"{body}(?:[.\[].*)?\Z", re.DOTALL)


def name_matches(name: str, patterns: Sequence[str]) -> bool:
    """Whether ``name`` matches one of ``patterns`` (``*`` wildcard; a prefix up to ``.`` or ``[``)."""
    return any(_pattern_regex(p).match(name) for p in patterns)


@dataclass(frozen=True)
class SignalRule:
    """How one signal is compared.

    Attributes
    ----------
    tolerance : Tolerance
    every : int
        Compare every ``every``-th recorded row (row 0 first).
    window : tuple of float, optional
        Compare only rows with ``window[0] <= time <= window[1]`` (s).
    every_given : bool
        Whether ``every`` was written in the case (not the default); not compared.
    """

    tolerance: Tolerance = SIGNAL_TOLERANCE
    every: int = SIGNAL_EVERY
    window: Optional[tuple[float, float]] = None
    every_given: bool = field(default=False, compare=False)


@dataclass(frozen=True)
class RegressionCase:
    """One regression case: a scenario with overrides, the quantities compared and their tolerances.

    Attributes
    ----------
    name : str
        Name of the case and of its baseline files.
    path : Path or None
        The case file (None for a case made in code).
    scenario : Path
        Scenario TOML file or ``.ssp`` file.
    description : str
    overrides : dict
        ``stop_time``, ``step``, ``seed`` given by the case.
    parameters : dict
        ``"component.variable"`` -> value (SI), applied over the scenario's.
    replace, mapping : dict
        Component -> FMU path (absolute, or ``builtin:NAME``) / name-mapping file path.
    metrics_compare, metrics_ignore : tuple of str
        Patterns of the metrics compared (empty ``metrics_compare``: no metric).
    metric_tolerances : tuple of (str, Tolerance)
        Pattern -> tolerance, first match; default :data:`METRIC_TOLERANCES`.
    signals_compare, signals_ignore : tuple of str
        Patterns of the recorded signals compared (empty ``signals_compare``: no signal).
    signal_default : SignalRule
    signal_rules : tuple of (str, dict)
        Pattern -> the fields of :class:`SignalRule` it sets.
    baseline_dir : Path
        Where ``<name>.json`` and ``<name>.csv.gz`` are.
    """

    name: str
    path: Optional[Path]
    scenario: Path
    baseline_dir: Path
    description: str = ""
    overrides: dict[str, Any] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)
    replace: dict[str, str] = field(default_factory=dict)
    mapping: dict[str, str] = field(default_factory=dict)
    metrics_compare: tuple[str, ...] = ("*",)
    metrics_ignore: tuple[str, ...] = ()
    metric_tolerances: tuple[tuple[str, Tolerance], ...] = ()
    signals_compare: tuple[str, ...] = ("*",)
    signals_ignore: tuple[str, ...] = ()
    signal_default: SignalRule = SignalRule()
    signal_rules: tuple[tuple[str, dict], ...] = ()

    @property
    def baseline_paths(self) -> tuple[Path, Path]:
        """``(<name>.json, <name>.csv.gz)`` in :attr:`baseline_dir`."""
        return self.baseline_dir / f"{self.name}.json", self.baseline_dir / f"{self.name}.csv.gz"

    def with_baseline_dir(self, folder: Path) -> "RegressionCase":
        """The same case with its baseline in ``folder``."""
        from dataclasses import replace

        return replace(self, baseline_dir=Path(folder))

    def compares_metric(self, key: str) -> bool:
        """Whether the flattened metric ``key`` is compared (matches ``compare``, not ``ignore``)."""
        return name_matches(key, self.metrics_compare) and not name_matches(key, self.metrics_ignore)

    def compares_signal(self, column: str) -> bool:
        """Whether the recorded ``column`` is compared (``time`` is the grid, never a signal)."""
        return column != "time" and name_matches(column, self.signals_compare) \
            and not name_matches(column, self.signals_ignore)

    def metric_tolerance(self, key: str) -> Tolerance:
        """The case's tolerance for a flattened metric name, else the default policy."""
        for pattern, tol in self.metric_tolerances:
            if name_matches(key, (pattern,)):
                return tol
        return default_metric_tolerance(key)

    def signal_rule(self, column: str) -> SignalRule:
        """How ``column`` is compared: the first matching rule over the case's default."""
        for pattern, fields in self.signal_rules:
            if name_matches(column, (pattern,)):
                from dataclasses import replace

                return replace(self.signal_default, **fields)
        return self.signal_default


# -- reading -----------------------------------------------------------------------------------

_TOP = {"scenario", "description", "stop_time", "step", "seed", "set", "replace", "mapping", "metrics", "signals"}
_METRICS = {"compare", "ignore", "tolerance"}
_SIGNALS = {"compare", "ignore", "tolerance", "every", "window", "abs", "rel"}
_RULE = {"abs", "rel", "every", "window"}


def case_name(path: Path) -> str:
    """``regress_foo.toml`` -> ``foo``; other names: the file name without ``.toml``."""
    stem = Path(path).name.removesuffix(".toml")
    return stem.removeprefix("regress_") or stem


def _err(path: Path, message: str) -> CaseFileError:
    return CaseFileError(f"case file {path}: {message}")


def _unknown(path: Path, where: str, table: dict, known: set) -> None:
    unknown = set(table) - known
    if unknown:
        raise _err(path, f"unknown key(s) {', '.join(sorted(unknown))} in {where}; known: {', '.join(sorted(known))}")


def _patterns(path: Path, where: str, value: Any) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise _err(path, f"{where} must be a list of name patterns, e.g. [\"plant.*\"]")
    return tuple(value)


def _number(path: Path, where: str, value: Any, integer: bool = False) -> float:
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not math.isfinite(value) or value < 0 or (integer and value < 1):
        raise _err(path, f"{where} = {value!r} must be {'an integer >= 1' if integer else 'a finite number >= 0'}")
    return value


def _window(path: Path, where: str, value: Any) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) and
                                                                not isinstance(v, bool) for v in value)
            and value[0] <= value[1]):
        raise _err(path, f"{where} = {value!r} must be [start, stop] in s with start <= stop")
    return float(value[0]), float(value[1])


def _rule_fields(path: Path, where: str, table: dict) -> dict:
    """The SignalRule fields set by a table with abs, rel, every, window."""
    out: dict = {}
    if "abs" in table or "rel" in table:  # a tolerance given is the whole tolerance: the other part is 0
        out["tolerance"] = Tolerance(float(_number(path, f"{where}.abs", table.get("abs", 0.0))),
                                     float(_number(path, f"{where}.rel", table.get("rel", 0.0))))
    if "every" in table:
        out["every"] = int(_number(path, f"{where}.every", table["every"], integer=True))
        out["every_given"] = True
    if "window" in table:
        out["window"] = _window(path, f"{where}.window", table["window"])
    return out


def _table(path: Path, where: str, value: Any) -> dict:
    if not isinstance(value, dict):
        raise _err(path, f"{where} must be a table")
    return value


def _resolve(base: Path, p: str) -> str:
    if p.startswith(BUILTIN_PREFIX):
        return p
    q = Path(p).expanduser()
    return str(q if q.is_absolute() else (base / q).resolve())


def load_case(path: Path | str, baseline_dir: Optional[Path] = None) -> RegressionCase:
    """Read a case file.

    Parameters
    ----------
    path : Path or str
    baseline_dir : Path, optional
        Folder of the baseline files (default: the case file's folder).

    Raises
    ------
    CaseFileError
        For a missing file, bad TOML, an unknown key or an invalid value.
    """
    from .scenario import parse_quantity

    if not is_path(path):
        raise CaseFileError(f"load_case needs a case file's path (str or Path), not {type(path).__name__}")
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise CaseFileError(f"case file {path} is not UTF-8 text: save it as UTF-8") from None
    except FileNotFoundError:
        raise CaseFileError(f"case file {path} does not exist") from None
    except IsADirectoryError:
        raise CaseFileError(f"case file {path} is a folder") from None
    except tomllib.TOMLDecodeError as exc:
        raise _err(path, f"not valid TOML: {exc}") from None
    _unknown(path, "the file", data, _TOP)
    if not isinstance(data.get("scenario"), str) or not data["scenario"]:
        raise _err(path, "needs scenario = \"path/to/scenario.toml\" (or an .ssp file), relative to the case file")
    base = path.resolve().parent
    scenario = Path(_resolve(base, data["scenario"]))
    if scenario.suffix not in (".toml", ".ssp"):
        raise _err(path, f"scenario = {data['scenario']!r} must be a .toml scenario or an .ssp file")
    overrides: dict[str, Any] = {}
    for key in ("stop_time", "step"):
        if key in data:
            value = parse_quantity(data[key])
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise _err(path, f"{key} = {data[key]!r} must be a number of seconds")
            overrides[key] = float(value)
    if "seed" in data:
        if isinstance(data["seed"], bool) or not isinstance(data["seed"], int):
            raise _err(path, f"seed = {data['seed']!r} must be an integer")
        overrides["seed"] = data["seed"]
    parameters = {}
    for name, value in _table(path, "set", data.get("set", {})).items():
        if "." not in name:
            raise _err(path, f"set: parameter {name!r} must be written 'component.variable'")
        parameters[name] = parse_quantity(value)
    paths = {}
    for key in ("replace", "mapping"):
        table = _table(path, key, data.get(key, {}))
        if not all(isinstance(v, str) and v for v in table.values()):
            raise _err(path, f"{key} must map component names to file paths")
        paths[key] = {comp: _resolve(base, p) for comp, p in table.items()}

    metrics = _table(path, "[metrics]", data.get("metrics", {}))
    _unknown(path, "[metrics]", metrics, _METRICS)
    metric_tolerances = []
    for pattern, table in _table(path, "metrics.tolerance", metrics.get("tolerance", {})).items():
        table = _table(path, f"metrics.tolerance.{pattern!r}", table)
        _unknown(path, f"metrics.tolerance.{pattern!r}", table, {"abs", "rel"})
        if not table:
            raise _err(path, f"metrics.tolerance.{pattern!r} needs abs and/or rel")
        metric_tolerances.append((pattern, _rule_fields(path, f"metrics.tolerance.{pattern!r}", table)["tolerance"]))

    signals = _table(path, "[signals]", data.get("signals", {}))
    _unknown(path, "[signals]", signals, _SIGNALS)
    default = SignalRule(**_rule_fields(path, "signals", signals))
    rules = []
    for pattern, table in _table(path, "signals.tolerance", signals.get("tolerance", {})).items():
        table = _table(path, f"signals.tolerance.{pattern!r}", table)
        _unknown(path, f"signals.tolerance.{pattern!r}", table, _RULE)
        if not table:  # an empty rule would change nothing and hide the rules after it
            raise _err(path, f"signals.tolerance.{pattern!r} is empty: give abs, rel, every and/or window")
        rules.append((pattern, _rule_fields(path, f"signals.tolerance.{pattern!r}", table)))

    description = data.get("description", "")
    if not isinstance(description, str):
        raise _err(path, "description must be a string")
    return RegressionCase(
        name=case_name(path), path=path, scenario=scenario,
        baseline_dir=Path(baseline_dir) if baseline_dir is not None else path.parent,
        description=description, overrides=overrides, parameters=parameters,
        replace=paths["replace"], mapping=paths["mapping"],
        metrics_compare=_patterns(path, "metrics.compare", metrics.get("compare", ["*"])) if metrics.get(
            "compare", ["*"]) != [] else (),
        metrics_ignore=_patterns(path, "metrics.ignore", metrics["ignore"]) if metrics.get("ignore") else (),
        metric_tolerances=tuple(metric_tolerances),
        signals_compare=_patterns(path, "signals.compare", signals.get("compare", ["*"])) if signals.get(
            "compare", ["*"]) != [] else (),
        signals_ignore=_patterns(path, "signals.ignore", signals["ignore"]) if signals.get("ignore") else (),
        signal_default=default, signal_rules=tuple(rules),
    )


def find_cases(paths: Sequence[Path | str], baseline_dir: Optional[Path] = None,
               pattern: str = CASE_FILE_PATTERN) -> list[RegressionCase]:
    """The cases of case files and of folders searched (recursively, not in hidden folders) for ``pattern``.

    Raises
    ------
    CaseFileError
        For a path that does not exist, a folder without case files, an invalid case file,
        or two cases of the same name sharing one baseline folder.
    """
    paths = _path_list("find_cases", paths)
    cases = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            # hidden folders (.git, .venv, .tox) are not searched
            found = sorted(q for q in p.rglob(pattern)
                           if q.is_file() and not any(part.startswith(".") for part in q.relative_to(p).parts[:-1]))
            if not found:
                raise CaseFileError(f"folder {p} holds no case files ({pattern})")
            cases.extend(load_case(q, baseline_dir) for q in found)
        elif p.is_file():
            cases.append(load_case(p, baseline_dir))
        else:
            raise CaseFileError(f"no case file or folder {p}")
    return unique_cases(cases)


def _path_list(caller: str, paths: object) -> list:
    """``paths`` as a list of paths: one path is one (not the characters of one); anything but paths is
    refused naming the caller."""
    if is_path(paths):
        return [paths]
    if not isinstance(paths, (list, tuple)) or not all(is_path(p) for p in paths):
        raise CaseFileError(f"{caller} needs case files', folders' or built-in cases' names (a str, a Path or a list "
                            f"of them), not {paths!r}")
    return list(paths)


def unique_cases(cases: Sequence[RegressionCase]) -> list[RegressionCase]:
    """``cases`` without repeats of a case file.

    Raises
    ------
    CaseFileError
        For two case files that would share one baseline (same name, same baseline folder).
    """
    seen: dict[tuple[Path, str], Optional[Path]] = {}
    out = {}
    for case in cases:
        path = claim_baseline(seen, case)
        out[path or case.name] = case
    return list(out.values())


def claim_baseline(seen: dict, case: RegressionCase) -> Optional[Path]:
    """Record in ``seen`` that ``case``'s file writes its baseline; its resolved path.

    Raises
    ------
    CaseFileError
        If another case file of the same name already writes into the same baseline folder.
    """
    path = case.path.resolve() if case.path is not None else None
    key = (case.baseline_dir.resolve(), case.name)
    if key in seen and seen[key] != path:
        raise CaseFileError(f"case files {seen[key]} and {case.path} would share the baseline "
                            f"{case.baseline_paths[0]}; rename one")
    seen[key] = path
    return path


def builtin_case_dir() -> Path:
    """``orchestrator/regression``: the project's own case files and their baselines."""
    return _BUILTIN_DIR


def builtin_cases(baseline_dir: Optional[Path] = None) -> list[RegressionCase]:
    """The project's own cases (``orchestrator/regression/regress_*.toml``), in file-name order."""
    return find_cases([_BUILTIN_DIR], baseline_dir)
