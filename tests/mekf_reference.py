"""Recorded runs of the MEKF (``tests/data/mekf_reference.csv.gz``): the same filter after a rewrite.

Each case is one run of the estimator core's public loop (update, propagate) with the MEKF; the
file keeps every ``STRIDE[case]``-th sample's quaternion ``x(t_k|t_k)`` and bias (every 50th of the
bench default, every 500th of the other BROAD cases, every 200th of the Euler cases: a small file),
and the final ``P``, the rest-update count and the sample count (JSON header). Floats as ``repr``
(exact). Recorded by ``python tests/mekf_reference.py``
(the code before the speed rewrite of issue #19 point 5; the commit is named in the commit
message that added the file).

Cases: BROAD trial 01 (56 940 samples; Laidig et al. 2021, CC BY 4.0) through the bench's core loop
(:func:`orchestrator.bench.run_core`'s inputs and parameters) with ``BenchOptions()`` (heading-only
magnetometer, decoupled heading gain, strapdown Butterworth, field-deviation weighting, rest
detection) and variations of it: the short form, the full magnetometer (both forms), the coupled
heading gain, the Markov bias model with the gyro scale-factor noise, the disturbance gate, no rest
detection. And the Euler measurement (``document`` tuning, Joseph and short form, the ``step`` noise
with the Markov bias) on the 20 000-sample truth scenario of ``benchmarks/bench_estimator.py``.
"""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

PATH = Path(__file__).parent / "data" / "mekf_reference.csv.gz"
BROAD_01 = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad" / "01_undisturbed_slow_rotation_A.mat"

#: BROAD cases: name -> (BenchOptions overrides, estimator parameter overrides)
BROAD_CASES = {
    "broad_default": ({}, {}),
    "broad_short": ({}, {"joseph": 0}),
    "broad_full": ({"mag_mode": "full"}, {}),
    "broad_full_short": ({"mag_mode": "full"}, {"joseph": 0}),
    "broad_coupled": ({"heading_decoupled": False}, {}),
    "broad_markov_scale": ({"bias_model": "markov", "bias_tau": 300.0, "gyro_scale_sigma": 0.003}, {}),
    "broad_gate": ({"mag_dev_weight": 0.0, "mag_gate_norm": 0.15, "mag_gate_samples": 17143.0}, {}),
    "broad_no_rest": ({"rest_rate": 0.0}, {}),
}
#: Euler cases: name -> FilterConfig.from_tuning keyword arguments (MEKF, document tuning)
EULER_CASES = {
    "euler_joseph": {"q_noise": "density", "joseph": True},
    "euler_short": {"q_noise": "density", "joseph": False},
    "euler_step_markov": {"q_noise": "step", "joseph": True, "bias_model": "markov", "bias_tau": 200.0},
}
CASES = list(BROAD_CASES) + list(EULER_CASES)
STRIDE = {name: 50 if name == "broad_default" else 500 if name in BROAD_CASES else 200 for name in CASES}


def run_broad(name: str):
    """``(q (N, 4), b (N, 3), P, rest_updates)`` of a BROAD case."""
    from fmus.estimator.core import Sample
    from fmus.estimator.slave import estimator_from_parameters, parameter_starts
    from fmus.player.recording import read_recording
    from orchestrator.bench import BenchOptions, align_recording, estimator_parameters, fed_gyro

    bench_over, param_over = BROAD_CASES[name]
    rec = read_recording(BROAD_01)
    options = replace(BenchOptions(), **bench_over)
    al, _ = align_recording(rec, options)
    est = estimator_from_parameters({**parameter_starts(), **estimator_parameters(rec, options, al), **param_over})
    h = rec.timing()["period_s"]
    t0 = float(rec.time[0])
    gyro, acc, mag = fed_gyro(rec, options).tolist(), rec.acc.tolist(), rec.mag.tolist()
    n = len(rec)
    q, b = np.empty((n, 4)), np.empty((n, 3))
    for k in range(n):
        out = est.step(Sample(gyro[k], None, acc[k], mag[k]), h, t0 + k * h)
        q[k], b[k] = out.q, out.b
    return q, b, est.filter.P.copy(), est.filter.rest_updates


def run_euler(name: str):
    """``(q, b, P, rest_updates)`` of an Euler case (the truth scenario of benchmarks/bench_estimator.py)."""
    from fmus.estimator.core import AttitudeEstimator, Sample
    from fmus.estimator.ekf import FilterConfig
    from fmus.estimator.truth import TruthScenario, simulate_truth

    n, dt = 20_000, 0.05
    truth = simulate_truth(TruthScenario(euler0=tuple(np.radians([-50.0, 28.0, 40.0])), rate=(0.01, -0.02, 0.03),
                                         duration=(n - 1) * dt), np.random.default_rng(0))
    kw = dict(EULER_CASES[name])
    config = FilterConfig.from_tuning("MEKF", "document", kw.pop("q_noise"), **kw)
    est = AttitudeEstimator(config, q0=truth.q[0])
    gyro, meas = truth.gyro.tolist(), truth.meas.tolist()
    q, b = np.empty((n, 4)), np.empty((n, 3))
    for k in range(n):
        out = est.step(Sample(tuple(gyro[k]), tuple(meas[k])), dt, k * dt)
        q[k], b[k] = out.q, out.b
    return q, b, est.filter.P.copy(), est.filter.rest_updates


def run_case(name: str):
    return run_broad(name) if name in BROAD_CASES else run_euler(name)


def record(path: Path = PATH) -> None:
    meta, lines = {"cases": {}}, ["case,k,q1,q2,q3,q4,b1,b2,b3"]
    for name in CASES:
        q, b, P, rest = run_case(name)
        meta["cases"][name] = {"samples": len(q), "stride": STRIDE[name], "rest_updates": rest,
                               "P": [repr(float(v)) for v in P.ravel()]}
        for k in range(0, len(q), STRIDE[name]):
            lines.append(",".join([name, str(k)] + [repr(float(v)) for v in (*q[k], *b[k])]))
        print(f"{name}: {len(q)} samples, {rest} rest updates")
    with gzip.open(path, "wt") as fh:
        fh.write("# " + json.dumps(meta) + "\n" + "\n".join(lines) + "\n")


def read(path: Path = PATH) -> dict:
    """name -> ``{"k", "q", "b", "P", "rest_updates", "samples"}`` of the recorded file."""
    with gzip.open(path, "rt") as fh:
        meta = json.loads(fh.readline()[2:])
        rows = [line.rstrip("\n").split(",") for line in fh][1:]
    out = {}
    for name, info in meta["cases"].items():
        mine = [r for r in rows if r[0] == name]
        values = np.array([[float(v) for v in r[2:]] for r in mine])
        out[name] = {"k": np.array([int(r[1]) for r in mine]), "q": values[:, :4], "b": values[:, 4:],
                     "P": np.array([float(v) for v in info["P"]]).reshape(6, 6),
                     "rest_updates": info["rest_updates"], "samples": info["samples"]}
    assert math.isfinite(float(np.sum([c["P"].sum() for c in out.values()])))
    return out


if __name__ == "__main__":
    record()
