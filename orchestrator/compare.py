"""Compare runs: the largest differences per signal, and overlays of chosen signals.

A run is a results folder of ours (``results.csv`` or ``results.parquet``), a results
CSV file (ours or one written by ``cosim-libcosim``: ``time`` first, ``component.variable``
headers) or a results Parquet file, all read the same way. Runs are compared on the first run's time grid: a signal of another run is
taken at the same time stamps (to 1e-9 s); where another run's grid differs, its values
are linearly interpolated and the table says so. Runs of different spans are compared over
their overlap (noted); runs whose ``summary.json`` says they are not of the same thing (a bench
replay beside a simulation, replays of two recordings: :func:`unrelated`) are compared too, with
a note that their signals share names, not meaning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from fmus.errors import AirbearingError, is_path

from .results import ResultsFileError, find_results, read_results

__all__ = ["Run", "load_run", "unrelated", "Difference", "compare_runs", "DEFAULT_GROUPS", "plot_overlays", "CompareError"]


class CompareError(AirbearingError, ValueError):
    """A run that cannot be read or compared."""


#: the signal groups drawn by default: name -> columns (those present are drawn)
DEFAULT_GROUPS = {
    "angles": ["plant.phi", "plant.theta", "plant.psi"],
    "rates": ["plant.w_x", "plant.w_y", "plant.w_z"],
    "commands": ["controller.u_x", "controller.u_y", "controller.u_z"],
}


@dataclass
class Run:
    """One run's columns, with its label (the folder or file name)."""

    label: str
    path: Path
    columns: dict
    origin: Optional[str] = None  # what the run was, from its summary.json (:func:`unrelated`)

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]


def load_run(path: Path | str, label: Optional[str] = None) -> Run:
    """A results folder (``results.csv`` or ``results.parquet`` inside) or a results CSV or Parquet file."""
    if not is_path(path):
        raise CompareError(f"load_run needs a results folder's or file's path (str or Path), not {type(path).__name__}")
    path = Path(path)
    csv = (find_results(path) or path / "results.csv") if path.is_dir() else path
    if not csv.is_file():
        raise CompareError(f"{path} is neither a results folder (with results.csv or results.parquet) nor a "
                           "results file")
    try:
        columns = read_results(csv)
    except ResultsFileError as exc:
        raise CompareError(str(exc)) from None
    except (ValueError, OSError, UnicodeDecodeError) as exc:
        raise CompareError(f"{csv} is not a results CSV (time first, component.variable headers): {exc}") from None
    if "time" not in columns or len(columns["time"]) == 0:
        raise CompareError(f"{csv} has no time column or no rows")
    t = np.asarray(columns["time"], dtype=float)
    bad = np.flatnonzero(~np.isfinite(t))
    if len(bad):
        raise CompareError(f"{csv}: time is {t[bad[0]]!r} in data row {bad[0] + 1}; every row needs a finite time")
    back = np.flatnonzero(np.diff(t) <= 0.0)
    if len(back):
        k = int(back[0]) + 1
        raise CompareError(f"{csv}: time does not increase at data row {k + 1} (t = {t[k]:.9g} s after "
                           f"{t[k - 1]:.9g} s); a run's rows come in time order")
    return Run(label or (path.name if path.is_dir() else path.stem), csv, columns, _origin(csv.parent / "summary.json"))


def _origin(summary_path: Path) -> Optional[str]:
    """What a run of ours was, from the ``summary.json`` beside its results: ``bench replay of <recording>``
    or ``simulation of <components>``; None without a readable summary (another tool's file)."""
    import json

    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(summary, dict):
        return None
    if isinstance(summary.get("recording"), str):
        return f"bench replay of {Path(summary['recording']).name}"
    if isinstance(summary.get("components"), dict) and summary["components"]:
        return f"simulation of {', '.join(sorted(summary['components']))}"
    return None


def unrelated(reference: Run, run: Run) -> Optional[str]:
    """A note when the two runs' summaries say they are not of the same thing (a bench replay beside a
    simulation, replays of two recordings); None when they are, or when a run has no summary."""
    if reference.origin is None or run.origin is None or reference.origin == run.origin:
        return None
    kinds = {o.split(" of ")[0] for o in (reference.origin, run.origin)}
    if kinds == {"simulation"}:  # other components (a replaced FMU): the comparison is what it is for
        return None
    return (f"{run.label} is a {run.origin}, the reference {reference.label} a {reference.origin}: the signals "
            "share names, not meaning")


def overlap(reference: Run, run: Run) -> tuple[float, float]:
    """The interval both runs cover (s); CompareError if they share fewer than two of the reference's rows."""
    t0, t1 = max(reference.time[0], run.time[0]), min(reference.time[-1], run.time[-1])
    shared = int(np.count_nonzero((reference.time >= t0 - 1e-9) & (reference.time <= t1 + 1e-9)))
    if shared < 2:
        raise CompareError(f"{run.label} ({_span(run)}) and the reference {reference.label} ({_span(reference)}) "
                           f"share {'no' if shared == 0 else 'one'} time of the reference's rows: nothing to compare "
                           "over time; compare runs of the same interval")
    return float(t0), float(t1)


def _span(run: Run) -> str:
    t = run.time
    return f"one row, t = {t[0]:g} s" if len(t) == 1 else f"t = {t[0]:g} .. {t[-1]:g} s, {len(t)} rows"


@dataclass
class Difference:
    """The largest difference of one signal between a run and the first one."""

    signal: str
    run: str
    max_abs: float
    at_time: float
    max_rel: float
    interpolated: bool = False

    def as_row(self) -> dict:
        return {"signal": self.signal, "run": self.run, "max_abs_diff": self.max_abs, "at_time_s": self.at_time,
                "max_rel_diff": self.max_rel, "interpolated": self.interpolated}


def _on_grid(run: Run, name: str, t: np.ndarray) -> tuple[np.ndarray, bool]:
    tr = run.time
    v = np.asarray(run.columns[name], dtype=float)
    if len(tr) == len(t) and np.allclose(tr, t, rtol=0, atol=1e-9):
        return v, False
    return np.interp(t, tr, v, left=np.nan, right=np.nan), True


def compare_runs(runs: Sequence[Run], signals: Optional[Sequence[str]] = None) -> list[Difference]:
    """Per signal and per run after the first, the largest absolute and relative difference and when.

    Parameters
    ----------
    runs : sequence of Run
        The first is the reference.
    signals : sequence of str, optional
        Columns to compare (default every numeric column the runs share).

    Returns
    -------
    list of Difference
        Sorted by signal, then run.
    """
    if len(runs) < 2:
        raise CompareError("compare needs at least two runs")
    odd = [r for r in runs if not isinstance(r, Run)]
    if odd:
        raise CompareError(f"compare_runs needs runs (orchestrator.compare.load_run(path)), not "
                           f"{type(odd[0]).__name__}")
    ref = runs[0]
    t = ref.time
    numeric = lambda run: {n for n, v in run.columns.items() if n != "time" and np.asarray(v).dtype != object}  # noqa: E731
    shared = set.intersection(*(numeric(r) for r in runs))
    if signals:
        missing = [s for s in signals if s not in shared]
        if missing:
            raise CompareError(f"signal(s) {', '.join(missing)} are not in every run; shared: "
                               + (", ".join(sorted(shared)[:12]) or "none"))
        names = list(signals)
    else:
        names = sorted(shared)
    if not names:
        raise CompareError("the runs share no signal")
    for run in runs[1:]:
        overlap(ref, run)
    out = []
    for name in names:
        a = np.asarray(ref.columns[name], dtype=float)
        for run in runs[1:]:
            b, interpolated = _on_grid(run, name, t)
            d = np.abs(b - a)
            valid = np.isfinite(d)
            if not np.any(valid):
                out.append(Difference(name, run.label, math.nan, math.nan, math.nan, interpolated))
                continue
            k = int(np.nanargmax(np.where(valid, d, -np.inf)))
            scale = np.maximum(np.abs(a), np.abs(b))
            rel = np.where(valid & (scale > 0), d / np.where(scale > 0, scale, 1.0), 0.0)
            out.append(Difference(name, run.label, float(d[k]), float(t[k]), float(np.max(rel)), interpolated))
    return out


def plot_overlays(runs: Sequence[Run], out_dir: Path, groups: Optional[dict] = None) -> list[Path]:
    """One PNG per group of signals (default :data:`DEFAULT_GROUPS`), every run overlaid.

    Groups whose signals no run has are skipped; a signal missing from one run is drawn
    for the others.
    """
    from .plots import save_figure
    import matplotlib.pyplot as plt

    groups = groups or DEFAULT_GROUPS
    made = []
    labels = " vs ".join(r.label for r in runs)
    for group, names in groups.items():
        present = [n for n in names if any(n in r.columns for r in runs)]
        if not present:
            continue
        fig, axes = plt.subplots(len(present), 1, sharex=True, figsize=(8, 2.2 + 2.0 * len(present)), squeeze=False)
        fig.suptitle(f"{group}: {labels}")
        for ax, name in zip(axes[:, 0], present):
            for run in runs:
                if name in run.columns:
                    ax.plot(run.time, np.asarray(run.columns[name], dtype=float), label=run.label, lw=1.0)
            ax.set_ylabel(name, fontsize=8)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7, loc="best")
        axes[-1, 0].set_xlabel("time [s]")
        made.append(save_figure(fig, Path(out_dir) / f"compare_{group}.png"))
    return made
