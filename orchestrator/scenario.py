"""Scenario files (TOML): the experiment run on a system of FMUs.

A scenario names the system (an ``.ssp`` file, or ``"reference"`` for the reference
loop made from our own FMUs), the stop time, communication step, algorithm and
execution order, the seed and which parameters receive it, parameter overrides by
``component.variable``, component replacements and the outputs to record::

    name = "chapter6-FKEq"
    system = "reference"
    stop_time = 60.0
    step = 0.05
    algorithm = "gauss-seidel"
    order = ["estimator", "controller", "plant"]
    seed = 1
    seed_parameters = ["plant.seed"]
    outputs = ["plant.*", "estimator.*", "controller.*"]

    [parameters]
    "plant.phi0" = "-50 deg"
    "estimator.variant" = "FKEq"

    [replace]
    # plant = "other_lab_plant.fmu"

Values are SI numbers, or strings with a unit for people: ``"1 deg"``, ``"-3 deg/s"``
become rad and rad/s; any other string is passed as it is (String parameters).
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

from fmus.errors import AirbearingError, is_number, is_path

__all__ = ["Scenario", "ScenarioError", "load_scenario", "parse_quantity", "QUANTITY_UNITS", "default_scenario_path", "KEYS",
           "keys_table", "read_toml"]

_SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

_UNIT_FACTORS = {
    "deg": math.pi / 180.0,
    "deg/s": math.pi / 180.0,
    "rad": 1.0,
    "rad/s": 1.0,
    "s": 1.0,
}
#: the units a scenario value may carry (``"-50 deg"``), converted to SI by :func:`parse_quantity`
QUANTITY_UNITS = tuple(_UNIT_FACTORS)
_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(deg/s|deg|rad/s|rad|s)\s*$")


class ScenarioError(AirbearingError, ValueError):
    """A scenario file that cannot be read or holds an invalid entry."""


_SI_UNITS = {"deg": "rad", "deg/s": "rad/s", "rad": "rad", "rad/s": "rad/s", "s": "s"}


class Quantity(float):
    """A value given with a unit (``"1 deg"``), in SI, that remembers the SI unit and the text it was
    written as: a parameter whose FMU variable declares another unit refuses it
    (:func:`orchestrator.system._check_value`), instead of taking ``"0.5 s"`` as 0.5 rad."""

    def __new__(cls, value: float, unit: str, text: str) -> "Quantity":
        q = super().__new__(cls, value)
        q.unit, q.text = unit, text
        return q

    def __reduce__(self):
        return Quantity, (float(self), self.unit, self.text)


def parse_quantity(value: Any) -> Any:
    """Number with an optional unit (``"1 deg"``, ``"0.5deg"``, ``"-3 deg/s"``) in SI, as a :class:`Quantity`
    (a float); other values unchanged."""
    if isinstance(value, str):
        m = _QUANTITY.match(value)
        if m:
            return Quantity(float(m.group(1)) * _UNIT_FACTORS[m.group(2)], _SI_UNITS[m.group(2)], value.strip())
    return value


@dataclass(frozen=True)
class Scenario:
    """One experiment: a system, its timing, seed, overrides and outputs.

    Attributes
    ----------
    name : str
    system : str
        ``"reference"`` or a path to an ``.ssp`` file (relative paths: to the scenario file).
    stop_time, step, start_time : float
        In s; the communication grid is ``start_time + k * step``.
    algorithm : str
        ``"gauss-seidel"`` or ``"jacobi"``.
    order : list of str, optional
        Gauss-Seidel execution order; derived from the connections when None.
    seed : int, optional
        Given to every parameter named in ``seed_parameters``.
    parameters : dict
        ``"component.variable"`` -> value (SI).
    replace : dict
        Component name -> path of the FMU that takes its place.
    outputs : list of str
        ``"component.variable"`` or ``"component.*"``.
    convert : list of str
        Connected inputs (``"plant.u_x"``) whose connection converts its source's type (an
        Integer or Boolean output into a Real input: :class:`~orchestrator.system.System`
        ``connect(..., convert=True)``).
    mapping : dict
        Component name -> path of a TOML name-mapping file for a replacement whose
        variable names differ from the interface.
    estimator_initial : str
        Where the estimator's initial attitude comes from: ``"given"`` (its own
        ``phi0 theta0 psi0``), ``"plant"`` (the plant's initial attitude, as the document's
        estimator was started from the AHRS), or ``"auto"`` (given if any of them is set
        in ``parameters``, else the plant's).
    steady_after : float
        Start of the steady-state window of the metrics in s (docs/metrics.md).

    Every key, with its type, unit, default and an example: :data:`KEYS` (docs/scenarios.md).
    """

    name: str = "scenario"
    description: str = ""
    system: str = "reference"
    start_time: float = 0.0
    stop_time: float = 60.0
    step: float = 0.05
    algorithm: str = "gauss-seidel"
    order: Optional[list[str]] = None
    seed: Optional[int] = None
    seed_parameters: list[str] = field(default_factory=list)
    parameters: dict[str, Any] = field(default_factory=dict)
    replace: dict[str, str] = field(default_factory=dict)
    mapping: dict[str, str] = field(default_factory=dict)
    outputs: list[str] = field(default_factory=lambda: ["*"])
    convert: list[str] = field(default_factory=list)
    estimator_initial: str = "auto"
    steady_after: float = 35.0
    record_every: int = 1
    max_rows: int = 5_000_000
    base_dir: Path = field(default_factory=Path.cwd)
    #: overrides given on the command line (``--set``), applied after ``parameters``
    cli_parameters: dict[str, Any] = field(default_factory=dict)

    def with_overrides(self, **changes: Any) -> "Scenario":
        """A copy with the given fields replaced (None values are ignored)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def resolve(self, path: str) -> Path:
        """A path of the scenario, relative to the scenario file's folder."""
        p = Path(path).expanduser()
        return p if p.is_absolute() else (self.base_dir / p)

    def validate(self) -> None:
        """Raise :class:`ScenarioError` for an entry of the wrong type or out of range."""
        self._check_types()
        if not (math.isfinite(self.step) and self.step > 0):
            raise ScenarioError(f"step = {self.step!r} must be a finite number > 0 (s)")
        if not (math.isfinite(self.stop_time) and self.stop_time > self.start_time):
            raise ScenarioError(f"stop_time = {self.stop_time!r} must be finite and after start_time = {self.start_time}")
        if self.algorithm not in ("gauss-seidel", "jacobi"):
            raise ScenarioError(f"algorithm = {self.algorithm!r} must be 'gauss-seidel' or 'jacobi'")
        if self.estimator_initial not in ESTIMATOR_INITIAL:
            raise ScenarioError(f"estimator_initial = {self.estimator_initial!r} must be one of "
                                + ", ".join(ESTIMATOR_INITIAL))
        if not (math.isfinite(self.steady_after) and self.steady_after >= self.start_time):
            raise ScenarioError(f"steady_after = {self.steady_after!r} must be a finite number of seconds, "
                                f"not before start_time = {self.start_time}")
        if (not self.name.strip() or self.name in (".", "..") or any(c in self.name for c in "/\\")
                or not self.name.isprintable()):
            raise ScenarioError(f"name = {self.name!r} must be a plain name, without '/' or '\\' (it names "
                                "the output folder out/<name>)")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int)
                                      or not 0 <= self.seed <= 2**31 - 1):
            raise ScenarioError(f"seed = {self.seed!r} must be a whole number from 0 to {2**31 - 1} "
                                "(an FMI Integer)")
        for key in list(self.parameters) + list(self.seed_parameters):
            if "." not in key:
                raise ScenarioError(f"parameter {key!r} must be written 'component.variable'")
        for key in self.convert:
            if "." not in key:
                raise ScenarioError(f"convert: {key!r} must be an input written 'component.variable'")

    def _check_types(self) -> None:
        """A Scenario made in Python with an entry of the wrong type (a file's are checked as it is read): a
        string for a list was read letter by letter, a list for a table failed with an AttributeError."""
        def refuse(name: str, what: str) -> None:
            raise ScenarioError(f"scenario {name} = {getattr(self, name)!r} must be {what}")
        for name in ("start_time", "stop_time", "step", "steady_after"):
            if not is_number(getattr(self, name)):
                refuse(name, "a number of seconds")
        for name in ("name", "description", "system", "algorithm", "estimator_initial"):
            if not isinstance(getattr(self, name), str):
                refuse(name, "a string" + (" ('reference', or an .ssp file's path as a str)" if name == "system" else ""))
        for name in ("order", "seed_parameters", "outputs", "convert"):
            value = getattr(self, name)
            if not (value is None and name == "order") and (
                    not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value)):
                refuse(name, "a list of strings" + (" (or None)" if name == "order" else ""))
        for name in ("parameters", "replace", "mapping", "cli_parameters"):
            value = getattr(self, name)
            if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
                refuse(name, "a dict keyed by strings")


ESTIMATOR_INITIAL = ("auto", "given", "plant")


@dataclass(frozen=True)
class Key:
    """One key of a scenario file: its type, unit, default, meaning and an example (docs/scenarios.md)."""

    name: str
    type: str  # "string", "number", "integer", "list of strings", "table"
    unit: str
    default: str
    description: str
    example: str


#: every key a scenario file may hold, in the order docs/scenarios.md lists them
KEYS: tuple[Key, ...] = (
    Key("name", "string", "", '"scenario"', ("name of the run: output folder out/<name>, plot titles, summary; a plain name "
                                             "(no / or \\)"), '"my-run"'),
    Key("description", "string", "", '""', "one line saying what the run is", '"slew of 10 deg about z"'),
    Key("system", "string", "", '"reference"', '"reference" (our loop, from our three FMUs) or the path of an '
        ".ssp file (relative to the scenario file)", '"lab_loop.ssp"'),
    Key("start_time", "number", "s", "0.0", "time of the first row", "0.0"),
    Key("stop_time", "number", "s", "60.0", "time of the last row (a whole number of steps after start_time)",
        "120.0"),
    Key("step", "number", "s", "0.05", "communication step (20 Hz)", "0.05"),
    Key("algorithm", "string", "", '"gauss-seidel"', '"gauss-seidel" or "jacobi" (docs/timing.md)', '"jacobi"'),
    Key("order", "list of strings", "", "derived", "Gauss-Seidel execution order of the components",
        '["estimator", "controller", "plant"]'),
    Key("seed", "integer", "", "none", "the run's seed, 0 .. 2147483647: plant.seed gets it as given, every other "
        "seed parameter one derived from it (orchestrator/seeds.py)", "1"),
    Key("seed_parameters", "list of strings", "", "[]", "seed parameters besides every Integer parameter called "
        "seed, which always receive one", '["plant.seed"]'),
    Key("outputs", "list of strings", "", '["*"]', 'recorded outputs: "component.variable", "component.*" or "*"',
        '["plant.*", "controller.u_x"]'),
    Key("convert", "list of strings", "", "[]", "connected inputs whose connection converts its source's type (a "
        "controller's Integer or Boolean valve commands into the plant's Real inputs; docs/scenarios.md)",
        '["plant.u_x", "plant.u_y", "plant.u_z"]'),
    Key("estimator_initial", "string", "", '"auto"', 'the estimator\'s initial attitude: "given" (its phi0 theta0 '
        'psi0), "plant" (the plant\'s phi0 theta0 psi0) or "auto" (given if set in [parameters], else the plant\'s)',
        '"plant"'),
    Key("steady_after", "number", "s", "35.0", "start of the steady-state window of the metrics (docs/metrics.md)",
        "20.0"),
    Key("record_every", "integer", "", "1", "record every N-th row (and the last): long runs in less memory and "
        "disk", "20"),
    Key("max_rows", "integer", "", "5000000", "the most rows a run may record; a run asking for more is refused "
        "before it starts", "20000000"),
    Key("parameters", "table", "SI", "{}", '"component.variable" = value (or per component: [parameters.plant] '
        'J_zz = 2.17): numbers in SI or strings with a unit ("1 deg", "-3 deg/s", "0.5 s"); other strings go to '
        'String parameters', '"plant.J_zz" = 2.17'),
    Key("replace", "table", "", "{}", "component = path of an FMU with the same interface that takes its place",
        'plant = "other_plant.fmu"'),
    Key("mapping", "table", "", "{}", "component = path of a name-mapping TOML for a replacement whose variable "
        "names differ", 'plant = "names.toml"'),
)
_KNOWN = {k.name for k in KEYS}
_NUMBER_KEYS = {k.name for k in KEYS if k.type == "number"}
_STRING_KEYS = {k.name for k in KEYS if k.type == "string"}
_LIST_KEYS = {k.name for k in KEYS if k.type == "list of strings"}
_TABLE_KEYS = {k.name for k in KEYS if k.type == "table"}


def keys_table() -> str:
    """The Markdown table of :data:`KEYS` (docs/scenarios.md holds it; a test keeps them equal)."""
    rows = ["| key | type | unit | default | meaning | example |", "|---|---|---|---|---|---|"]
    for k in KEYS:
        rows.append(f"| `{k.name}` | {k.type} | {k.unit} | `{k.default}` | {k.description} | `{k.example}` |")
    return "\n".join(rows)


def _check_types(data: dict, path: Path) -> dict:
    """The file's values converted to the scenario's types; :class:`ScenarioError` naming the key otherwise."""
    where = f"scenario file {path}"
    out = {}
    for key, value in data.items():
        if key in _NUMBER_KEYS:
            number = parse_quantity(value) if isinstance(value, str) else value
            if isinstance(number, bool) or not isinstance(number, (int, float)):
                raise ScenarioError(f"{where}: {key} = {value!r} must be a number of seconds (e.g. 60 or \"60 s\")")
            if isinstance(number, Quantity) and number.unit != "s":  # "0.1 rad" was taken as 0.1 s
                raise ScenarioError(f"{where}: {key} = {value!r} is in {number.unit}, not a time: give seconds "
                                    "(e.g. 60 or \"60 s\")")
            number = float(number)
            if not math.isfinite(number):
                raise ScenarioError(f"{where}: {key} = {value!r} must be finite")
            out[key] = number
        elif key == "seed":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ScenarioError(f"{where}: seed = {value!r} must be a whole number from 0 to {2**31 - 1}")
            out[key] = value
        elif key in ("record_every", "max_rows"):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ScenarioError(f"{where}: {key} = {value!r} must be a whole number >= 1")
            out[key] = value
        elif key in _STRING_KEYS:
            if not isinstance(value, str):
                raise ScenarioError(f"{where}: {key} = {value!r} must be a string")
            out[key] = value
        elif key in _LIST_KEYS:
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ScenarioError(f"{where}: {key} = {value!r} must be a list of strings")
            out[key] = list(value)
        elif key in _TABLE_KEYS:
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: {key} must be a table ([{key}] or {key} = {{ ... }}), "
                                    f"not {type(value).__name__}")
            if key == "parameters":  # [parameters.plant] J_xx = 1, or plant.J_xx = 1: "plant.J_xx"
                flat: dict = {}
                for name, item in value.items():
                    for sub, v in (item.items() if isinstance(item, dict) else [(None, item)]):
                        full = f"{name}.{sub}" if isinstance(item, dict) else name
                        if full in flat and flat[full] != v:
                            raise ScenarioError(f"{where}: parameters set {full} twice, to {flat[full]!r} and "
                                                f"{v!r} (as \"{full}\" and in [parameters.{full.split('.')[0]}]); "
                                                "keep one")
                        flat[full] = v
                value = flat
            for name, item in value.items():
                if isinstance(item, (dict, list)):
                    raise ScenarioError(f"{where}: {key}.{name} = {item!r} must be a number or a string")
                if key != "parameters" and not isinstance(item, str):
                    raise ScenarioError(f"{where}: {key}.{name} = {item!r} must be a path (a string)")
            out[key] = ({k: parse_quantity(v) for k, v in value.items()} if key == "parameters" else dict(value))
    return out


def read_toml(path: Path, what: str) -> dict:
    """A TOML file as a dict; :class:`ScenarioError` naming ``what`` and the path if missing or invalid."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise ScenarioError(f"{what} {path} is a folder, not a file") from None
    except UnicodeDecodeError:
        zipped = path.read_bytes()[:4] == b"PK\x03\x04"
        if zipped and path.suffix.lower() == ".fmu":
            raise ScenarioError(f"{what} {path} is an FMU, not a {what}: to run it in the system, name it with "
                                "--replace COMPONENT=FMU (or a scenario's [replace] table)") from None
        kind = ("a zip archive (an SSP or FMU needs its own suffix, .ssp or .fmu)" if zipped else
                "not UTF-8 text")
        raise ScenarioError(f"{what} {path} is {kind}: a scenario is a TOML text file") from None
    except OSError as exc:
        raise ScenarioError(f"{what} {path} cannot be read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{what} {path} is not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{what} {path} is nested too deeply to read") from None


def load_scenario(path: Path | str) -> Scenario:
    """Read a scenario TOML file.

    Raises
    ------
    ScenarioError
        For a missing file, bad TOML, an unknown key or an invalid value.
    """
    import difflib

    if not is_path(path):
        raise ScenarioError(f"load_scenario needs a scenario file's path (str or Path), not {type(path).__name__}")
    path = Path(path)
    data = read_toml(path, "scenario file")
    unknown = sorted(set(data) - _KNOWN)
    if unknown:
        hints = [f"{u} (did you mean {close[0]}?)" if (close := difflib.get_close_matches(u, _KNOWN, n=1)) else u
                 for u in unknown]
        raise ScenarioError(f"scenario file {path}: unknown key(s) {', '.join(hints)}; the keys are listed in "
                            "docs/scenarios.md")
    data = _check_types(data, path)
    scenario = Scenario(base_dir=path.resolve().parent, **data)
    scenario.validate()
    return scenario


def default_scenario_path(variant: str = "FKEq") -> Path:
    """The shipped chapter-6 scenario file for ``FKEq`` or ``FKEqb``."""
    return _SCENARIO_DIR / f"chapter6_{variant.lower()}.toml"
