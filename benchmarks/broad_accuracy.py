"""Accuracy on the BROAD trials: our filters beside causal VQF, the ``ahrs`` Madgwick and EKF (issue #19).

Run: ``.venv/bin/python benchmarks/broad_accuracy.py [--data DIR] [--cache FILE] [--tune [--jobs N]]
[--plot PNG] [--without-ahrs]``.

Prints a Markdown table of total / heading / inclination RMSE (deg) per trial and filter over
every ``*.mat`` trial of ``--data`` (21 at hand), with BROAD's measures over the movement
samples and no heading offset removed, for any filter. Our filters and the ``ahrs`` filters
start from the same self-alignment (still interval at the start of each trial); VQF from
its own initialisation. Rows:

- FKEq (``accmag``, document tuning); FKEqb (``vectors`` heading, document tuning) and the
  bench default before issue #19 (FKEqb ``vectors`` heading, ``gated``, field weighting 2/500);
- MEKF (``vectors`` heading) with the document tuning, the previous tuned set
  :data:`PREVIOUS_TUNED`, and the one tuned set :data:`MEKF_TUNED` chosen on all 21 trials
  (``--tune``), which is the bench default (:class:`orchestrator.bench.BenchOptions`);
- causal VQF (``VQF(Ts).updateBatch``, default parameters; Laidig and Seel 2023);
- ahrs Madgwick, gain 0.041 (its MARG default); ahrs EKF with its default noises.

``--tune`` runs the leave-trials-out selection: every candidate of :func:`candidates` is
scored on all trials once (cached), the trials are split into three folds of seven
(:func:`folds`: the sorted trial list dealt round-robin, so that each fold holds slow,
fast, translation and disturbed trials), each fold's parameters are the candidate with the
lowest mean total RMSE on the other fourteen, and the held-out scores (each trial scored
with the parameters chosen without it) are compared with VQF's: the goal of issue #19 is a
mean held-out total RMSE below VQF's over the 21 trials, and below VQF on at least 17.
Then the candidate best on all 21 is printed (the bench default if the goal is met).

``--jobs N`` scores the candidates (and VQF) not in the cache yet in ``N`` processes before the
selection (the same scores: each run depends on its trial and parameters only).

``--cache`` keeps every (filter, trial) score in a JSON file, so that a table or a search
can be resumed (the comparison filters take minutes: ahrs' filters are pure Python).

Our filters run through the core's public loop (:func:`orchestrator.bench.run_core`), which
tests/test_bench.py shows to equal the FMU bit for bit; ``airbearing bench`` runs the FMUs.

Data: BROAD (D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD - A Benchmark for Robust
Inertial Orientation Estimation", Data 6(7):72, 2021, doi:10.3390/data6070072), CC BY 4.0.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from fmus.errors import AirbearingError
from fmus.player.recording import ours_to_reference_quaternion, read_recording
from orchestrator.bench import BROAD_CITATION, BenchOptions, align_recording, error_rmse, run_core

sys.path.insert(0, str(Path(__file__).resolve().parent))
from comparison_filters import run_ahrs_ekf, run_madgwick, run_vqf  # noqa: E402

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "broad"

#: VQF's row (and cache label)
VQF_LABEL = "VQF, causal, default parameters"

#: Madgwick's gain: ahrs' MARG default (the best of the ladder 0.005-0.08 on the first three trials)
MADGWICK_GAIN = 0.041

#: no field weighting (BenchOptions' default is the ``gated`` preset's weighting)
UNWEIGHTED = dict(mag_dev_weight=0.0, mag_dev_samples=1.0)

#: the rows kept as they were before this round of issue #19 (BenchOptions' defaults changed since): the gyro
#: sample stamped t_k drives [t_k, t_k+1), no low-pass of the accelerometer, the heading's Kalman gain
START = dict(gyro_timing="start", heading_decoupled=False, acc_lp_samples=1.0, acc_lp_filter="direction",
             rest_rate=0.0, mag_gate_norm=0.0)

#: The base of the MEKF's candidates: the bench default's choices (vectors, heading, gated sigmas, field weighting)
MEKF_BASE = dict(variant="MEKF", measurement="vectors", mag_mode="heading", tuning="gated",
                 mag_dev_weight=2.0, mag_dev_samples=500.0, mag_gate_norm=0.0)

#: the magnetic-disturbance gate's time limit: 60 s at BROAD's 2000/7 Hz (VQF's magMaxRejectionTime)
GATE_SAMPLES = 17143.0

#: The tuned set before the strapdown low-pass and the gyro timing (the estimator's own: START)
PREVIOUS_TUNED = dict(MEKF_BASE, heading_decoupled=True, acc_lp_samples=285.0, acc_lp_filter="direction",
                      R_sigma=(0.01, 0.01, 0.03), acc_norm_weight=1.0, gyro_timing="start", rest_rate=0.0)

#: The MEKF's one parameter set chosen on all 21 trials by ``--tune`` (the best candidate; docs/bench.md)
MEKF_TUNED = dict(MEKF_BASE, heading_decoupled=True, gyro_timing="end", acc_lp_filter="strapdown",
                  acc_lp_samples=571.0, R_sigma=(0.003, 0.003, 0.1), rest_rate=0.02,
                  P0_sigma=(0.0, 0.0, 0.0, 0.0, 5e-4, 5e-4, 5e-4), Q_sigma=(0.0, 0.0, 0.0, 1e-7, 1e-7, 1e-7))

#: That set with the magnetic-disturbance gate instead of the field weighting: the best candidate of ``--tune`` on
#: all 21 trials, but not the default: chosen leave-trials-out, the gate's candidates made the held-out scores worse
GATED_TUNED = dict(MEKF_TUNED, mag_dev_weight=0.0, mag_gate_norm=0.15, mag_gate_samples=GATE_SAMPLES)


def trial_names(data: Path) -> list[str]:
    """The BROAD trials of ``data`` (``*.mat``), sorted."""
    return sorted(p.stem for p in Path(data).glob("*.mat"))


def load(data: Path, names=None) -> list[tuple]:
    """``(name, recording, alignment, q_true)`` per trial (``q_true`` in the recording's convention)."""
    out = []
    for name in names if names is not None else trial_names(data):
        rec = read_recording(Path(data) / f"{name}.mat")
        al, _ = align_recording(rec, BenchOptions())
        out.append((name, rec, al, ours_to_reference_quaternion(rec.q_ref, rec.frame, rec.quaternion)))
    return out


def score(trial, q, ours: bool = True) -> tuple[float, float, float]:
    """Total, heading, inclination RMSE (deg) of a run: ``q`` in our convention, or the recording's."""
    name, rec, al, q_true = trial
    q_rec = ours_to_reference_quaternion(q, rec.frame, rec.quaternion) if ours else q
    s = error_rmse(q_rec, q_true, rec.movement)
    return (s["total_rmse_deg"], s["heading_rmse_deg"], s["inclination_rmse_deg"])


def ours(options: BenchOptions, **sigmas):
    return lambda trial: score(trial, run_core(trial[1], options, trial[2], **sigmas))


def rows() -> list[tuple[str, callable]]:
    """The table's filters: (label, trial -> (total, heading, inclination))."""
    return [
        ("FKEq accmag, document", ours(BenchOptions("FKEq", "accmag", "document", **UNWEIGHTED, **START))),
        ("FKEqb vectors heading, document", ours(BenchOptions("FKEqb", "vectors", "document", **UNWEIGHTED, **START))),
        ("FKEqb vectors heading, gated, field weighting 2/500 (bench default before #19)",
         ours(BenchOptions("FKEqb", "vectors", "gated", mag_dev_weight=2.0, mag_dev_samples=500.0, **START))),
        ("MEKF vectors heading, document", ours(BenchOptions("MEKF", "vectors", "document", **UNWEIGHTED, **START))),
        ("MEKF, previous tuned set (PREVIOUS_TUNED)", _run_candidate(PREVIOUS_TUNED)),
        ("MEKF, the tuned set (MEKF_TUNED, the bench default)", _run_candidate(MEKF_TUNED)),
        ("MEKF, the tuned set with the disturbance gate (GATED_TUNED, not the default)", _run_candidate(GATED_TUNED)),
        ("VQF, causal, default parameters", lambda t: score(t, run_vqf(t[1]), ours=False)),
        (f"ahrs Madgwick, gain {MADGWICK_GAIN:g}", lambda t: score(t, run_madgwick(t[1], t[2], MADGWICK_GAIN))),
        ("ahrs EKF, default noises", lambda t: score(t, run_ahrs_ekf(t[1], t[2]))),
    ]


class CacheError(AirbearingError, ValueError):
    """A ``--cache`` file that cannot hold the scores."""


class Cache:
    """(label, trial) -> (total, heading, inclination), kept in a JSON file if one is given."""

    def __init__(self, path: Path | None) -> None:
        self.path = Path(path) if path else None
        if self.path is not None and self.path.is_dir():
            raise CacheError(f"--cache {self.path} is a folder: name a JSON file (made if missing)")
        try:
            self.data: dict = json.loads(self.path.read_text()) if self.path and self.path.is_file() else {}
        except (ValueError, UnicodeDecodeError):
            self.data = None
        if not isinstance(self.data, dict):
            raise CacheError(f"--cache {self.path} is not a score cache (a JSON object of this script's): "
                             "name another file, or delete it to start anew")

    def get(self, label: str, trial, run) -> tuple:
        key = trial[0]
        row = self.data.setdefault(label, {})
        if key not in row:
            row[key] = list(run(trial))
            if self.path:
                self.path.write_text(json.dumps(self.data, indent=1))
        return tuple(row[key])

    def put(self, label: str, key: str, value) -> None:
        """Keep a score computed elsewhere (:func:`prefetch`)."""
        self.data.setdefault(label, {})[key] = list(value)
        if self.path:
            self.path.write_text(json.dumps(self.data, indent=1))


def table(trials, cache: Cache, labels=None) -> str:
    """Markdown table: one row per trial, one column per filter (total / heading / inclination)."""
    filters = [(label, run) for label, run in rows() if labels is None or label in labels]
    lines = ["| trial | " + " | ".join(label for label, _ in filters) + " |",
             "|---|" + "---|" * len(filters)]
    totals = {label: [] for label, _ in filters}
    for trial in trials:
        cells = []
        for label, run in filters:
            s = cache.get(label, trial, run)
            totals[label].append(s[0])
            cells.append(f"{s[0]:.2f} / {s[1]:.2f} / {s[2]:.2f}")
        lines.append(f"| {trial[0]} | " + " | ".join(cells) + " |")
        print(lines[-1], file=sys.stderr, flush=True)
    lines.append("| **mean total** | " + " | ".join(f"**{np.mean(totals[label]):.2f}**" for label, _ in filters) + " |")
    vqf = totals.get("VQF, causal, default parameters")
    if vqf is not None:
        lines.append(f"| trials below VQF's total (of {len(vqf)}) | " + " | ".join(
            "-" if label.startswith("VQF") else str(sum(a < b for a, b in zip(totals[label], vqf)))
            for label, _ in filters) + " |")
    return "\n".join(lines)


# -- leave-trials-out tuning ---------------------------------------------------------------------------------
def candidates() -> dict[str, dict]:
    """The MEKF parameter sets searched (label -> BenchOptions fields and sigmas): a small grid.

    Kept small (the machine is shared; each set is 21 replays). Every set has the decoupled
    heading and the gyro timing of BROAD (``gyro_timing = end``: the sample stamped ``t_k``
    drives the step that ends at ``t_k``, as VQF and the ``ahrs`` filters integrate it). The
    grid: the previous tuned set (the direction low-passed through the prior, the estimator's
    own gyro timing, for reference); the specific force low-passed in the strapdown frame
    (``acc_lp_filter = strapdown``, 2 or 3 s) with the accelerometer believed more
    (``R_acc = 0.003``); the magnetometer's heading sigma 0.03 or 0.1; the field reference
    followed over 10 s (``mag_ref_samples``) with the field weight 2 or 5; the accelerometer
    weight. (Probed on trials 01, 07, 15, 18, 28 and 30 and left out: a bias free to learn,
    without the rest detection, worse on the mean of all 21: 2.68 against 2.05 deg; with it and a
    smaller walk, the last two sets.) Then the chosen set with the disturbance gate instead of the
    weighting (:data:`GATE_GRID`), with the weighting's dead zone (:data:`DEADBAND_GRID`:
    ``mag_dev_deadband``, ``mag_dev_deadband_dip``, the weight and ``R_mag``), and with the soft
    innovation gate of the heading (:data:`INNOVATION_GRID`: ``mag_innovation_gate`` and ``R_mag``), and with
    the dead zone and the innovation gate together and a faster heading (:data:`ZONE_INNOVATION_GRID`).
    """
    base = dict(MEKF_BASE, heading_decoupled=True, rest_rate=0.0)  # explicit: BenchOptions' defaults are the chosen set
    sd = {"gyro_timing": "end", "acc_lp_filter": "strapdown", "acc_lp_samples": 857.0}
    grid = {
        "previous tuned set (direction low-pass 285, R_acc 0.01, acc weight 1)": dict(PREVIOUS_TUNED),
        "strapdown 3 s, R_acc 0.003, R_mag 0.03": {**sd, "R_sigma": (0.003, 0.003, 0.03)},
        "strapdown 3 s, R_acc 0.003, R_mag 0.1": {**sd, "R_sigma": (0.003, 0.003, 0.1)},
        "strapdown 2 s, R_acc 0.003, R_mag 0.1": {**sd, "acc_lp_samples": 571.0, "R_sigma": (0.003, 0.003, 0.1)},
        "strapdown 3 s, R_acc 0.003, R_mag 0.1, acc weight 1": {**sd, "R_sigma": (0.003, 0.003, 0.1),
                                                              "acc_norm_weight": 1.0},
        "strapdown 3 s, R_acc 0.003, R_mag 0.1, field reference 10 s": {**sd, "R_sigma": (0.003, 0.003, 0.1),
                                                                       "mag_ref_samples": 2857.0},
        "strapdown 3 s, R_acc 0.003, R_mag 0.1, field reference 10 s, field weight 5": {
            **sd, "R_sigma": (0.003, 0.003, 0.1), "mag_ref_samples": 2857.0, "mag_dev_weight": 5.0},
        "strapdown 2 s, R_acc 0.003, R_mag 0.1, rest detection 0.02 rad/s, bias 5e-4": {
            **sd, "acc_lp_samples": 571.0, "R_sigma": (0.003, 0.003, 0.1), "rest_rate": 0.02,
            "P0_sigma": (0.0, 0.0, 0.0, 0.0, 5e-4, 5e-4, 5e-4), "Q_sigma": (0.0, 0.0, 0.0, 1e-7, 1e-7, 1e-7)},
        "strapdown 2 s, R_acc 0.003, R_mag 0.1, rest detection 0.01 rad/s, bias 2e-4": {
            **sd, "acc_lp_samples": 571.0, "R_sigma": (0.003, 0.003, 0.1), "rest_rate": 0.01,
            "P0_sigma": (0.0, 0.0, 0.0, 0.0, 2e-4, 2e-4, 2e-4), "Q_sigma": (0.0, 0.0, 0.0, 1e-8, 1e-8, 1e-8)},
        "strapdown 2 s, R_acc 0.003, R_mag 0.1, rest detection 0.02 rad/s, bias 5e-4, no field weighting": {
            **sd, "acc_lp_samples": 571.0, "R_sigma": (0.003, 0.003, 0.1), "rest_rate": 0.02,
            "P0_sigma": (0.0, 0.0, 0.0, 0.0, 5e-4, 5e-4, 5e-4), "Q_sigma": (0.0, 0.0, 0.0, 1e-7, 1e-7, 1e-7),
            "mag_dev_weight": 0.0, "mag_dev_samples": 1.0},
    }
    # the magnetic-disturbance gate (mag_gate_*, as VQF rejects a disturbed field) instead of the field weighting,
    # on the chosen set: the magnetometer believed fully (R_mag) while the field's magnitude is within the gate
    # of the reference's and its dip within 10 deg, rejected while it is not, for at most 60 s
    chosen = grid["strapdown 2 s, R_acc 0.003, R_mag 0.1, rest detection 0.02 rad/s, bias 5e-4"]
    gate = {"mag_dev_weight": 0.0, "mag_gate_samples": GATE_SAMPLES}
    for norm, r_mag, samples in GATE_GRID:
        label = (f"strapdown 2 s, rest detection 0.02 rad/s, bias 5e-4, gate {norm:g} / 10 deg / 60 s"
                 f"{f' (averaged over {samples:g})' if samples != 500.0 else ''}, R_mag {r_mag:g}")
        grid[label] = {**chosen, **gate, "mag_gate_norm": norm, "mag_dev_samples": samples,
                       "R_sigma": (0.003, 0.003, r_mag)}
    # the dead zone of the field weighting (mag_dev_deadband, mag_dev_deadband_dip) on the chosen set: a field a
    # few percent off the still start's (the motion area of 04 and 08: 4-5 % stronger, 2 deg shallower) is
    # believed as without the weighting, a larger deviation (a magnet; the motion area of 10: 8 %, 3.5-4 deg) not
    def zone(weight, band, dip_deg, r_mag, g=0.0):  # the zone's set, and with the innovation gate (g > 0)
        label = (f"strapdown 2 s, rest detection 0.02 rad/s, bias 5e-4, field weighting {weight:g} beyond "
                 f"{band * 100:g} % / {dip_deg:g} deg, R_mag {r_mag:g}{f', innovation gate {g:g} sigmas' if g else ''}")
        grid[label] = {**chosen, "mag_dev_weight": float(weight), "mag_dev_deadband": band,
                       "mag_dev_deadband_dip": math.radians(dip_deg), "R_sigma": (0.003, 0.003, r_mag),
                       **({"mag_innovation_gate": float(g)} if g else {})}

    for entry in DEADBAND_GRID:
        zone(*entry)
    # the soft innovation gate of the heading (mag_innovation_gate, sigmas) on the chosen set, the field weighting
    # kept: a heading residual beyond the gate is believed less, so that the magnetometer can be believed more
    # (R_mag below the chosen 0.1: a faster heading) where the field is undisturbed
    for g, r_mag in INNOVATION_GRID:
        label = (f"strapdown 2 s, rest detection 0.02 rad/s, bias 5e-4, field weighting 2, innovation gate {g:g} "
                 f"sigmas, R_mag {r_mag:g}")
        grid[label] = {**chosen, "mag_innovation_gate": float(g), "R_sigma": (0.003, 0.003, r_mag)}
    # the dead zone and the innovation gate together with a faster heading (the sixth round): the zone believes
    # the few-percent fields of 04 and 08 as without the weighting, the gate holds what the zone lets through
    for entry in ZONE_INNOVATION_GRID:
        zone(*entry)
    return {label: {**base, **extra} for label, extra in grid.items()}


#: the dead zone's candidates: (mag_dev_weight, mag_dev_deadband, mag_dev_deadband_dip in deg, R_mag)
DEADBAND_GRID = ((2.0, 0.06, 3.0, 0.1), (2.0, 0.06, 3.0, 0.07), (5.0, 0.06, 3.0, 0.07), (2.0, 0.04, 2.0, 0.1),
                 (10.0, 0.06, 3.0, 0.1))

#: the innovation gate's candidates: (mag_innovation_gate in sigmas, R_mag)
INNOVATION_GRID = ((3.0, 0.05), (3.0, 0.03), (4.0, 0.05), (2.5, 0.03), (3.0, 0.02))

#: the sixth round's candidates, the dead zone and the innovation gate together: (mag_dev_weight,
#: mag_dev_deadband, mag_dev_deadband_dip in deg, R_mag, mag_innovation_gate in sigmas; 0 = no gate)
ZONE_INNOVATION_GRID = ((2.0, 0.06, 3.0, 0.05, 0.0), (2.0, 0.06, 3.0, 0.03, 0.0), (2.0, 0.06, 3.0, 0.05, 3.0),
                        (2.0, 0.06, 3.0, 0.03, 3.0), (5.0, 0.06, 3.0, 0.03, 3.0), (10.0, 0.06, 3.0, 0.03, 3.0),
                        (5.0, 0.04, 2.0, 0.03, 3.0), (10.0, 0.06, 3.0, 0.05, 0.0), (10.0, 0.04, 2.0, 0.03, 3.0),
                        (5.0, 0.03, 1.5, 0.03, 3.0), (5.0, 0.04, 2.0, 0.05, 3.0), (5.0, 0.04, 2.0, 0.02, 3.0),
                        (5.0, 0.04, 2.0, 0.03, 2.5), (5.0, 0.04, 2.0, 0.07, 3.0))

#: the gate's candidates: (mag_gate_norm, R_mag, mag_dev_samples: the averaging of the deviations)
GATE_GRID = ((0.15, 0.1, 500.0), (0.15, 0.07, 500.0), (0.15, 0.05, 500.0), (0.2, 0.07, 500.0), (0.15, 0.07, 15.0),
             (0.15, 0.15, 500.0), (0.15, 0.125, 500.0))


def _run_candidate(fields: dict):
    fields = dict(fields)
    sigmas = {name: tuple(fields.pop(name)) for name in ("R_sigma", "Q_sigma", "P0_sigma") if name in fields}
    return ours(BenchOptions(**fields), **sigmas)


def folds(names: list[str], k: int = 3) -> list[list[str]]:
    """The trials dealt round-robin into ``k`` folds (sorted order)."""
    return [names[i::k] for i in range(k)]


#: the trials a worker of :func:`prefetch` scores (set before the workers are forked)
_WORKER_TRIALS: list = []


def _score_in_worker(kind: str, name: str, index: int) -> list:
    run = _run_candidate(candidates()[name]) if kind == "candidate" else dict(rows())[name]
    return list(run(_WORKER_TRIALS[index]))


def prefetch(trials, cache: Cache, jobs: int, names=None) -> None:
    """Score VQF and the candidates on every trial not in ``cache`` yet, ``jobs`` at a time (processes).

    ``names``: the candidates (default all of :func:`candidates`, and VQF; given, those alone).
    The scores are those :func:`tune` would compute one by one (each run is a function of its
    trial and parameters only); the cache is written by this process as they arrive, with one
    line of progress each.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    work = [("candidate", name, f"MEKF candidate: {name}") for name in (candidates() if names is None else names)]
    if names is None:
        work.insert(0, ("row", VQF_LABEL, VQF_LABEL))
    todo = [(kind, name, label, i) for kind, name, label in work for i, t in enumerate(trials)
            if t[0] not in cache.data.get(label, {})]
    if not todo:
        return
    _WORKER_TRIALS[:] = trials
    with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("fork")) as pool:
        futures = {pool.submit(_score_in_worker, kind, name, i): (label, trials[i][0]) for kind, name, label, i in todo}
        for done, future in enumerate(as_completed(futures), start=1):
            label, trial = futures[future]
            cache.put(label, trial, future.result())
            print(f"  [{done}/{len(todo)}] {trial} {label}: total {future.result()[0]:.3f}", file=sys.stderr, flush=True)


def tune(trials, cache: Cache) -> dict:
    """Leave-trials-out selection (module docstring); returns the figures it prints."""
    names = [t[0] for t in trials]
    cands = candidates()
    totals = {}
    for label, fields in cands.items():
        run = _run_candidate(fields)
        totals[label] = {t[0]: cache.get(f"MEKF candidate: {label}", t, run)[0] for t in trials}
        print(f"  {label}: mean total {np.mean(list(totals[label].values())):.3f}", file=sys.stderr, flush=True)
    vqf = {t[0]: cache.get(VQF_LABEL, t, dict(rows())[VQF_LABEL])[0]
           for t in trials}
    held_out, chosen = {}, []
    for fold in folds(names):
        train = [n for n in names if n not in fold]
        best = min(cands, key=lambda c: np.mean([totals[c][n] for n in train]))
        chosen.append(best)
        for n in fold:
            held_out[n] = totals[best][n]
    wins = sum(held_out[n] < vqf[n] for n in names)
    mean_ours, mean_vqf = np.mean([held_out[n] for n in names]), np.mean([vqf[n] for n in names])
    best_all = min(cands, key=lambda c: np.mean(list(totals[c].values())))
    print("\n| trial | fold's choice | held-out total RMSE | VQF |\n|---|---|---|---|")
    for i, fold in enumerate(folds(names)):
        for n in fold:
            print(f"| {n} | {chosen[i]} | {held_out[n]:.2f} | {vqf[n]:.2f} |")
    print(f"\nheld-out mean total {mean_ours:.3f} deg vs VQF {mean_vqf:.3f}; below VQF on {wins} of {len(names)} "
          f"trials; goal (mean below VQF and >= 17 trials): {'MET' if mean_ours < mean_vqf and wins >= 17 else 'NOT met'}")
    print(f"best on all {len(names)}: {best_all} ({cands[best_all]}), mean total "
          f"{np.mean(list(totals[best_all].values())):.3f}")
    return {"held_out": held_out, "vqf": vqf, "chosen": chosen, "wins": wins, "best_all": best_all}


def plot(trials, cache: Cache, path: Path, labels) -> None:
    """Bar chart of the total RMSE per trial for the given rows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from orchestrator.plots import save_figure

    runs = dict(rows())
    x = np.arange(len(trials))
    width = 0.8 / len(labels)
    fig, ax = plt.subplots(figsize=(12, 4.5))
    for i, label in enumerate(labels):
        values = [cache.get(label, t, runs[label])[0] for t in trials]
        ax.bar(x + (i - (len(labels) - 1) / 2) * width, values, width, label=label)
    ax.set_xticks(x, [t[0][:2] for t in trials])
    ax.set_xlabel("BROAD trial")
    ax.set_ylabel("total RMSE [deg]")
    ax.set_yscale("log")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    means = ", ".join(f"{label.split(' (')[0]} {np.mean([cache.get(label, t, runs[label])[0] for t in trials]):.2f}"
                      for label in labels)
    ax.set_title(f"Total attitude RMSE per BROAD trial, {len(trials)} trials (BROAD's measure, no heading offset "
                 f"removed; benchmarks/broad_accuracy.py)\nmean total: {means} deg", fontsize=9)
    save_figure(fig, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="broad_accuracy.py", description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder of the BROAD .mat files")
    ap.add_argument("--cache", type=Path, default=None, help="JSON file keeping the per-trial scores")
    ap.add_argument("--tune", action="store_true", help="run the leave-trials-out selection instead of the table")
    ap.add_argument("--plot", type=Path, default=None, help="also write the bar chart of total RMSE")
    ap.add_argument("--without-ahrs", action="store_true",
                    help="leave the ahrs filters out of the table (pure Python: minutes per trial)")
    ap.add_argument("--jobs", type=int, default=1,
                    help="--tune: score the candidates in this many processes first (default 1: one by one)")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"--jobs {args.jobs}: give a number of processes >= 1")
    start = time.perf_counter()
    if not args.data.is_dir():
        ap.error(f"--data {args.data} is not a folder: name the folder of the BROAD trials' .mat files")
    names = trial_names(args.data)
    if not names or (args.tune and len(names) < 3):
        print(f"broad_accuracy.py: error: --data {args.data} holds {len(names)} .mat file(s): "
              f"{'--tune needs at least three (three folds)' if names else 'no BROAD trial'}; name the folder of "
              "BROAD's .mat trial files (Laidig et al. 2021, doi:10.3390/data6070072)", file=sys.stderr)
        return 1
    try:
        cache = Cache(args.cache)
        trials = load(args.data, names)
    except AirbearingError as exc:  # a file that is not a BROAD trial, a cache that is not one
        print(f"broad_accuracy.py: error: {exc}", file=sys.stderr)
        return 1
    if args.tune:
        if args.jobs > 1:
            prefetch(trials, cache, args.jobs)
        tune(trials, cache)
    else:
        labels = [label for label, _ in rows() if not (args.without_ahrs and label.startswith("ahrs"))]
        print(table(trials, cache, labels))
        print(f"\nRMSE in deg (total / heading / inclination) over the movement samples, BROAD's measures, no "
              f"heading offset removed. Data: {BROAD_CITATION}.")
        if args.plot:
            plot(trials, cache, args.plot, ["MEKF, the tuned set (MEKF_TUNED, the bench default)",
                                             "VQF, causal, default parameters",
                                             "MEKF, the tuned set with the disturbance gate (GATED_TUNED, not the "
                                             "default)", "MEKF, previous tuned set (PREVIOUS_TUNED)"])
    print(f"({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
