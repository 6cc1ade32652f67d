"""What writing the results, the summary and the plots costs, and the memory of a long run.

    python benchmarks/bench_results.py              # the cost per row of each part, on a 600 s run
    python benchmarks/bench_results.py --simulate   # + `airbearing simulate` end to end, marginal speed
    python benchmarks/bench_results.py --memory     # + the peak memory of a 10-hour simulated run

The parts are timed on the rows of a 600 s chapter-6 run (12 001 rows, fed in the
recorder's 200-row chunks): the CSV writer (``repr``-exact text) in the simulation's process and,
as the command line runs it, with the text formatted in a process of its own (the cost left
in the simulation's process, with the loop's 20 ms between two flushes), the Parquet writer, the
streamed summary (:class:`~orchestrator.summary.LoopSummary`), the plot decimation
(:class:`~orchestrator.plots.PlotData`) and the drawing of the eight plots. The end-to-end
figure is the marginal speed 540 s / (t(600 s) - t(60 s)) of ``airbearing simulate`` (best
of two), as ``benchmarks/bench_runtime.py --simulate`` prints it; the writer's share is its
time per row (in the simulation's process) over the marginal wall time per row. The memory figure is the peak resident
set (``ru_maxrss``, from a small process that starts the command) of ``airbearing simulate --stop-time 36000`` (720 000 steps at
0.05 s) against a 600 s run, for each results format. Nothing here is part of the tests.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

EXE = Path(sys.executable).parent / "airbearing"


#: runs a command and prints its exit status and peak resident memory in KiB. A child's peak counts
#: the pages of the process it was forked from (Linux carries the high-water mark across exec), so
#: the command is started from this small process, not from this benchmark's
_PEAK = ("import resource, subprocess, sys\n"
         "with open(sys.argv[1], 'wb') as log:\n"
         "    code = subprocess.run(sys.argv[2:], stdout=log, stderr=subprocess.STDOUT).returncode\n"
         "print(code, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n")


def _run(args: list) -> tuple[float, float]:
    """Wall time (s) and peak resident memory (MiB) of ``airbearing ARGS``."""
    with tempfile.TemporaryDirectory(prefix="bench_results_log_") as folder:
        log = Path(folder) / "log"  # a file, not a pipe: the progress bar would fill it and block the run
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-I", "-c", _PEAK, str(log), str(EXE), *map(str, args)],
                              capture_output=True, text=True)
        wall = time.perf_counter() - start
        code, kib = proc.stdout.split()
        if code != "0":
            raise SystemExit(f"bench_results: airbearing {' '.join(map(str, args))} failed: "
                             f"{log.read_text(errors='replace')[-1500:]}")
    return wall, int(kib) / 1024.0


def part_costs(tmp: Path) -> dict[str, float]:
    """Microseconds per row of each part, on a 600 s run's rows in 200-row chunks."""
    import math

    from orchestrator.plots import PlotData, plot_loop
    from orchestrator.results import CsvWriter, ParquetWriter, read_csv
    from orchestrator.summary import LoopSummary

    _run(["simulate", "--stop-time", "600", "--no-plots", "--out", tmp / "rows"])
    cols = read_csv(tmp / "rows" / "results.csv")
    names = list(cols)
    rows = np.column_stack([cols[c] for c in names])
    n = rows.shape[0]
    chunks = [(rows[i:i + 200], {c: rows[i:i + 200, j] for j, c in enumerate(names)}) for i in range(0, n, 200)]
    out = {}
    for label, make in (("CSV writer", lambda: CsvWriter(tmp / "w.csv", names)),
                        ("CSV, formatter process", lambda: CsvWriter(tmp / "p.csv", names, process=True)),
                        ("Parquet writer", lambda: ParquetWriter(tmp / "w.parquet", names))):
        best = math.inf
        for _ in range(3):
            writer = make()
            start = time.perf_counter()
            for block, _ in chunks:
                writer.write_rows(block)
                time.sleep(0.02)  # the loop's time between two flushes (the formatter keeps up, given a core)
            best = min(best, time.perf_counter() - start - 0.02 * len(chunks))
            writer.close()
        out[label] = best / n * 1e6
    for label, make in (("streamed summary", lambda: LoopSummary(math.radians(0.5))),
                        ("plot decimation", lambda: PlotData(0.0, 600.0))):
        best = math.inf
        for _ in range(3):
            start = time.perf_counter()
            sink = make()
            for _, columns in chunks:
                sink.add(columns)
            if isinstance(sink, LoopSummary):
                sink.result()
            best = min(best, time.perf_counter() - start)
        out[label] = best / n * 1e6
    data = PlotData(0.0, 600.0)
    for _, columns in chunks:
        data.add(columns)
    start = time.perf_counter()
    plot_loop(data, tmp / "plots", k_p=0.14, k_d=0.8, dead_band=math.radians(0.5), title="bench")
    out["drawing the plots (per run, s)"] = time.perf_counter() - start
    out["rows"] = n
    return out


def simulate_figures(tmp: Path, runs: int = 2) -> dict:
    """Best wall time of ``airbearing simulate`` for 60 s and 600 s, per format, with and without plots."""
    out = {}
    for fmt in ("csv", "parquet"):
        for plots in (False, True):
            times = []
            for stop in (60, 600):
                args = ["simulate", "--stop-time", stop, "--out", tmp / f"{fmt}{stop}", "--format", fmt]
                times.append(min(_run(args + ([] if plots else ["--no-plots"]))[0] for _ in range(runs)))
            out[(fmt, plots)] = tuple(times)
    return out


def memory_figures(tmp: Path, stop: float) -> dict:
    """Peak resident memory (MiB) and wall time of a 600 s run and of a ``stop``-second run, per format."""
    out = {}
    for fmt in ("csv", "parquet"):
        for t in (600.0, stop):
            wall, peak = _run(["simulate", "--stop-time", t, "--out", tmp / f"m{fmt}{t:g}", "--format", fmt])
            size = (tmp / f"m{fmt}{t:g}" / f"results.{fmt}").stat().st_size
            out[(fmt, t)] = (peak, wall, size)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--simulate", action="store_true", help="also time `airbearing simulate` end to end")
    parser.add_argument("--memory", action="store_true", help="also measure the peak memory of a long run")
    parser.add_argument("--stop-time", type=float, default=36000.0, help="the long run's stop time (default 10 h)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_results_") as folder:
        tmp = Path(folder)
        parts = part_costs(tmp)
        print(f"# cost per row of writing, summarising and plotting ({parts['rows']} rows of a 600 s run, "
              "200-row chunks, best of 3)")
        for key in ("CSV writer", "CSV, formatter process", "Parquet writer", "streamed summary",
                    "plot decimation"):
            print(f"{key:<24}{parts[key]:8.2f} us/row")
        print(f"drawing the 8 plots  {parts['drawing the plots (per run, s)']:.2f} s a run, whatever its length")
        if args.simulate:
            sim = simulate_figures(tmp)
            print("# `airbearing simulate` end to end (results, summary, plots), best of 2")
            for (fmt, plots), (t60, t600) in sim.items():
                per_row = (t600 - t60) / 10800 * 1e6
                writer = parts["CSV, formatter process" if fmt == "csv" else "Parquet writer"]
                print(f"{fmt:<8}{'with' if plots else 'without'} plots: 60 s in {t60:.2f} s, 600 s in {t600:.2f} s; "
                      f"marginal 540 s / (t600 - t60) = {540.0 / (t600 - t60):.0f} x real time (goal >= 600 x); "
                      f"writer {writer:.1f} of {per_row:.1f} us a row ({writer / per_row:.0%})")
        if args.memory:
            mem = memory_figures(tmp, args.stop_time)
            print(f"# peak resident memory of `airbearing simulate` (MiB), 600 s against {args.stop_time:g} s")
            for fmt in ("csv", "parquet"):
                (p0, w0, s0), (p1, w1, s1) = mem[(fmt, 600.0)], mem[(fmt, args.stop_time)]
                print(f"{fmt:<8} 600 s: {p0:.1f} MiB ({w0:.0f} s, file {s0 / 2**20:.1f} MiB); {args.stop_time:g} s: "
                      f"{p1:.1f} MiB ({w1:.0f} s, file {s1 / 2**20:.0f} MiB); difference {p1 - p0:+.1f} MiB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
