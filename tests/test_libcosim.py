"""Cross-check with libcosim (Open Simulation Platform) through libcosimpy (issue #7, item 1).

The reference loop of the chapter-6 FKEq scenario, with a plant seed that is not the FMU's
default, is written as SSP by ``orchestrator.ssp.write_ssp`` and run twice over 60 s at 50 ms:

* in libcosim's fixed-step algorithm, loaded from the ``.ssp`` (its SSV parameter sets and
  the ``osp:FixedStepAlgorithm baseStepSize`` annotation), every Real and Integer variable
  of every component recorded at every step by a time-series observer;
* in our master with ``algorithm="jacobi"``.

Alignment: libcosim's sample ``k`` is taken at ``t_k = k h`` (sample 0 after
``fmi2ExitInitializationMode``, sample ``k`` after the ``k``-th ``fmi2DoStep``); our Jacobi
row ``k`` holds every output of the component's previous ``doStep`` (row 0: of initialisation).
So sample ``k`` is compared with row ``k``, no shift.

Initialisation: libcosim sets every FMU's inputs from the others' *initialisation-mode*
outputs (pythonfmu FMUs compute theirs only on exit, so those are the start values), exits
all, then transfers. Our Jacobi master initialises the same way, so the execution order
(here the reference order estimator, controller, plant) plays no part.

Tolerance: at 50 ms libcosim passes the FMUs ``t_k`` and ``h`` as doubles converted from
integer nanoseconds (``h_k = double(t_k+1) - double(t_k)``, off 0.05 by up to 4e-15 s in
1198 of 1200 steps), our master ``t_k = k * 0.05`` and ``h = 0.05``. That alone makes the
runs differ in the last bits (largest: ~8e-10 nT on the magnetometer, ~4e-14 rad on angles);
the bound is 1e-9 absolute on every variable. At a binary-exact step (1/16 s) the two are
identical bit for bit, which shows that nothing else differs.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.integration

pytest.importorskip("libcosimpy")

STOP = 60.0
H = 0.05
SEED = 3  # not the plant's default (0): shows libcosim applied the SSV
ORDER = ("estimator", "controller", "plant")  # the reference order: no part under Jacobi
TOLERANCE = 1e-9


def _system(fmu_dir: Path):
    from orchestrator.experiment import build_system
    from orchestrator.master import SimulationOptions
    from orchestrator.scenario import default_scenario_path, load_scenario

    scenario = load_scenario(default_scenario_path("FKEq"))
    system, options = build_system(scenario, fmu_dir)
    system.set_parameter("plant.seed", SEED)
    options = SimulationOptions(stop_time=STOP, start_time=0.0, step=H, algorithm="jacobi",
                                order=ORDER)
    return system, options


def _pair(system, options, tmp: Path):
    from orchestrator.interop import run_libcosim
    from orchestrator.master import simulate
    from orchestrator.ssp import write_ssp

    ssp = write_ssp(system, tmp / "reference.ssp", options, name="reference-loop")
    lc = run_libcosim(ssp, options.stop_time)
    ours = simulate(system, options).as_dict()
    return lc, ours


@pytest.fixture(scope="module")
def runs(built_fmus, tmp_path_factory):
    fmu_dir = built_fmus["plant"].parent
    system, options = _system(fmu_dir)
    lc, ours = _pair(system, options, tmp_path_factory.mktemp("libcosim"))
    return system, options, lc, ours


def _differences(lc, ours) -> dict[str, float]:
    """Largest difference per variable, relative to the variable's scale where that is above 1
    (the magnetometer reads 1e4 nT: 1e-9 of it is the same last bits as 1e-9 rad of an angle)."""
    out = {}
    for name, values in ours.items():
        if name == "time":
            continue
        theirs = np.asarray(lc.columns[name], dtype=float)
        scale = max(1.0, float(np.max(np.abs(values))))
        out[name] = float(np.max(np.abs(theirs - values))) / scale
    return out


def _group(name: str) -> str:
    comp, var = name.split(".", 1)
    return f"{comp}.{var.rstrip('1234xyz_').rstrip('_') or var}"


def test_libcosim_reads_the_step_and_samples_on_the_grid(runs):
    _, options, lc, ours = runs
    n = int(round(STOP / H))
    assert lc.step_ns == 50_000_000
    assert np.array_equal(lc.step_numbers, np.arange(n + 1))
    assert np.array_equal(lc.time_ns, np.arange(n + 1, dtype=np.int64) * 50_000_000)
    assert np.max(np.abs(lc.time - ours["time"])) <= 1e-14  # k*0.05 against k*50e6 ns / 1e9


def test_libcosim_applies_the_ssv_parameters(runs):
    system, _, lc, _ = runs
    for comp in system.components.values():
        for var, value in comp.parameters.items():
            name = f"{comp.name}.{var}"
            if isinstance(value, str):
                assert lc.strings[name] == value, name
            else:
                assert np.all(lc.columns[name] == value), f"{name}: libcosim has {lc.columns[name][0]}, SSV {value}"
    assert np.all(lc.columns["plant.seed"] == SEED)


def test_libcosim_records_every_output_we_record(runs):
    _, _, lc, ours = runs
    missing = sorted(set(ours) - {"time"} - set(lc.outputs()))
    assert missing == []


def test_libcosim_matches_our_jacobi_master(runs):
    """Largest |libcosim - ours| over 60 s at most 1e-9 (of the variable's scale where above 1) on every
    recorded variable; the difference is libcosim's integer-nanosecond clock at a 0.05 s step."""
    _, _, lc, ours = runs
    diffs = _differences(lc, ours)
    groups: dict[str, float] = {}
    for name, d in diffs.items():
        groups[_group(name)] = max(groups.get(_group(name), 0.0), d)
    print("largest |libcosim - ours| per group: "
          + ", ".join(f"{g} {d:.1e}" for g, d in sorted(groups.items())))
    too_far = {k: v for k, v in diffs.items() if not v <= TOLERANCE}
    assert too_far == {}, f"more than {TOLERANCE} apart: {too_far}"
    # the loop did work: commands switched, the table moved
    assert np.ptp(ours["controller.u_x"]) == 2.0
    assert np.ptp(ours["plant.phi"]) > 0.5


def test_libcosim_is_bit_identical_at_a_binary_exact_step(built_fmus, tmp_path):
    """At h = 1/16 s libcosim's ns -> double conversion is exact: no difference at all."""
    system, options = _system(built_fmus["plant"].parent)
    options = replace(options, step=0.0625, stop_time=STOP)
    lc, ours = _pair(system, options, tmp_path)
    assert lc.step_ns == 62_500_000
    diffs = _differences(lc, ours)
    assert {k: v for k, v in diffs.items() if v != 0.0} == {}


def test_an_fmu_failing_its_initialisation_in_libcosim_is_one_line_not_an_abort(built_fmus, tmp_path, capsys):
    """libcosim ends its process with std::terminate (SIGABRT) when an FMU fails while the execution
    initialises: ``cosim-libcosim`` runs it in a child process and says which FMU failed and why."""
    from orchestrator.cli import main
    from orchestrator.ssp import write_ssp

    system, options = _system(built_fmus["plant"].parent)
    system.set_parameter("controller.k_db", -1.0)  # refused by the controller at initialisation
    ssp = write_ssp(system, tmp_path / "bad.ssp", replace(options, stop_time=1.0), name="bad")
    capsys.readouterr()
    assert main(["cosim-libcosim", str(ssp), "--stop-time", "1", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"airbearing: error: libcosim was killed by SIGABRT running {ssp}: ")
    assert "controller: initialisation failed: parameter k_db = -1.0 is not allowed" in err[-1]
    assert not (tmp_path / "out" / "results.csv").exists()


def test_an_fmu_that_libcosim_refuses_to_load_is_named_with_its_reason(tmp_path, capsys):
    """libcosim's error for an SSP it cannot load names no FMU ("Bad file: Releasing allocated library
    resources"): the command probes each component alone and names the one refused, with what libcosim's
    FMI Library found wrong (the Reference Feedthrough.fmu: dependenciesKind lists one item for two
    dependencies); the other component (VanDerPol.fmu, which libcosim loads) is not blamed."""
    from orchestrator.cli import main
    from orchestrator.master import SimulationOptions, System
    from orchestrator.ssp import write_ssp

    reference = Path(__file__).resolve().parents[2] / "shared" / "data" / "reference-fmus"
    if not (reference / "Feedthrough.fmu").is_file():
        pytest.skip("the Modelica Reference FMUs are not at hand")
    system = System()
    system.add_component("vdp", reference / "VanDerPol.fmu")
    system.add_component("ft", reference / "Feedthrough.fmu")
    ssp = write_ssp(system, tmp_path / "ft.ssp", SimulationOptions(stop_time=1.0, step=0.1), name="ft")
    capsys.readouterr()
    assert main(["cosim-libcosim", str(ssp), "--stop-time", "1", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"airbearing: error: libcosim cannot load {ssp}: its FMI Library refuses component "
                             "'ft' (resources/Feedthrough.fmu): ")
    assert "'dependencies' and 'dependenciesKind'" in err[0] and "vdp" not in err[0]
