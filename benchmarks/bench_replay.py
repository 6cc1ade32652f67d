"""Time the bench replay: a 200-s recording at 285.7 Hz through the player and estimator FMUs.

Run: ``.venv/bin/python benchmarks/bench_replay.py [RECORDING]``. Without an argument it
replays BROAD trial 01 (199.3 s, 56 940 samples; Laidig et al. 2021, CC BY 4.0) if present,
else a synthetic recording of 200 s at 2000/7 Hz (57 001 samples) from our own model. Prints
the replay time (master + player and estimator FMUs with the bench's defaults: FKEqb, vectors,
heading, gated, field-deviation weighting; the bench's recorded columns; instantiation
included), the whole ``run_bench`` time (reading, self-alignment, replay, errors, results.csv;
no plots), and the core alone on the same data. Best of 3 (the machine is shared). The
target is the replay under 5 s.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

from fmus.player.recording import read_recording, write_recording_csv
from orchestrator.bench import BenchOptions, align_recording, run_bench, run_core, synthesize_recording

BROAD_01 = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "broad" / \
    "01_undisturbed_slow_rotation_A.mat"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as tmp:
        if argv:
            path = Path(argv[0])
        elif BROAD_01.is_file():
            path = BROAD_01
        else:
            path = write_recording_csv(Path(tmp) / "synthetic.csv",
                                       synthesize_recording(duration_s=200.0, still_s=10.0, seed=0))
        options = BenchOptions()  # the bench command's defaults
        rec = read_recording(path)
        al, _ = align_recording(rec, options)
        core = math.inf
        for _ in range(3):
            start = time.perf_counter()
            run_core(rec, options, al)
            core = min(core, time.perf_counter() - start)
        # build the FMUs first so that the figure is the replay, not the build
        from fmus.build import ensure_built
        ensure_built(Path(tmp) / "fmus", components=("player", "estimator"))
        best = None
        for _ in range(3):
            out = run_bench(path, Path(tmp) / "out", options, fmu_dir=Path(tmp) / "fmus", plots=False)
            s = out.summary
            if best is None or s["replay_wall_time_s"] < best["replay_wall_time_s"]:
                best = s
    n = best["samples"]
    print(f"{path.name}: {n} samples, {best['timing']['duration_s']:.1f} s at {best['timing']['sample_rate_hz']:.1f} Hz")
    print(f"  replay (master, player + AttitudeEKF FMUs, {options.variant} {options.measurement} "
          f"{options.mag_mode} {options.tuning}): {best['replay_wall_time_s']:.2f} s "
          f"({best['replay_wall_time_s'] / n * 1e6:.0f} us/sample), best of 3")
    print(f"  whole bench run (read, align, replay, errors, results.csv): {best['total_wall_time_s']:.2f} s")
    print(f"  core alone (no FMI): {core:.2f} s ({core / n * 1e6:.0f} us/sample)")
    print(f"  target: replay < 5 s: {'met' if best['replay_wall_time_s'] < 5.0 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
