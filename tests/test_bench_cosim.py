"""The chapter-6 benchmark's (a) loop is the loop the three FMUs run, bit for bit.

``benchmarks/bench_cosim.py`` compares the master with the FMUs (b) against the plain cores
(a); the ratio means something only if (a) computes what the FMUs compute. This runs both
and compares every value the master records that the cores' loop also gives.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from bench_cosim import CORE_COLUMNS, STEP, STOP, run_cores  # noqa: E402

pytestmark = pytest.mark.integration


def test_cores_loop_is_the_fmus_loop_bit_for_bit(built_fmus, fmu_dir):
    from orchestrator.experiment import build_system
    from orchestrator.master import simulate
    from orchestrator.scenario import default_scenario_path, load_scenario

    rows: list = []
    assert run_cores(rows) > 0.0
    cores = np.array(rows)
    assert cores.shape == (int(round(STOP / STEP)) + 1, len(CORE_COLUMNS))
    scenario = load_scenario(default_scenario_path("FKEq"))
    system, options = build_system(scenario, fmu_dir)
    result = simulate(system, options, outputs=scenario.outputs)
    differing = [c for j, c in enumerate(CORE_COLUMNS) if not np.array_equal(cores[:, j], result[c])]
    assert differing == []
    # the loop moves: the controller fires and the estimate follows the plant
    assert np.count_nonzero(cores[:, CORE_COLUMNS.index("controller.u_x")]) > 10
