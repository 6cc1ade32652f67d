"""The outputs of a campaign: the table in run order, its statistics and dispersion plots.

:func:`write_tables` turns the rows (from the journal) and the design into ``runs.csv``,
``runs.parquet`` and ``timing.csv``; they depend only on the rows' values, never on the
order in which runs finished or on how many campaigns (``resume``) produced them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .design import RunSpec
from .runner import METRIC_COLUMNS

__all__ = ["write_tables", "statistics", "plots"]


def write_tables(design: Sequence[RunSpec], rows: Iterable[dict], out_dir: Path, trajectories: bool):
    """Write ``runs.csv``, ``runs.parquet`` and ``timing.csv``.

    The rows are read once, in any order, into one array per column (a run's last row
    counts), so the memory is that of the table, not of the rows as Python objects.

    Parameters
    ----------
    design : sequence of RunSpec
    rows : iterable of dict
        Rows of :func:`~orchestrator.campaign.runner.execute_run` (e.g. the journal's);
        items without ``run`` are skipped. A run without a row is recorded as failed
        (``not run``).
    out_dir : Path
    trajectories : bool
        Add the ``trajectory`` column to ``timing.csv``.

    Returns
    -------
    table : pandas.DataFrame
    varied : list of str
    files : list of Path
    """
    import pandas as pd

    n = len(design)
    position = {s.index: i for i, s in enumerate(design)}
    varied = list(dict.fromkeys(name for s in design for name in s.parameters))
    metrics = {k: np.full(n, np.nan) for k in METRIC_COLUMNS}
    status: list = ["failed"] * n
    error: list = ["not run"] * n
    wall = np.full(n, np.nan)
    worker: list = [None] * n
    trajectory: list = [None] * n
    for row in rows:
        i = position.get(row.get("run"))
        if i is None:
            continue
        status[i], error[i] = row["status"], row.get("error")
        for k, col in metrics.items():
            v = row.get(k)
            col[i] = np.nan if v is None else float(v)
        wall[i] = np.nan if row.get("_wall_time_s") is None else row["_wall_time_s"]
        worker[i], trajectory[i] = row.get("_worker"), row.get("trajectory")
    columns: dict = {"run": [s.index for s in design], "seed": [s.seed for s in design]}
    columns.update({name: [s.parameters.get(name) for s in design] for name in varied})
    columns["status"], columns["error"] = status, error
    table = pd.DataFrame(columns)
    for k in METRIC_COLUMNS:
        table[k] = pd.Series(metrics[k]).astype("Int64" if k.startswith("valve_firings") else "float64")
    files = [out_dir / "runs.csv", out_dir / "runs.parquet", out_dir / "timing.csv"]
    table.to_csv(files[0], index=False)
    pq = table.copy()
    for name in varied:  # Parquet wants one type per column (a list may mix numbers and strings)
        if pq[name].map(type).nunique() > 1:
            pq[name] = pq[name].astype(str)
    pq.to_parquet(files[1], index=False)
    timing = {"run": columns["run"], "wall_time_s": wall, "worker": worker}
    if trajectories:
        timing["trajectory"] = trajectory
    pd.DataFrame(timing).to_csv(files[2], index=False)
    return table, varied, files


def statistics(table, columns: Sequence[str]) -> dict:
    """Count, mean, standard deviation, extremes and 5/50/95 percentiles of each column over the ok runs.

    Returns
    -------
    dict
        Column -> ``{"n": 0}`` or ``{"n", "mean", "std", "min", "p5", "p50", "p95", "max"}``.
    """
    import pandas as pd

    ok = table[table["status"] == "ok"]
    stats = {}
    for col in columns:
        # a metric a run could not compute is None, NaN or (an Int64 column's) pd.NA: none is a value
        values = np.array([v for v in ok[col].tolist() if v is not None and v is not pd.NA and not
                           (isinstance(v, float) and math.isnan(v))], dtype=float)
        if values.size == 0:
            stats[col] = {"n": 0}
            continue
        p5, p50, p95 = np.percentile(values, [5, 50, 95]).tolist()
        stats[col] = {"n": int(values.size), "mean": float(values.mean()),
                      "std": float(values.std(ddof=1)) if values.size > 1 else 0.0,
                      "min": float(values.min()), "p5": p5, "p50": p50, "p95": p95, "max": float(values.max())}
    return stats


def plots(table, varied: list[str], out_dir: Path) -> list[Path]:
    """Dispersion plots of settling time, gas use and estimation error (against the first
    numeric varied parameter beside each histogram); the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = table[table["status"] == "ok"]
    numeric = [v for v in varied if v in ok and ok[v].map(lambda x: isinstance(x, (int, float))).all()
               and ok[v].nunique() > 1]
    made = []
    for col, label, stem in (("settling_time_s", "settling time [s]", "settling_time"),
                             ("valve_open_time_s", "gas use: valve-open time, all axes [s]", "gas_use"),
                             ("est_error_rms_deg", "estimation error, RMS over axes and time [deg]",
                              "estimation_error")):
        values = ok[col].astype(float)
        fig, axes = plt.subplots(1, 2 if numeric else 1, figsize=(10 if numeric else 6, 4), squeeze=False)
        ax = axes[0][0]
        finite = values.dropna()
        never = int(values.isna().sum())
        if len(finite):
            ax.hist(finite, bins=min(30, max(5, len(finite) // 3)), color="tab:blue", alpha=0.8)
            for q, style in zip(np.percentile(finite, [5, 50, 95]), (":", "-", ":")):
                ax.axvline(q, color="k", linestyle=style, linewidth=1)
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
        ax.set_title(f"{len(finite)} runs" + (f" ({never} without a value, e.g. never settled)" if never else "")
                     + "; lines: 5, 50, 95 %", fontsize=9)
        ax.grid(True, alpha=0.3)
        if numeric:
            ax2 = axes[0][1]
            ax2.plot(ok[numeric[0]].astype(float), values, "o", markersize=4)
            ax2.set_xlabel(f"{numeric[0]} (SI)")
            ax2.set_ylabel(label)
            ax2.grid(True, alpha=0.3)
        fig.tight_layout()
        path = out_dir / f"dispersion_{stem}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        made.append(path)
    return made


