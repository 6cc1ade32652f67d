"""Memory that does not grow with the run: streamed summaries, decimated plots, Parquet results.

The summary's figures are computed from chunks of rows as the run goes
(:class:`~orchestrator.summary.LoopSummary`, :class:`~orchestrator.summary.GenericSummary`)
and must equal, bit for bit, the figures numpy gives on the whole arrays; the plots are
drawn from an M4 decimation (:class:`~orchestrator.plots.PlotData`) that keeps each bin's
extremes; and a run four times longer must not peak more than a few MiB higher
(``airbearing simulate`` started from a small process that reports its peak resident memory).
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orchestrator.plots import PlotData
from orchestrator.results import ParquetWriter, find_results, read_csv, read_parquet, read_results
from orchestrator.summary import GenericSummary, LoopSummary, _Spill, summarize_generic, summarize_loop

ROOT = Path(__file__).resolve().parents[1]
_DEG = 180.0 / math.pi
_ANGLES = ("phi", "theta", "psi")
_AXES = ("x", "y", "z")


def _synthetic_loop(n: int, seed: int = 3) -> dict:
    """Columns shaped like our loop's: decaying angles with noise, bang-bang commands, NaN residuals."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.05
    cols = {"time": t}
    for i, a in enumerate(_ANGLES):
        truth = 0.5 * np.exp(-t / (20.0 + 5 * i)) * np.cos(t / 7.0) + 1e-3 * rng.standard_normal(n)
        cols[f"plant.{a}"] = truth
        cols[f"estimator.{a}_hat"] = truth + 2e-3 * rng.standard_normal(n)
        res = 1e-3 * rng.standard_normal(n)
        res[rng.random(n) < 0.01] = np.nan
        cols[f"estimator.res_{a}"] = res
        cols[f"estimator.sigma_{a}"] = 1e-3 * (1.0 + np.exp(-t / 10.0))
    for a in _AXES:
        cols[f"controller.u_{a}"] = rng.choice([-1.0, 0.0, 0.0, 0.5, 1.0], size=n)
    cols["plant.gas_total"] = np.cumsum(np.abs(cols["controller.u_x"])) * 1e-4
    return cols


def _chunked(cols: dict, sizes) -> list[dict]:
    n = len(cols["time"])
    out, i = [], 0
    for k in sizes:
        if i >= n:
            break
        out.append({c: v[i:i + k] for c, v in cols.items()})
        i += k
    if i < n:
        out.append({c: v[i:] for c, v in cols.items()})
    return out


@pytest.mark.parametrize("sizes", [[1] * 50 + [7] * 40, [200] * 30, [4096] * 3, [3000, 1, 2, 9999]],
                         ids=["tiny", "flush-every", "recorder-chunk", "uneven"])
def test_loop_summary_from_chunks_equals_the_whole_arrays_bit_for_bit(sizes):
    cols = _synthetic_loop(6001)
    band = math.radians(10.0)
    whole = summarize_loop(cols, dead_band=band, after=35.0)
    acc = LoopSummary(band, after=35.0)
    for chunk in _chunked(cols, sizes):
        acc.add(chunk)
    assert json.dumps(acc.result()) == json.dumps(whole)


def test_loop_summary_against_numpy_on_the_whole_arrays():
    """The streamed figures against the formulas of docs/metrics.md written with numpy, exact."""
    cols = _synthetic_loop(6001)
    acc = LoopSummary(math.radians(10.0), after=35.0)
    for chunk in _chunked(cols, [123] * 100):
        acc.add(chunk)
    m = acc.result()
    t = cols["time"]
    truth = np.column_stack([cols[f"plant.{a}"] for a in _ANGLES])
    est = np.column_stack([cols[f"estimator.{a}_hat"] for a in _ANGLES])
    err = est - truth  # small: no wrapping
    steady = t >= 35.0
    assert m["estimation_error"]["rms_all_deg"] == (np.sqrt(np.mean(err**2, axis=0)) * _DEG).tolist()
    assert m["estimation_error"]["sigma_after_deg"] == (err[steady].std(axis=0, ddof=1) * _DEG).tolist()
    res = np.column_stack([cols[f"estimator.res_{a}"] for a in _ANGLES])[steady]
    res = res[np.all(np.isfinite(res), axis=1)]
    assert m["residuals_after"]["samples"] == res.shape[0] < int(steady.sum())
    assert m["residuals_after"]["sigma_deg"] == (res.std(axis=0, ddof=1) * _DEG).tolist()
    assert m["gas_kg"] == cols["plant.gas_total"][-1]
    u = cols["controller.u_x"]
    prev = np.concatenate([[0.0], u[:-1]])
    opens = (np.sign(u) != 0) & ~((np.sign(prev) == np.sign(u)) & (np.abs(prev) >= 1.0))
    assert m["valve_firings"][0] == int(opens.sum())
    # without valve_time_* the open time is sum(|u|) h, with numpy's pairwise mean of the steps
    u3 = np.column_stack([cols[f"controller.u_{a}"] for a in _AXES])
    assert m["valve_open_time_s"] == (np.sum(np.abs(u3[:-1]), axis=0) * np.diff(t).mean()).tolist()


def test_settling_time_across_chunk_edges():
    """The row after the last one outside the band may be the first of the next chunk."""
    t = np.arange(10) * 1.0
    e = np.array([5, 5, 5, 0, 0, 5, 0, 0, 0, 0], dtype=float) * 1e-3
    cols = {"time": t, **{f"plant.{a}": e for a in _ANGLES}}
    band = 2e-3
    for cut in range(1, 10):
        acc = LoopSummary(band, after=0.0)
        acc.add({c: v[:cut] for c, v in cols.items()}).add({c: v[cut:] for c, v in cols.items()})
        m = acc.result()
        assert (m["settling_time_s"], m["dead_band_entry_s"]) == (6.0, 3.0), cut


def test_generic_summary_from_chunks_equals_the_whole_arrays():
    rng = np.random.default_rng(5)
    n = 9001
    cols = {"time": np.arange(n) * 0.01, "a.x": rng.standard_normal(n) * 1e3, "a.y": np.where(rng.random(n) < 0.1,
                                                                                            np.inf, rng.random(n)),
            "b.s": np.array([f"s{i}" for i in range(n)], dtype=object)}
    acc = GenericSummary()
    for chunk in _chunked(cols, [200] * 100):
        acc.add(chunk)
    assert json.dumps(acc.result()) == json.dumps(summarize_generic(cols))
    finite = cols["a.y"][np.isfinite(cols["a.y"])]
    assert summarize_generic(cols)["signals"]["a.y"]["mean"] == float(finite.mean())


@pytest.mark.parametrize("n", [1, 7, 128, 129, 65536, 65537, 200003])
def test_the_spilled_sum_is_numpys_pairwise_sum(n):
    values = np.random.default_rng(n).standard_normal(n) * 10.0 ** np.random.default_rng(n + 1).integers(-9, 9, n)
    spill = _Spill(1)
    for i in range(0, n, 4096):
        spill.append(values[i:i + 4096])
    try:
        assert spill.pairwise_sum() == np.sum(values)
    finally:
        spill.close()


def test_plot_decimation_keeps_every_bin_extreme_and_every_row_of_a_short_run():
    rng = np.random.default_rng(9)
    n = 50_000
    t = np.arange(n) * 0.05
    cols = {"time": t, "c.v": np.cumsum(rng.standard_normal(n))}
    data = PlotData(0.0, t[-1], loop=False, bins=500)
    for chunk in _chunked(cols, [200] * 300):
        data.add(chunk)
    td, yd = data.line("c.v")
    assert len(td) == 4 * 500 and np.all(np.diff(td) >= 0)
    bins = np.minimum((t / (t[-1] / 500)).astype(int), 499)
    kept = np.minimum((td / (t[-1] / 500)).astype(int), 499)
    for b in (0, 1, 250, 499):
        assert yd[kept == b].min() == cols["c.v"][bins == b].min()
        assert yd[kept == b].max() == cols["c.v"][bins == b].max()
    whole = PlotData.from_columns(cols, loop=False, bins=500).line("c.v")
    assert np.array_equal(whole[0], td) and np.array_equal(whole[1], yd)
    short = PlotData.from_columns({c: v[:1500] for c, v in cols.items()}, loop=False, bins=500)
    ts, ys = short.line("c.v")  # three rows a bin: all of them kept (with repeats)
    assert np.array_equal(np.unique(ts), t[:1500]) and set(ys) == set(cols["c.v"][:1500])


def test_parquet_writer_round_trip_and_pandas(tmp_path):
    path = tmp_path / "results.parquet"
    rows = np.array([[0.0, 1.5, np.nan], [0.05, -0.0, np.inf]] * 10000)
    with ParquetWriter(path, ["time", "a.x", "a.y", "b.s"], n_text=1) as writer:
        for i in range(0, len(rows), 200):
            writer.write_rows(rows[i:i + 200], [[f"t{j}"] for j in range(i, min(i + 200, len(rows)))])
    import pandas as pd
    import pyarrow.parquet as pq

    assert pq.ParquetFile(path).num_row_groups == math.ceil(len(rows) / ParquetWriter.ROW_GROUP)
    back = read_parquet(path)
    assert list(back) == ["time", "a.x", "a.y", "b.s"]
    assert np.array_equal(np.column_stack([back[c] for c in ("time", "a.x", "a.y")]), rows, equal_nan=True)
    assert back["b.s"][-1] == f"t{len(rows) - 1}"
    assert list(pd.read_parquet(path).columns) == ["time", "a.x", "a.y", "b.s"]


# -- through the command line ------------------------------------------------------------------------

#: runs a command and prints its peak resident memory in KiB. A child's peak counts the pages of
#: the process it was forked from (Linux carries the high-water mark across exec), so the
#: command is started from this small process, not from pytest's
_PEAK = ("import resource, subprocess, sys\n"
         "with open(sys.argv[1], 'wb') as log:\n"
         "    code = subprocess.run(sys.argv[2:], stdout=log, stderr=subprocess.STDOUT).returncode\n"
         "print(code, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n")


def _peak_mib(args: list, cwd: Path) -> float:
    """Peak resident memory (MiB) of ``airbearing ARGS`` (its output into a file: a pipe not read
    while it runs would fill with the progress bar and block it)."""
    log = cwd / "cli.log"
    proc = subprocess.run([sys.executable, "-I", "-c", _PEAK, str(log), sys.executable, "-m", "orchestrator.cli",
                           *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=600)
    code, kib = proc.stdout.split()
    assert code == "0", log.read_text()[-2000:]
    return int(kib) / 1024.0


@pytest.mark.integration
def test_summary_json_is_the_figures_of_the_file_and_parquet_holds_the_same_rows(tmp_path, fmu_dir, built_fmus):
    """The streamed summary of a run equals summarize_loop of its results file, bit for bit; the
    Parquet run's file holds the CSV run's rows; compare reads both."""
    for fmt in ("csv", "parquet"):
        proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "simulate", "--stop-time", "40", "--fmu-dir",
                               str(fmu_dir), "--out", str(tmp_path / fmt), "--format", fmt, "--no-plots"],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
    csv, parquet = read_csv(tmp_path / "csv" / "results.csv"), read_results(tmp_path / "parquet" / "results.parquet")
    assert list(csv) == list(parquet) and list(csv)[0] == "time"
    assert all(np.array_equal(csv[c], parquet[c], equal_nan=True) for c in csv)
    for fmt in ("csv", "parquet"):
        summary = json.loads((tmp_path / fmt / "summary.json").read_text())
        assert summary["results_file"] == f"results.{fmt}" and summary["results_format"] == fmt
        assert find_results(tmp_path / fmt) == tmp_path / fmt / f"results.{fmt}"
        assert summary["rows"] == len(csv["time"]) == 801
        figures = summarize_loop(csv, dead_band=math.radians(summary["controller"]["k_db_deg"]),
                                 after=summary["steady_after_s"])
        assert json.dumps(summary["metrics"]) == json.dumps(figures)
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "compare", str(tmp_path / "csv"),
                           str(tmp_path / "parquet"), "--out", str(tmp_path / "cmp")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    diffs = (tmp_path / "cmp" / "differences.csv").read_text().splitlines()
    assert len(diffs) > 10 and all(",0.0," in line for line in diffs[1:])


@pytest.fixture(scope="module")
def plant_only_ssp(tmp_path_factory) -> Path:
    """The C plant alone (cheap per step, 31 columns) as an SSP: the generic summary and plots."""
    name = "airbearing_foreign_build_c_plant"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "foreign" / "build_c_plant.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    folder = tmp_path_factory.mktemp("plant_only")
    fmu = sys.modules[name].build_c_plant(folder)
    from orchestrator.master import SimulationOptions, System
    from orchestrator.ssp import write_ssp

    system = System()
    system.add_component("plant", fmu)
    return write_ssp(system, folder / "plant.ssp", SimulationOptions(stop_time=10.0, step=0.05))


@pytest.mark.integration
@pytest.mark.parametrize("fmt,short", [("csv", 300.0), ("parquet", 450.0)])
def test_a_run_four_times_longer_peaks_within_a_few_mib(fmt, short, plant_only_ssp, tmp_path):
    """Recorder, streamed summary, decimated plots and the results file in bounded memory: 4x the rows
    (6 000 -> 24 000 rows of 32 columns at 0.05 s for CSV; 9 000 -> 36 000 for Parquet, past one row
    group) may not raise the peak by more than 2 MiB (measured: under 0.5 MiB; keeping the rows in the
    recorder alone adds about 5 MiB, and everything in memory, as before, about 28 MiB)."""
    peaks = {}
    for stop in (short, 4 * short):
        out = tmp_path / f"{fmt}{stop:g}"
        peaks[stop] = _peak_mib(["simulate", plant_only_ssp, "--stop-time", stop, "--format", fmt, "--out", out],
                                tmp_path)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["rows"] == round(stop / 0.05) + 1 and summary["plots"] == ["outputs_plant.png"]
    assert peaks[4 * short] - peaks[short] < 2.0, peaks


def test_simulate_without_keeping_rows_gives_them_to_the_file_and_the_sinks(tmp_path):
    """keep_rows=False: no rows in memory, every row in the file and, in order, to each sink."""
    from orchestrator.master import SimulationOptions, System, simulate

    class Collect:
        def __init__(self) -> None:
            self.chunks: list = []

        def add(self, columns) -> None:
            self.chunks.append({k: np.array(v) for k, v in columns.items()})

    n = 10_000
    t = np.arange(n) * 0.1
    system = System()
    system.add_table("sig", t, {"a": np.sin(t), "b": np.cos(t) * 1e-7})
    sink = Collect()
    for fmt, process in (("csv", False), ("csv", True), ("parquet", False)):
        path = tmp_path / f"r{process}.{fmt}"
        sink.chunks.clear()
        result = simulate(system, SimulationOptions(stop_time=999.9, step=0.1), csv_path=path, sinks=[sink],
                          keep_rows=False, writer_process=process)
        assert len(result.data) == 0 and result.rows == n
        assert max(len(c["time"]) for c in sink.chunks) == 200  # options.flush_every
        streamed = {k: np.concatenate([c[k] for c in sink.chunks]) for k in sink.chunks[0]}
        back = read_results(path)
        assert list(back) == ["time", "sig.a", "sig.b"]
        for k in back:
            assert np.array_equal(back[k], streamed[k])
        np.testing.assert_array_equal(back["sig.a"], np.sin(t))
    assert (tmp_path / "rTrue.csv").read_bytes() == (tmp_path / "rFalse.csv").read_bytes()
