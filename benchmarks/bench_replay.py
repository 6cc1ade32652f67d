"""Time the bench replay: a 200-s recording at 285.7 Hz through the estimator FMU, fed two ways.

Run: ``.venv/bin/python benchmarks/bench_replay.py [RECORDING]``. Without an argument it
replays BROAD trial 01 (199.3 s, 56 940 samples; Laidig et al. 2021, CC BY 4.0) if present,
else a synthetic recording of 200 s at 2000/7 Hz (57 001 samples) from our own model. Prints
the replay time (master + estimator FMU with the bench's defaults: the MEKF, vectors, heading,
the broad preset, field-deviation weighting; the bench's recorded columns; instantiation included), fed
by the master's signal table (the default) and by the RecordingPlayer FMU, the whole
``run_bench`` time (reading, self-alignment, replay, errors, results.csv;
no plots), and the core alone on the same data; and beside them the bench default before issue
#19 (FKEqb, vectors, the gated preset, the field weighting 2 / 500: what "still under 5 s" was
said of), replayed the same way on the same machine. Best of 3, interleaved (the machine is
shared). The target is the replay under 5 s.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from fmus.player.recording import read_recording, write_recording_csv
from orchestrator.bench import BenchOptions, align_recording, run_bench, run_core

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from synthetic_recording import synthesize_recording  # noqa: E402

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
        # the bench command's defaults, but the gyro timing the player FMU can replay (``end``, BROAD's, is
        # a shift of the gyro column that only the signal table makes): the same arithmetic per sample
        options = BenchOptions(gyro_timing="start")
        before = BenchOptions("FKEqb", "vectors", "gated", mag_dev_weight=2.0, mag_dev_samples=500.0,
                              gyro_timing="start", heading_decoupled=False, acc_lp_samples=1.0,
                              acc_lp_filter="direction", rest_rate=0.0)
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
        best = {}
        for _ in range(3):  # interleaved, so that both sources see the same machine
            for key, run_options in (("table", replace(options, source="table")),
                                     ("fmu", replace(options, source="fmu")),
                                     ("before", replace(before, source="table"))):
                out = run_bench(path, Path(tmp) / "out", run_options, fmu_dir=Path(tmp) / "fmus", plots=False)
                s = out.summary
                if key not in best or s["replay_wall_time_s"] < best[key]["replay_wall_time_s"]:
                    best[key] = s
    first = best["table"]
    n = first["samples"]
    print(f"{path.name}: {n} samples, {first['timing']['duration_s']:.1f} s at {first['timing']['sample_rate_hz']:.1f} Hz; "
          f"estimator {options.variant} {options.measurement} {options.mag_mode} {options.tuning}; best of 3")
    for source, label in (("table", "signal table -> AttitudeEKF FMU (the bench default)"),
                          ("fmu", "RecordingPlayer FMU -> AttitudeEKF FMU")):
        b = best[source]
        print(f"  replay, {label}: {b['replay_wall_time_s']:.2f} s ({b['replay_wall_time_s'] / n * 1e6:.0f} us/sample); "
              f"whole bench run (read, align, replay, errors, results.csv) {b['total_wall_time_s']:.2f} s")
    print(f"  core alone (no FMI): {core:.2f} s ({core / n * 1e6:.0f} us/sample)")
    b = best["before"]
    print(f"  the bench default before #19 ({before.variant} {before.measurement} {before.tuning}, field weighting), "
          f"signal table: replay {b['replay_wall_time_s']:.2f} s ({b['replay_wall_time_s'] / n * 1e6:.0f} us/sample) "
          "on this machine")
    print(f"  target: replay < 5 s: {'met' if first['replay_wall_time_s'] < 5.0 else 'NOT met'} (default); "
          f"{'met' if best['fmu']['replay_wall_time_s'] < 5.0 else 'NOT met'} (player FMU)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
