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

__all__ = ["Scenario", "ScenarioError", "load_scenario", "parse_quantity", "default_scenario_path"]

_SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

_UNIT_FACTORS = {
    "deg": math.pi / 180.0,
    "deg/s": math.pi / 180.0,
    "rad": 1.0,
    "rad/s": 1.0,
    "s": 1.0,
}
_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(deg/s|deg|rad/s|rad|s)\s*$")


class ScenarioError(ValueError):
    """A scenario file that cannot be read or holds an invalid entry."""


def parse_quantity(value: Any) -> Any:
    """Number with an optional unit (``"1 deg"``, ``"0.5deg"``, ``"-3 deg/s"``) in SI; other values unchanged."""
    if isinstance(value, str):
        m = _QUANTITY.match(value)
        if m:
            return float(m.group(1)) * _UNIT_FACTORS[m.group(2)]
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
    mapping : dict
        Component name -> path of a TOML name-mapping file for a replacement whose
        variable names differ from the interface.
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
    base_dir: Path = field(default_factory=Path.cwd)

    def with_overrides(self, **changes: Any) -> "Scenario":
        """A copy with the given fields replaced (None values are ignored)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def resolve(self, path: str) -> Path:
        """A path of the scenario, relative to the scenario file's folder."""
        p = Path(path).expanduser()
        return p if p.is_absolute() else (self.base_dir / p)

    def validate(self) -> None:
        """Raise :class:`ScenarioError` for an entry out of range."""
        if not (math.isfinite(self.step) and self.step > 0):
            raise ScenarioError(f"step = {self.step!r} must be a finite number > 0 (s)")
        if not (math.isfinite(self.stop_time) and self.stop_time > self.start_time):
            raise ScenarioError(f"stop_time = {self.stop_time!r} must be finite and after start_time = {self.start_time}")
        if self.algorithm not in ("gauss-seidel", "jacobi"):
            raise ScenarioError(f"algorithm = {self.algorithm!r} must be 'gauss-seidel' or 'jacobi'")
        for key in list(self.parameters) + list(self.seed_parameters):
            if "." not in key:
                raise ScenarioError(f"parameter {key!r} must be written 'component.variable'")


_KNOWN = {f.name for f in dataclasses.fields(Scenario)} - {"base_dir"}


def read_toml(path: Path, what: str) -> dict:
    """A TOML file as a dict; :class:`ScenarioError` naming ``what`` and the path if missing or invalid."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{what} {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{what} {path} is not valid TOML: {exc}") from None


def load_scenario(path: Path | str) -> Scenario:
    """Read a scenario TOML file.

    Raises
    ------
    ScenarioError
        For a missing file, bad TOML, an unknown key or an invalid value.
    """
    path = Path(path)
    data = read_toml(path, "scenario file")
    unknown = set(data) - _KNOWN
    if unknown:
        raise ScenarioError(f"scenario file {path}: unknown key(s) {', '.join(sorted(unknown))}; "
                            f"known: {', '.join(sorted(_KNOWN))}")
    data["parameters"] = {k: parse_quantity(v) for k, v in data.get("parameters", {}).items()}
    for key in ("stop_time", "step", "start_time"):
        if key in data:
            data[key] = float(parse_quantity(data[key]))
    scenario = Scenario(base_dir=path.resolve().parent, **data)
    scenario.validate()
    return scenario


def default_scenario_path(variant: str = "FKEq") -> Path:
    """The shipped chapter-6 scenario file for ``FKEq`` or ``FKEqb``."""
    return _SCENARIO_DIR / f"chapter6_{variant.lower()}.toml"
