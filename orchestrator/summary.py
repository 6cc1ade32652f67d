"""Figures of merit of a closed-loop attitude run, computed from its recorded results.

The functions take plain arrays; :func:`summarize_loop` reads them from a results
mapping (``"time"`` plus ``"component.variable"`` columns, SI units) by the names of
the reference loop (INTERFACE.md) and skips what a swapped component does not record.
Angles are radians inside; every figure meant for people is also given in degrees.
"""

from __future__ import annotations

import math
from typing import Mapping, Optional

import numpy as np

__all__ = [
    "settling_time",
    "residual_statistics",
    "valve_firings",
    "pointing_metrics",
    "gas_used",
    "wrapped_difference",
    "summarize_loop",
    "summarize_generic",
    "LoopSummary",
    "GenericSummary",
]

_AXES = ("x", "y", "z")
_ANGLES = ("phi", "theta", "psi")
_DEG = 180.0 / math.pi


def wrapped_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` wrapped to (-pi, pi] element-wise (rad)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d = d - 2.0 * math.pi * np.round(d / (2.0 * math.pi))
    return np.where(d <= -math.pi, d + 2.0 * math.pi, d)


def settling_time(time: np.ndarray, error: np.ndarray, band: float) -> Optional[float]:
    """First time after which every axis stays inside ``|error| <= band`` to the end.

    Parameters
    ----------
    time : ndarray, shape (N,)
    error : ndarray, shape (N,) or (N, n_axes)
        Angle errors in rad.
    band : float
        Half-width in rad (the dead band).

    Returns
    -------
    float or None
        The settling time in s, or None if the run ends outside the band.
    """
    err = np.abs(np.asarray(error, dtype=float))
    if err.ndim == 1:
        err = err[:, None]
    settling = _Settling()
    settling.add(np.asarray(time, dtype=float), np.all(err <= band, axis=1))
    return settling.value()


def residual_statistics(time: np.ndarray, residual: np.ndarray, after: float) -> dict[str, list[float]]:
    """Mean and sample standard deviation of residuals per axis for ``time >= after``.

    Returns
    -------
    dict
        ``mean_deg``, ``sigma_deg`` (lists per axis) and ``samples``.
    """
    sel = np.asarray(time) >= after
    r = np.asarray(residual, dtype=float)[sel]
    moments = _Moments(r.shape[1])
    moments.add(r[np.all(np.isfinite(r), axis=1)])
    try:
        return moments.figures()
    finally:
        moments.close()


def valve_firings(command: np.ndarray) -> list[int]:
    """Number of valve openings per axis (docs/laws.md).

    The plant opens valve ``i`` for ``|u_i| h`` from the start of each step, so a valve
    opens at step ``k`` when ``u_k`` is non-zero unless it was already open at the end of
    step ``k - 1``, which it is only if ``u_{k-1}`` had the same sign and ``|u_{k-1}| >= 1``.
    A duty cycle rising from 0 within a step counts one; for bang-bang commands in
    {-1, 0, +1} these are the steps where the command becomes non-zero or changes sign.

    Parameters
    ----------
    command : ndarray, shape (N, n_axes)
        Valve commands in [-1, 1], one row per communication step.
    """
    u = np.asarray(command, dtype=float)
    firings = _Firings(u.shape[1])
    firings.add(u)
    return firings.value()


def pointing_metrics(time: np.ndarray, error: np.ndarray, band: float) -> dict:
    """Settling and steady-state pointing figures of a run (the definitions of docs/laws.md).

    Parameters
    ----------
    time : ndarray, shape (N,)
    error : ndarray, shape (N, 3)
        Angle errors (wrapped, rad) of the three axes.
    band : float
        Dead band half-width, rad.

    Returns
    -------
    dict
        ``settling_time_s``: the first time all three errors are inside ``|e| <= band`` (the
        dead-band *entry*; None if never). ``settled_to_end_s``: the first time after which
        they stay inside to the end (None if the run ends outside, or strays out for a
        moment after the entry, as a dead-band limit cycle does by hundredths of a degree).
        From the entry to the end: ``pointing_error_deg``, the RMS of the error's norm
        ``sqrt(e_x^2 + e_y^2 + e_z^2)``; ``pointing_error_axis_deg``, the RMS per axis;
        ``max_error_deg``, the largest ``|e_i|`` of any axis; ``steady_samples``. The
        three are None without an entry.
    """
    t = np.asarray(time, dtype=float)
    err = np.asarray(error, dtype=float)
    inside = np.all(np.abs(err) <= band, axis=1)
    out: dict = {"settling_time_s": None, "settled_to_end_s": settling_time(t, err, band),
                 "pointing_error_deg": None, "pointing_error_axis_deg": None, "max_error_deg": None,
                 "steady_samples": 0}
    if not np.any(inside):
        return out
    k = int(np.argmax(inside))
    steady = err[k:]
    out["settling_time_s"] = float(t[k])
    out["pointing_error_deg"] = float(np.sqrt(np.mean(np.sum(steady**2, axis=1))) * _DEG)
    out["pointing_error_axis_deg"] = (np.sqrt(np.mean(steady**2, axis=0)) * _DEG).tolist()
    out["max_error_deg"] = float(np.max(np.abs(steady)) * _DEG)
    out["steady_samples"] = int(steady.shape[0])
    return out


def gas_used(results: Mapping[str, np.ndarray]) -> Optional[float]:
    """Gas drawn over the run, kg: the last ``plant.gas_total`` (None if not recorded)."""
    gas = results.get("plant.gas_total")
    if gas is None or len(gas) == 0:
        return None
    return float(np.asarray(gas, dtype=float)[-1])


def _columns(results: Mapping[str, np.ndarray], names: list[str]) -> Optional[np.ndarray]:
    if all(n in results for n in names):
        return np.column_stack([np.asarray(results[n], dtype=float) for n in names])
    return None


# -- streaming: the same figures from chunks of rows, in bounded memory -------------------------
#
# Every accumulator below gives, for any split of the rows into chunks, the floats that
# numpy gives on the whole arrays, bit for bit: a sum along the rows of an (N, m) array is
# numpy's sequential sum (so it is carried from chunk to chunk), a sum of a 1-D array is
# numpy's pairwise sum (so its values are kept in a temporary file and summed at the end
# with numpy's own split, knowing N), and a standard deviation takes numpy's two passes
# (the second one over that file). Memory does not grow with the rows.

_SPILL_BLOCK = 1 << 16  # values read back at once (numpy's pairwise sum on a block <= this is its own)


class _Spill:
    """Rows of ``width`` floats kept in an anonymous temporary file (gone when closed or the process dies)."""

    def __init__(self, width: int) -> None:
        import tempfile

        self.width = width
        self.rows = 0
        self._file = tempfile.TemporaryFile(prefix="airbearing_summary_")

    def append(self, rows: np.ndarray) -> None:
        rows = np.ascontiguousarray(rows, dtype=float)
        if rows.size:
            self._file.seek(0, 2)
            self._file.write(rows.tobytes())
            self.rows += rows.shape[0]

    def read(self, start: int, count: int) -> np.ndarray:
        self._file.seek(start * self.width * 8)
        data = np.frombuffer(self._file.read(count * self.width * 8), dtype=float)
        return data.reshape(count, self.width) if self.width > 1 else data

    def blocks(self):
        for start in range(0, self.rows, _SPILL_BLOCK):
            yield self.read(start, min(_SPILL_BLOCK, self.rows - start))

    def pairwise_sum(self) -> float:
        """``np.sum`` of the whole 1-D sequence, as numpy computes it (its pairwise split)."""
        def part(start: int, n: int):
            if n <= _SPILL_BLOCK:
                return np.add.reduce(self.read(start, n))
            n2 = n // 2
            n2 -= n2 % 8
            return part(start, n2) + part(start + n2, n - n2)

        return part(0, self.rows)

    def close(self) -> None:
        self._file.close()


class _RowSum:
    """numpy's ``a.sum(axis=0)`` of an (N, m) array, fed in chunks: a sequential sum."""

    def __init__(self) -> None:
        self.total: Optional[np.ndarray] = None
        self.count = 0

    def add(self, rows: np.ndarray) -> None:
        if rows.shape[0] == 0:
            return
        self.total = (np.add.reduce(rows, axis=0) if self.total is None
                      else np.add.reduce(np.vstack([self.total[None, :], rows]), axis=0))
        self.count += rows.shape[0]


class _Moments:
    """Mean and sample standard deviation (ddof 1) along the rows, as ``a.mean(0)`` and ``a.std(0, ddof=1)``."""

    def __init__(self, width: int) -> None:
        self.sum = _RowSum()
        self.spill = _Spill(width)

    def add(self, rows: np.ndarray) -> None:
        self.sum.add(rows)
        self.spill.append(rows)

    @property
    def count(self) -> int:
        return self.sum.count

    def mean(self) -> np.ndarray:
        return self.sum.total / self.count

    def std(self) -> np.ndarray:
        mean = self.mean()
        squares = _RowSum()
        for block in self.spill.blocks():
            x = block - mean
            squares.add(np.multiply(x, x))
        return np.sqrt(squares.total / max(self.count - 1, 0))

    def figures(self) -> dict:
        """``mean_deg``, ``sigma_deg`` (per column, NaN with fewer than two rows) and ``samples``."""
        if self.count < 2:
            return {"mean_deg": [math.nan] * self.spill.width, "sigma_deg": [math.nan] * self.spill.width,
                    "samples": int(self.count)}
        return {"mean_deg": (self.mean() * _DEG).tolist(), "sigma_deg": (self.std() * _DEG).tolist(),
                "samples": int(self.count)}

    def close(self) -> None:
        self.spill.close()


class _Settling:
    """:func:`settling_time` fed in chunks: the first time after which every row is inside."""

    def __init__(self) -> None:
        self.first_time: Optional[float] = None  # time of the row after the last one outside
        self.pending = True                      # that row has not come yet
        self.last_inside = False
        self.seen = False

    def add(self, t: np.ndarray, inside: np.ndarray) -> None:
        if inside.size == 0:
            return
        if not self.seen:
            self.seen, self.pending, self.first_time = True, False, float(t[0])
        outside = np.flatnonzero(~inside)
        if outside.size:
            j = int(outside[-1]) + 1
            self.pending = j == inside.size
            self.first_time = None if self.pending else float(t[j])
        elif self.pending:
            self.pending, self.first_time = False, float(t[0])
        self.last_inside = bool(inside[-1])

    def value(self) -> Optional[float]:
        return self.first_time if self.seen and self.last_inside else None


class _Firings:
    """:func:`valve_firings` fed in chunks (the row before each chunk carried)."""

    def __init__(self, width: int) -> None:
        self.prev = np.zeros((1, width))
        self.counts = np.zeros(width, dtype=np.int64)

    def add(self, u: np.ndarray) -> None:
        if u.shape[0] == 0:
            return
        sign = np.sign(u)
        prev = np.vstack([self.prev, u[:-1]])
        still_open = (np.sign(prev) == sign) & (np.abs(prev) >= 1.0)
        self.counts += np.sum((sign != 0) & ~still_open, axis=0)
        self.prev = u[-1:]

    def value(self) -> list[int]:
        return [int(n) for n in self.counts]


class LoopSummary:
    """The figures of :func:`summarize_loop`, computed from chunks of rows in bounded memory.

    Feed the rows in order with :meth:`add` (any split into chunks gives the same floats,
    bit for bit, as :func:`summarize_loop` on the whole arrays), then call :meth:`result`
    once. The columns used are decided by the first chunk.

    Parameters
    ----------
    dead_band : float
        Controller dead band in rad.
    reference : sequence of 3 float
        Reference attitude in rad.
    after : float
        Start of the steady-state window (s).
    """

    def __init__(self, dead_band: float, reference=(0.0, 0.0, 0.0), after: float = 35.0) -> None:
        self.dead_band, self.after = dead_band, after
        self.reference = np.asarray(reference, dtype=float)[None, :]
        self._started = False
        self.rows = 0
        self.n_steady = 0

    def _start(self, chunk: Mapping[str, np.ndarray]) -> None:
        has = lambda names: all(n in chunk for n in names)  # noqa: E731
        self._names = {
            "truth": [f"plant.{a}" for a in _ANGLES], "estimate": [f"estimator.{a}_hat" for a in _ANGLES],
            "residual": [f"estimator.res_{a}" for a in _ANGLES], "sigma": [f"estimator.sigma_{a}" for a in _ANGLES],
            "command": [f"controller.u_{a}" for a in _AXES], "valve_time": [f"plant.valve_time_{a}" for a in _AXES],
        }
        self._has = {k: has(v) for k, v in self._names.items()}
        self._has["gas"] = "plant.gas_total" in chunk
        h = self._has
        self.last_t = None
        self.last: dict = {}
        if h["truth"]:
            self.settle = _Settling()
            self.settle_axis = [_Settling() for _ in range(3)]
            self.entry: Optional[float] = None
            self.max_after: Optional[np.ndarray] = None
        if h["estimate"]:
            self.settle_hat = _Settling()
        if h["truth"] and h["estimate"]:
            self.sq_all = _RowSum()
            self.est_after = _Moments(3)
            self.sq_after = _RowSum()
        if h["residual"]:
            self.res_after = _Moments(3)
        if h["command"]:
            self.firings = _Firings(3)
            self.firings_after = _Firings(3)
            if not h["valve_time"]:
                self.abs_u = _RowSum()
                self.pending_u: Optional[np.ndarray] = None
                self.dt = _Spill(1)
        self._started = True

    def add(self, chunk: Mapping[str, np.ndarray]) -> "LoopSummary":
        """Take the next rows: ``"time"`` and ``"component.variable"`` columns of equal length."""
        if not self._started:
            self._start(chunk)
        t = np.asarray(chunk["time"], dtype=float)
        n = t.shape[0]
        if n == 0:
            return self
        h, band = self._has, self.dead_band
        cols = {k: _columns(chunk, self._names[k]) for k in self._names if h[k]}
        steady = t >= self.after
        n_steady = int(np.count_nonzero(steady))
        any_steady = n_steady > 0
        self.n_steady += n_steady
        if h["truth"]:
            err = wrapped_difference(cols["truth"], self.reference)
            inside_axis = np.abs(err) <= band
            inside = np.all(inside_axis, axis=1)
            self.settle.add(t, inside)
            for i in range(3):
                self.settle_axis[i].add(t, inside_axis[:, i])
            if self.entry is None and np.any(inside):
                self.entry = float(t[np.argmax(inside)])
            self.last["err"] = err[-1]
            if any_steady:
                m = np.max(np.abs(err[steady]), axis=0)
                self.max_after = m if self.max_after is None else np.maximum(self.max_after, m)
        if h["estimate"]:
            err_hat = wrapped_difference(cols["estimate"], self.reference)
            self.settle_hat.add(t, np.all(np.abs(err_hat) <= band, axis=1))
        if h["truth"] and h["estimate"]:
            est_err = wrapped_difference(cols["estimate"], cols["truth"])
            self.sq_all.add(est_err**2)
            if any_steady:
                e = est_err[steady]
                self.est_after.add(e)
                self.sq_after.add(e**2)
        if h["residual"]:
            r = cols["residual"][steady]
            self.res_after.add(r[np.all(np.isfinite(r), axis=1)])
        if h["sigma"]:
            self.last["sigma"] = cols["sigma"][-1]
        if h["command"]:
            u = cols["command"]
            self.firings.add(u)
            self.firings_after.add(u[steady])
            if not h["valve_time"]:
                previous = u[:-1] if self.pending_u is None else np.vstack([self.pending_u, u[:-1]])
                self.abs_u.add(np.abs(previous))
                self.pending_u = u[-1:]
                self.dt.append(np.diff(t) if self.last_t is None else np.diff(np.concatenate([[self.last_t], t])))
        if h["valve_time"]:
            self.last["valve_time"] = cols["valve_time"][-1]
        if h["gas"]:
            self.last["gas"] = chunk["plant.gas_total"][-1]
        self.last_t = float(t[-1])
        self.rows += n
        return self

    def result(self) -> dict:
        """The figures (the dict :func:`summarize_loop` returns); frees the temporary files."""
        try:
            return self._result()
        finally:
            self.close()

    def close(self) -> None:
        """Remove the temporary files (idempotent)."""
        for name in ("est_after", "res_after", "dt"):
            part = getattr(self, name, None)
            if part is not None:
                part.close()

    def _result(self) -> dict:
        out: dict = {"steady_state_from_s": self.after, "dead_band_deg": self.dead_band * _DEG}
        if not self._started or self.rows == 0:
            return out
        h = self._has
        if h["truth"]:
            out["settling_time_s"] = self.settle.value()
            out["dead_band_entry_s"] = self.entry
            out["settling_time_per_axis_s"] = [s.value() for s in self.settle_axis]
            out["final_error_deg"] = (self.last["err"] * _DEG).tolist()
            if self.max_after is not None:
                out["max_abs_error_after_deg"] = (self.max_after * _DEG).tolist()
        if h["estimate"]:
            out["settling_time_estimate_s"] = self.settle_hat.value()
        if h["truth"] and h["estimate"]:
            n_after = self.est_after.count
            out["estimation_error"] = {
                "rms_all_deg": (np.sqrt(self.sq_all.total / self.sq_all.count) * _DEG).tolist(),
                "mean_after_deg": (self.est_after.mean() * _DEG).tolist() if n_after else None,
                "sigma_after_deg": (self.est_after.std() * _DEG).tolist() if n_after > 1 else None,
                "rms_after_deg": (np.sqrt(self.sq_after.total / n_after) * _DEG).tolist() if n_after else None,
            }
        if h["residual"] and self.n_steady > 1:  # no window, no figures (not NaN)
            out["residuals_after"] = self.res_after.figures()
        if h["sigma"]:
            out["final_sigma_deg"] = (self.last["sigma"] * _DEG).tolist()
            out["final_variance_rad2"] = (self.last["sigma"] ** 2).tolist()
        if h["command"]:
            out["valve_firings"] = self.firings.value()
            minutes = (self.last_t - self.after) / 60.0
            if self.n_steady and minutes > 0:
                out["valve_firings_per_minute_after"] = [n / minutes for n in self.firings_after.value()]
        if h["valve_time"]:
            out["valve_open_time_s"] = self.last["valve_time"].tolist()
        elif h["command"] and self.rows > 1:
            out["valve_open_time_s"] = (self.abs_u.total * (self.dt.pairwise_sum() / self.dt.rows)).tolist()
        if h["gas"]:
            out["gas_kg"] = float(self.last["gas"])
        return out


def summarize_loop(results: Mapping[str, np.ndarray], dead_band: float, reference=(0.0, 0.0, 0.0),
                   after: float = 35.0) -> dict:
    """Figures of merit of the reference loop (docs/metrics.md) from whole arrays.

    The same figures as :class:`LoopSummary` fed the rows in chunks, bit for bit.

    Parameters
    ----------
    results : mapping
        ``"time"`` and ``"component.variable"`` columns (plant, estimator, controller).
    dead_band : float
        Controller dead band in rad.
    reference : sequence of 3 float
        Reference attitude in rad.
    after : float
        Start of the steady-state window for residual and error statistics (s).

    Returns
    -------
    dict
        JSON-ready figures; an entry is left out when its columns were not recorded.
    """
    return LoopSummary(dead_band, reference, after).add(results).result()


class GenericSummary:
    """The figures of :func:`summarize_generic`, computed from chunks of rows in bounded memory.

    Feed the rows in order with :meth:`add` (any split gives the same floats, bit for bit,
    as :func:`summarize_generic` on the whole arrays; each column's finite values wait in a
    temporary file for numpy's pairwise mean), then call :meth:`result` once.
    """

    def __init__(self) -> None:
        self.rows = 0
        self.end_time: Optional[float] = None
        self._signals: Optional[dict] = None

    def add(self, chunk: Mapping[str, np.ndarray]) -> "GenericSummary":
        """Take the next rows: ``"time"`` and ``"component.variable"`` columns of equal length."""
        n = len(chunk["time"])
        if self._signals is None:
            self._signals = {}
            for name, values in chunk.items():
                if name != "time":
                    text = np.asarray(values).dtype == object
                    self._signals[name] = {"text": text, "first": None, "last": None, "min": None, "max": None,
                                           "finite": None if text else _Spill(1)}
        if n == 0:
            return self
        for name, acc in self._signals.items():
            v = np.asarray(chunk[name])
            if acc["text"]:
                acc["last"] = v[-1]
                continue
            v = v.astype(float)
            if self.rows == 0:
                acc["first"] = v[0]
            acc["last"] = v[-1]
            finite = v[np.isfinite(v)]
            if finite.size:
                lo, hi = finite.min(), finite.max()
                acc["min"] = lo if acc["min"] is None else min(acc["min"], lo)
                acc["max"] = hi if acc["max"] is None else max(acc["max"], hi)
                acc["finite"].append(finite)
        self.rows += n
        self.end_time = float(np.asarray(chunk["time"], dtype=float)[-1])
        return self

    def result(self) -> dict:
        """``{"rows": N, "end_time_s": t, "signals": {column: {...}}}``; frees the temporary files."""
        signals: dict = {}
        for name, acc in (self._signals or {}).items():
            if acc["text"]:
                signals[name] = {"last": str(acc["last"]) if self.rows else None}
                continue
            spill = acc["finite"]
            signals[name] = {
                "first": float(acc["first"]) if self.rows else None,
                "last": float(acc["last"]) if self.rows else None,
                "min": float(acc["min"]) if spill.rows else None,
                "max": float(acc["max"]) if spill.rows else None,
                "mean": float(spill.pairwise_sum() / spill.rows) if spill.rows else None,
            }
            spill.close()
        return {"rows": int(self.rows), "end_time_s": self.end_time, "signals": signals}

    def close(self) -> None:
        """Remove the temporary files (idempotent)."""
        for acc in (self._signals or {}).values():
            if acc["finite"] is not None:
                acc["finite"].close()


def summarize_generic(results: Mapping[str, np.ndarray]) -> dict:
    """Figures of any system: per recorded numeric column its first, last, minimum, maximum and mean.

    For a system that is not our loop (an SSP of FMUs we did not write): nothing about
    attitudes is assumed. String columns are summarised by their last value. The same
    figures as :class:`GenericSummary` fed the rows in chunks, bit for bit.

    Returns
    -------
    dict
        ``{"rows": N, "end_time_s": t, "signals": {column: {...}}}``, JSON-ready.
    """
    return GenericSummary().add(results).result()
