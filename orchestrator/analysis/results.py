"""Reading a results folder for loop analysis: ``results.csv`` and an optional ``summary.json``.

``results.csv`` holds a ``time`` column first, then ``component.variable`` columns in SI
units (INTERFACE.md). The analysis needs the plant's true angles and rates and the
controller's commands; a folder that lacks them raises :class:`MissingColumnsError` naming
the columns and the component that produces them.

Loop parameters not given explicitly are looked up in ``summary.json`` (next to
``results.csv``) under any of these shapes, the first one found wins::

    {"parameters": {"controller.k_p": 0.14, ...}}
    {"controller.k_p": 0.14, ...}
    {"parameters": {"controller": {"k_p": 0.14}}}   or   {"controller": {"k_p": 0.14}}

and finally from the chapter-6 defaults (SPEC.md section 6).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from fmus.controller.law import DEFAULT_K_D, DEFAULT_K_DB, DEFAULT_K_P, DEFAULT_T_Q, automatic_rate_limit
from fmus import testbed
from fmus.plant.dynamics import inertia_matrix
from fmus.errors import AirbearingError

__all__ = [
    "AnalysisInputError",
    "MissingColumnsError",
    "ResultsNotFoundError",
    "LoopParameters",
    "read_results_csv",
    "read_summary",
    "loop_parameters_from_summary",
    "require_columns",
    "AXES",
    "ANGLES",
]

AXES = ("x", "y", "z")
ANGLES = ("phi", "theta", "psi")

#: what produces each group of columns, for the error message
_PRODUCERS = {
    "plant.": "the plant FMU (AirBearingPlant outputs phi theta psi w_x w_y w_z; record them with outputs = [\"plant.*\"])",
    "controller.": "the controller FMU (BangBangController outputs u_x u_y u_z; record them with outputs = [\"controller.*\"])",
    "estimator.": "the estimator FMU (AttitudeEKF outputs; record them with outputs = [\"estimator.*\"])",
}


class AnalysisInputError(AirbearingError, ValueError):
    """Root of the analysis' input errors (a results folder it cannot use)."""


class MissingColumnsError(AnalysisInputError):
    """``results.csv`` lacks columns the analysis needs.

    Attributes
    ----------
    missing : list of str
        The missing ``component.variable`` names.
    path : Path or None
        The file read.
    """

    def __init__(self, missing: Sequence[str], path: Optional[Path] = None, purpose: str = "") -> None:
        self.missing = list(missing)
        self.path = path
        producers = sorted({p for m in self.missing for k, p in _PRODUCERS.items() if m.startswith(k)})
        where = f" in {path}" if path is not None else ""
        why = f" (needed for {purpose})" if purpose else ""
        msg = f"missing columns{where}{why}: {', '.join(self.missing)}"
        if producers:
            msg += "; they are produced by " + "; ".join(producers)
        super().__init__(msg)


class ResultsNotFoundError(AirbearingError, FileNotFoundError):
    """The results folder or its ``results.csv`` does not exist."""


@dataclass(frozen=True)
class LoopParameters:
    """Parameters of the attitude loop the analysis needs (SI units).

    Attributes
    ----------
    k_p : float
        Position gain of the switching function (1).
    k_d : float
        Rate gain of the switching function (s).
    k_db : float
        Dead band half-width (rad).
    T_q : float
        Valve torque per axis (N m).
    J : tuple of tuple of float
        Inertia tensor (kg m^2), 3x3 symmetric.
    dt : float
        Communication (control) step (s).
    w_lim : float
        Rate limit (rad/s); 0 means ``sqrt(2 pi T_q / J_max)`` (2.24).
    """

    k_p: float = DEFAULT_K_P
    k_d: float = DEFAULT_K_D
    k_db: float = DEFAULT_K_DB
    T_q: float = DEFAULT_T_Q
    J: tuple = tuple(map(tuple, inertia_matrix(*testbed.INERTIA).tolist()))
    dt: float = 0.05
    w_lim: float = 0.0

    @property
    def inertia(self) -> np.ndarray:
        """Inertia tensor as a (3, 3) array (kg m^2)."""
        return np.array(self.J, dtype=float)

    @property
    def J_axes(self) -> tuple[float, float, float]:
        """Diagonal of the inertia tensor (kg m^2)."""
        d = np.diag(self.inertia)
        return float(d[0]), float(d[1]), float(d[2])

    @property
    def rate_limit(self) -> float:
        """Resolved rate limit ``w_lim`` (rad/s)."""
        if self.w_lim > 0.0:
            return self.w_lim
        j_max = float(np.max(np.linalg.eigvalsh(self.inertia)))
        return automatic_rate_limit(self.T_q, j_max)

    def with_overrides(self, *, k_p: Optional[float] = None, k_d: Optional[float] = None,
                       k_db: Optional[float] = None, T_q: Optional[float] = None,
                       J: Any = None) -> "LoopParameters":
        """Copy with the given values replaced (``None`` keeps the current one).

        ``J`` may be a scalar (same on every axis), 3 principal values or a 3x3 tensor.
        """
        changes: dict[str, Any] = {}
        for name, value in (("k_p", k_p), ("k_d", k_d), ("k_db", k_db), ("T_q", T_q)):
            if value is not None:
                changes[name] = float(value)
        if J is not None:
            changes["J"] = _as_tensor(J)
        return replace(self, **changes)

    def as_dict(self) -> dict:
        """JSON-ready record (SI units, and degrees where marked)."""
        return {
            "k_p": self.k_p, "k_d": self.k_d, "k_db_rad": self.k_db, "k_db_deg": math.degrees(self.k_db),
            "T_q_Nm": self.T_q, "J_kgm2": [list(r) for r in self.J], "dt_s": self.dt,
            "w_lim_rad_s": self.rate_limit, "w_lim_deg_s": math.degrees(self.rate_limit),
        }


def _as_tensor(J: Any) -> tuple:
    a = np.asarray(J, dtype=float)
    if a.ndim == 0:
        a = np.eye(3) * float(a)
    elif a.shape == (3,):
        a = np.diag(a)
    elif a.shape != (3, 3):
        raise AnalysisInputError(f"J must be a scalar, 3 principal values or a 3x3 tensor, got shape {a.shape}")
    if not np.allclose(a, a.T):
        raise AnalysisInputError("J must be symmetric")
    if np.any(np.linalg.eigvalsh(a) <= 0.0):
        raise AnalysisInputError("J must be positive definite")
    return tuple(tuple(float(v) for v in row) for row in a)


def read_results_csv(path: Path | str) -> dict[str, np.ndarray]:
    """Read ``results.csv`` (or ``results.parquet``) into ``{column: float array}``.

    Parameters
    ----------
    path : Path or str
        The CSV or Parquet file, or a results folder holding one.

    Returns
    -------
    dict of str to ndarray
        Every column as floats (non-numeric cells become NaN), ``"time"`` included.

    Raises
    ------
    ResultsNotFoundError
        If the file does not exist.
    AnalysisInputError
        If the file is empty or its first column is not ``time``.
    """
    from ..results import ResultsFileError, find_results, read_parquet

    path = Path(path)
    if path.is_dir():
        path = find_results(path) or path / "results.csv"
    if not path.is_file():
        raise ResultsNotFoundError(f"no results file {path} (a run writes results.csv into its results folder)")
    if path.suffix == ".parquet":
        try:
            columns = read_parquet(path)
        except ResultsFileError as exc:
            raise AnalysisInputError(str(exc)) from None
        if not columns or next(iter(columns)) != "time":
            raise AnalysisInputError(f"{path}: the first column must be 'time', got {list(columns)[:1]}")
        return {name: (v if v.dtype != object else np.full(len(v), np.nan)) for name, v in columns.items()}
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            reader = csv.reader(handle)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise AnalysisInputError(f"{path} is empty") from None
            rows = [row for row in reader if row]
    except UnicodeDecodeError:
        raise AnalysisInputError(f"{path} is not a results CSV (not UTF-8 text); give a results folder, its "
                                 "results.csv, or a scenario .toml") from None
    if not header or header[0] != "time":
        raise AnalysisInputError(f"{path}: the first column must be 'time', got {header[:1]}")
    if not rows:
        raise AnalysisInputError(f"{path} has its header but no rows (the run wrote none); run it again")
    data = np.full((len(rows), len(header)), np.nan)
    for i, row in enumerate(rows):
        for j, cell in enumerate(row[: len(header)]):
            try:
                data[i, j] = float(cell)
            except ValueError:  # a String output's column, or no value: NaN (require_columns checks those used)
                pass
    return {name: data[:, j] for j, name in enumerate(header)}


def require_columns(results: Mapping[str, np.ndarray], names: Sequence[str], *,
                    path: Optional[Path] = None, purpose: str = "") -> None:
    """Raise :class:`MissingColumnsError` naming every one of ``names`` absent from ``results``."""
    missing = [n for n in names if n not in results]
    if missing:
        raise MissingColumnsError(missing, path=path, purpose=purpose)
    empty = [n for n in names if not np.isfinite(np.asarray(results[n], dtype=float)).any()]
    if empty:
        raise AnalysisInputError(f"{path}: column{'s' if len(empty) > 1 else ''} {', '.join(empty)} "
                                 f"hold{'' if len(empty) > 1 else 's'} no finite number"
                                 + (f", which {purpose} cannot do without" if purpose else ""))


def read_summary(folder: Path | str) -> Optional[dict]:
    """``summary.json`` of a results folder as a dict, or None if there is none."""
    path = Path(folder) / "summary.json"
    if not path.is_file():
        return None
    try:
        with path.open(encoding="utf-8") as handle:
            data = json.load(handle)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise AnalysisInputError(f"{path} is not valid JSON ({exc}); delete it to analyse the results alone, "
                                 "or run the scenario again") from None
    if not isinstance(data, dict):
        raise AnalysisInputError(f"{path} is not a run's summary (a JSON {type(data).__name__}, not an object); "
                                 "delete it to analyse the results alone")
    return data


def _lookup(summary: Mapping[str, Any], component: str, name: str) -> Optional[float]:
    key = f"{component}.{name}"
    for holder in (summary.get("parameters"), summary):
        if not isinstance(holder, Mapping):
            continue
        if key in holder and isinstance(holder[key], (int, float)):
            return float(holder[key])
        sub = holder.get(component)
        if isinstance(sub, Mapping) and isinstance(sub.get(name), (int, float)):
            return float(sub[name])
    return None


def loop_parameters_from_summary(summary: Optional[Mapping[str, Any]],
                                 base: LoopParameters = LoopParameters()) -> LoopParameters:
    """Loop parameters read from a summary, the missing ones taken from ``base``.

    Looks for ``controller.k_p``, ``controller.k_d``, ``controller.k_db``, ``controller.w_lim``,
    ``plant.T_q``, ``plant.J_xx .. J_yz`` and a step (``step`` or ``dt``) in the shapes the
    module docstring lists.
    """
    if not summary:
        return base
    values: dict[str, Any] = {}
    for name in ("k_p", "k_d", "k_db", "w_lim"):
        v = _lookup(summary, "controller", name)
        if v is not None:
            values[name] = v
    t_q = _lookup(summary, "plant", "T_q")
    if t_q is None:
        t_q = _lookup(summary, "controller", "T_q")
    if t_q is not None:
        values["T_q"] = t_q
    J = np.array(base.J, dtype=float)
    found = False
    for (i, j), n in {(0, 0): "J_xx", (1, 1): "J_yy", (2, 2): "J_zz", (0, 1): "J_xy",
                      (0, 2): "J_xz", (1, 2): "J_yz"}.items():
        v = _lookup(summary, "plant", n)
        if v is not None:
            J[i, j] = J[j, i] = v
            found = True
    if found:
        values["J"] = _as_tensor(J)
    for key in ("step", "dt"):
        v = summary.get(key)
        if isinstance(v, (int, float)) and v > 0:
            values["dt"] = float(v)
            break
    return replace(base, **values)
