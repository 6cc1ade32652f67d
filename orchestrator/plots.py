"""PNG plots of a closed-loop run in the manner of the document's figures 6.1-6.14.

Each function takes a :class:`PlotData` (the rows decimated as the run goes, in bounded
memory) or a results mapping (``"time"`` plus ``"component.variable"`` columns in SI
units, decimated the same way first), draws in degrees, writes one PNG and returns its
path, or None when the columns it needs were not recorded (a swapped component may lack
them).

**Decimation** (docs/reliability.md): the run's time span is cut into
:attr:`PlotData.BINS` equal bins (more than the pixel columns of any figure, 880 at
8 in and 110 dpi); in each bin every plotted signal keeps its first and last sample and
the samples where it is smallest and largest (the "M4" reduction), in time order, so a
line drawn through them covers, pixel column by pixel column, the same range as the
line through every sample. A bin with at most four samples keeps them all: a run of up to
``3 * BINS`` rows at a fixed step is drawn from every sample. The phase plane keeps, per bin and axis,
the samples where the error or the rate is smallest or largest, with the first and
last: a subsequence of the trajectory. The results file keeps every row.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from pathlib import Path
from typing import Mapping, Optional

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .summary import wrapped_difference  # noqa: E402

__all__ = ["plot_loop", "plot_generic", "save_figure", "run_title", "PlotData"]

_DEG = 180.0 / math.pi
_ANGLES = ("phi", "theta", "psi")
_AXES = ("x", "y", "z")
_LABELS = (r"$\phi$", r"$\theta$", r"$\psi$")


class _M4:
    """Per time bin, the first, last, smallest and largest sample of each of ``q`` groups of
    ``g`` signals (a group keeps the rows where any of its signals is extreme)."""

    def __init__(self, t0: float, t1: float, bins: int, q: int, g: int) -> None:
        self.t0, self.bins, self.q, self.g = t0, bins, q, g
        self.width = (t1 - t0) / bins if t1 > t0 else 1.0
        self.k = 2 + 2 * g
        self._buf_t = np.empty(0)
        self._buf_y = np.empty((0, q * g))
        self._times: list = []
        self._values: list = []

    def add(self, t: np.ndarray, y: np.ndarray) -> None:
        t = np.concatenate([self._buf_t, t])
        y = np.concatenate([self._buf_y, y])
        if t.size == 0:
            return
        b = np.clip(np.floor((t - self.t0) / self.width), 0, self.bins - 1)
        changes = np.flatnonzero(np.diff(b))
        done = int(changes[-1]) + 1 if changes.size else 0  # the rows before the last bin's are complete
        if done:
            self._reduce(t[:done], y[:done], b[:done])
        self._buf_t, self._buf_y = t[done:], y[done:]

    def _reduce(self, t: np.ndarray, y: np.ndarray, b: np.ndarray) -> None:
        """Reduce whole bins (consecutive rows of equal ``b``), all at once."""
        q, g, k = self.q, self.g, self.k
        starts = np.concatenate([[0], np.flatnonzero(np.diff(b)) + 1])
        counts = np.diff(np.append(starts, t.size))
        seg = np.repeat(np.arange(starts.size), counts)
        local = (np.arange(t.size) - starts[seg])[:, None]  # each row's place in its bin

        def first(mask: np.ndarray) -> np.ndarray:  # per bin and signal, the first place where mask holds
            place = np.minimum.reduceat(np.where(mask, local, t.size), starts, axis=0)
            return np.where(place == t.size, 0, place).reshape(starts.size, q, g)  # (a NaN bin: its first)

        lowest = first(y == np.minimum.reduceat(y, starts, axis=0)[seg])
        highest = first(y == np.maximum.reduceat(y, starts, axis=0)[seg])
        last = np.broadcast_to((counts - 1)[:, None, None], (starts.size, q, 1))
        m4 = np.sort(np.concatenate([np.zeros_like(last), last, lowest, highest], axis=2), axis=2)
        every = np.minimum(np.arange(k)[None, None, :], (counts - 1)[:, None, None])  # a small bin: all its rows
        rows = starts[:, None, None] + np.where((counts <= k)[:, None, None], every, m4)  # (bins, q, k)
        self._times.append(t[rows].transpose(1, 0, 2).reshape(q, -1))
        values = y.reshape(t.size, q, g)[rows, np.arange(q)[None, :, None], :]
        self._values.append(values.transpose(1, 0, 2, 3).reshape(q, -1, g))

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """Times ``(q, K)`` and values ``(q, K, g)`` kept, in time order."""
        if self._buf_t.size:
            self._reduce(self._buf_t, self._buf_y, np.zeros(self._buf_t.size))
            self._buf_t, self._buf_y = np.empty(0), np.empty((0, self.q * self.g))
        if not self._times:
            return np.empty((self.q, 0)), np.empty((self.q, 0, self.g))
        return np.concatenate(self._times, axis=1), np.concatenate(self._values, axis=1)


class PlotData:
    """What the plots draw, fed with the rows as the run goes, in memory bounded by :attr:`BINS`.

    Parameters
    ----------
    t_start, t_end : float
        The run's time span (s): the bins cut it into :attr:`BINS` equal parts (rows past
        ``t_end`` go into the last bin).
    loop : bool
        Our loop's signals (and the derived errors and phase plane) or, for any other
        system, every numeric column.
    reference : sequence of 3 float
        Reference attitude (rad) of the phase plane's error.
    bins : int, optional
        Bins of the time span (default :attr:`BINS`).
    """

    BINS = 1000

    def __init__(self, t_start: float, t_end: float, loop: bool = True, reference=(0.0, 0.0, 0.0),
                 bins: Optional[int] = None) -> None:
        self.t_start, self.t_end, self.loop = t_start, t_end, loop
        self.reference = np.asarray(reference, dtype=float)[None, :]
        self.bins = bins or self.BINS
        self.rows = 0
        self._series: Optional[list] = None
        self._lines: Optional[dict] = None

    @classmethod
    def from_columns(cls, results: Mapping[str, np.ndarray], loop: bool = True, reference=(0.0, 0.0, 0.0),
                     bins: Optional[int] = None) -> "PlotData":
        """The same, from whole columns (the time span from the first to the last row)."""
        t = np.asarray(results["time"], dtype=float)
        data = cls(float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0, loop, reference, bins)
        return data.add(results)

    def _start(self, chunk: Mapping[str, np.ndarray]) -> None:
        numeric = [n for n, v in chunk.items() if n != "time" and np.asarray(v).dtype != object]
        if self.loop:
            wanted = [f"{c}.{v}" for c, names in (
                ("plant", [*_ANGLES, *(f"w_{a}" for a in _AXES), *(f"gyro_{a}" for a in _AXES),
                           *(f"torque_{a}" for a in _AXES)]),
                ("estimator", [*(f"{a}_hat" for a in _ANGLES), *(f"sigma_{a}" for a in _ANGLES),
                               *(f"res_{a}" for a in _ANGLES), *(f"b_hat_{a}" for a in _AXES)])) for v in names]
            self._series = [n for n in wanted if n in chunk]
            self._truth = [f"plant.{a}" for a in _ANGLES]
            self._est = [f"estimator.{a}_hat" for a in _ANGLES]
            self._w = [f"plant.w_{a}" for a in _AXES]
            self._has_err = all(n in chunk for n in self._truth + self._est)
            self._has_pairs = all(n in chunk for n in self._truth + self._w)
            if self._has_err:
                self._series += [f"estimation_error.{a}" for a in _ANGLES]
            self._pairs = (_M4(self.t_start, self.t_end, self.bins, 3, 2) if self._has_pairs else None)
        else:
            self._series = numeric
            self._pairs = None
        self._m4 = _M4(self.t_start, self.t_end, self.bins, len(self._series), 1)

    def add(self, chunk: Mapping[str, np.ndarray]) -> "PlotData":
        """Take the next rows: ``"time"`` and ``"component.variable"`` columns of equal length."""
        if self._series is None:
            self._start(chunk)
        t = np.asarray(chunk["time"], dtype=float)
        if t.size == 0:
            return self
        raw = [n for n in self._series if not n.startswith("estimation_error.")]
        y = np.column_stack([np.asarray(chunk[n], dtype=float) for n in raw]) if raw else np.empty((t.size, 0))
        if self.loop and self._has_err:
            est_err = wrapped_difference(_get(chunk, self._est), _get(chunk, self._truth))
            y = np.hstack([y, est_err])
        self._m4.add(t, y)
        if self._pairs is not None:
            err = wrapped_difference(_get(chunk, self._truth), self.reference)
            w = _get(chunk, self._w)
            self._pairs.add(t, np.stack([err, w], axis=2).reshape(t.size, 6))
        self.rows += t.size
        return self

    def _finish(self) -> None:
        if self._lines is None:
            times, values = self._m4.result()
            self._lines = {n: (times[j], values[j, :, 0]) for j, n in enumerate(self._series or [])}
            self._pair_lines = None
            if self._pairs is not None:
                _, pv = self._pairs.result()
                self._pair_lines = [(pv[i, :, 0], pv[i, :, 1]) for i in range(3)]

    def names(self) -> list[str]:
        """The signals kept, in column order."""
        self._finish()
        return list(self._lines)

    def line(self, name: str) -> Optional[tuple[np.ndarray, np.ndarray]]:
        """``(t, y)`` of one signal as drawn (None if it was not recorded)."""
        self._finish()
        return self._lines.get(name)

    def lines(self, names: list[str]) -> Optional[list[tuple[np.ndarray, np.ndarray]]]:
        """:meth:`line` of each name, or None unless all were recorded."""
        self._finish()
        return [self._lines[n] for n in names] if all(n in self._lines for n in names) else None

    def phase(self) -> Optional[list[tuple[np.ndarray, np.ndarray]]]:
        """Per axis, ``(error, w)`` along the trajectory (rad, rad/s), or None."""
        self._finish()
        return self._pair_lines


def _get(results, names) -> Optional[np.ndarray]:
    if all(n in results for n in names):
        return np.column_stack([np.asarray(results[n], dtype=float) for n in names])
    return None


def _plot_data(results, loop: bool) -> PlotData:
    return results if isinstance(results, PlotData) else PlotData.from_columns(results, loop=loop)


def _three(title: str, ylabel: str):
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    fig.suptitle(title)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_ylabel(ylabel)
    axes[-1].set_xlabel("time [s]")
    return fig, axes


#: the run a figure belongs to (scenario, algorithm, seed), prefixed to its title by save_figure
_RUN_TITLE: contextvars.ContextVar = contextvars.ContextVar("run_title", default="")


@contextlib.contextmanager
def run_title(label: str):
    """Within the block, every figure saved by :func:`save_figure` names the run ``label`` in its title."""
    token = _RUN_TITLE.set(label)
    try:
        yield
    finally:
        _RUN_TITLE.reset(token)


def save_figure(fig, path: Path, run: Optional[str] = None) -> Path:
    """Lay out, write at 110 dpi and close a figure; returns ``path``.

    ``run`` (default: the label of the enclosing :func:`run_title`) is put before the
    figure's title, so two runs' PNGs can be told apart.
    """
    label = run if run is not None else _RUN_TITLE.get()
    if label:
        current = fig._suptitle.get_text() if fig._suptitle is not None else ""
        if not current and len(fig.axes) == 1:
            current = fig.axes[0].get_title()
            fig.axes[0].set_title("")
        if not current.startswith(label):
            fig.suptitle(f"{label}: {current}" if current else label)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_angles(results, out: Path, dead_band: float) -> Optional[Path]:
    data = _plot_data(results, True)
    truth = data.lines([f"plant.{a}" for a in _ANGLES])
    est = data.lines([f"estimator.{a}_hat" for a in _ANGLES])
    if truth is None and est is None:
        return None
    fig, axes = _three("Euler angles (1-2-3)", "[deg]")
    for i, ax in enumerate(axes):
        if truth is not None:
            ax.plot(truth[i][0], truth[i][1] * _DEG, label=f"{_LABELS[i]} true", lw=1.2)
        if est is not None:
            ax.plot(est[i][0], est[i][1] * _DEG, "--", label=f"{_LABELS[i]} estimated", lw=1.0)
        ax.axhspan(-dead_band * _DEG, dead_band * _DEG, color="0.85", label="dead band")
        ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, out / "angles.png")


def plot_rates(results, out: Path) -> Optional[Path]:
    data = _plot_data(results, True)
    w = data.lines([f"plant.w_{a}" for a in _AXES])
    g = data.lines([f"plant.gyro_{a}" for a in _AXES])
    if w is None and g is None:
        return None
    fig, axes = _three("Body rates", "[deg/s]")
    for i, ax in enumerate(axes):
        if g is not None:
            ax.plot(g[i][0], g[i][1] * _DEG, color="0.6", lw=0.6, label=f"gyro {_AXES[i]}")
        if w is not None:
            ax.plot(w[i][0], w[i][1] * _DEG, lw=1.2, label=f"w_{_AXES[i]} true")
        ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, out / "rates.png")


def plot_torques(results, out: Path) -> Optional[Path]:
    data = _plot_data(results, True)
    torque = data.lines([f"plant.torque_{a}" for a in _AXES])
    if torque is None:
        return None
    fig, axes = _three("Control torque (mean over each step)", "[N m]")
    for i, ax in enumerate(axes):
        ax.step(torque[i][0], torque[i][1], where="post", lw=0.8, label=f"T_{_AXES[i]}")
        ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, out / "torques.png")


def plot_phase_plane(results, out: Path, k_p: float, k_d: float, dead_band: float,
                     w_lim: Optional[float] = None, reference=(0.0, 0.0, 0.0)) -> Optional[Path]:
    data = results if isinstance(results, PlotData) else PlotData.from_columns(results, True, reference)
    pairs = data.phase()
    if pairs is None:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.5))
    fig.suptitle("Phase plane per axis, with the switching line k_p e + k_d w = 0")
    for i, ax in enumerate(axes):
        e_deg, w_deg = pairs[i][0] * _DEG, pairs[i][1] * _DEG
        ax.plot(e_deg, w_deg, lw=0.9, label="trajectory")
        ax.plot(e_deg[0], w_deg[0], "o", label="start")
        span = max(np.max(np.abs(e_deg)), 1.0)
        e_line = np.linspace(-span, span, 50)
        if k_d > 0:
            ax.plot(e_line, -(k_p / k_d) * e_line, "k--", lw=0.8, label=f"slope -k_p/k_d = {-k_p / k_d:.3f} 1/s")
        ax.axvspan(-dead_band * _DEG, dead_band * _DEG, color="0.85", label="dead band")
        if w_lim:
            for s in (-1, 1):
                ax.axhline(s * w_lim * _DEG, color="r", lw=0.6, ls=":")
        ax.set_xlabel(f"{_LABELS[i]} error [deg]")
        ax.set_ylabel(f"w_{_AXES[i]} [deg/s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    return save_figure(fig, out / "phase_plane.png")


def plot_estimation_error(results, out: Path) -> Optional[Path]:
    data = _plot_data(results, True)
    err = data.lines([f"estimation_error.{a}" for a in _ANGLES])
    sigma = data.lines([f"estimator.sigma_{a}" for a in _ANGLES])
    if err is None:
        return None
    fig, axes = _three("Estimation error (estimate - truth) with 3-sigma bands", "[deg]")
    for i, ax in enumerate(axes):
        ax.plot(err[i][0], err[i][1] * _DEG, lw=0.7, label=f"{_LABELS[i]} error")
        if sigma is not None:
            ts, sig = sigma[i]
            ax.fill_between(ts, -3 * sig * _DEG, 3 * sig * _DEG, color="C1", alpha=0.25, label="+/- 3 sigma")
        ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, out / "estimation_error.png")


def plot_covariance(results, out: Path) -> Optional[Path]:
    data = _plot_data(results, True)
    sigma = data.lines([f"estimator.sigma_{a}" for a in _ANGLES])
    if sigma is None:
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(3):
        ax.semilogy(sigma[i][0], sigma[i][1] ** 2, label=f"P_a[{i + 1},{i + 1}] ({_LABELS[i]})")
    ax.set_title("Covariance diagonal in Euler angles (2.39)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[rad^2]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, out / "covariance.png")


def _plot_series(results, out: Path, names: list[str], labels: list[str], title: str, ylabel: str,
                 filename: str, lw: float) -> Optional[Path]:
    """Three recorded columns against time, in degrees (or deg/s), one axis each."""
    values = _plot_data(results, True).lines(names)
    if values is None:
        return None
    fig, axes = _three(title, ylabel)
    for i, ax in enumerate(axes):
        ax.plot(values[i][0], values[i][1] * _DEG, lw=lw, label=labels[i])
        ax.legend(loc="upper right", fontsize=8)
    return save_figure(fig, out / filename)


def plot_residuals(results, out: Path) -> Optional[Path]:
    return _plot_series(results, out, [f"estimator.res_{a}" for a in _ANGLES],
                        [f"{label} residual" for label in _LABELS], "Measurement residuals y - h(x-)", "[deg]",
                        "residuals.png", 0.6)


def plot_bias(results, out: Path) -> Optional[Path]:
    return _plot_series(results, out, [f"estimator.b_hat_{a}" for a in _AXES], [f"b_{a}" for a in _AXES],
                        "Estimated gyro bias", "[deg/s]", "bias.png", 0.9)


def plot_loop(results, out_dir: Path, k_p: float, k_d: float, dead_band: float,
              w_lim: Optional[float] = None, title: str = "") -> list[Path]:
    """Write every plot that the recorded columns allow; return the paths written.

    ``results`` is a :class:`PlotData` (fed as the run went) or a results mapping.
    ``title`` names the run (scenario, algorithm, seed) in every figure's title.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = _plot_data(results, True)
    with run_title(title):
        return _plot_loop(data, out, k_p, k_d, dead_band, w_lim)


def _plot_loop(results, out: Path, k_p: float, k_d: float, dead_band: float, w_lim) -> list[Path]:
    made = [
        plot_angles(results, out, dead_band),
        plot_rates(results, out),
        plot_torques(results, out),
        plot_phase_plane(results, out, k_p, k_d, dead_band, w_lim),
        plot_estimation_error(results, out),
        plot_covariance(results, out),
        plot_residuals(results, out),
        plot_bias(results, out),
    ]
    return [p for p in made if p is not None]


def plot_generic(results, out_dir: Path, title: str,
                 units: Optional[Mapping[str, str]] = None, max_per_plot: int = 8) -> list[Path]:
    """Any system: one PNG per component with its numeric outputs against time (in their own units).

    Parameters
    ----------
    results : PlotData or mapping
        A :class:`PlotData` with ``loop=False`` (fed as the run went), or ``"time"`` plus
        ``"component.variable"`` columns.
    out_dir : Path
    title : str
        Names the run (scenario, algorithm, seed); every plot's title starts with it.
    units : mapping, optional
        Column -> unit, for the legend.
    max_per_plot : int
        Signals per axes; a component with more gets several stacked axes.

    Returns
    -------
    list of Path
        ``outputs_<component>.png`` per component with numeric columns.
    """
    units = units or {}
    data = _plot_data(results, False)
    by_component: dict[str, list[str]] = {}
    for name in data.names():
        by_component.setdefault(name.partition(".")[0], []).append(name)
    made = []
    for comp, names in by_component.items():
        groups = [names[i:i + max_per_plot] for i in range(0, len(names), max_per_plot)]
        fig, axes = plt.subplots(len(groups), 1, sharex=True, figsize=(8, 2.6 + 2.2 * len(groups)), squeeze=False)
        fig.suptitle(comp)
        for ax, group in zip(axes[:, 0], groups):
            for name in group:
                unit = units.get(name) or ""
                t, y = data.line(name)
                ax.plot(t, y, label=name.partition(".")[2] + (f" [{unit}]" if unit else ""))
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, loc="best")
        axes[-1, 0].set_xlabel("time [s]")
        safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in comp)
        made.append(save_figure(fig, Path(out_dir) / f"outputs_{safe}.png", run=title))
    return made
