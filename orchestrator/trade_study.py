"""The laws' trade study (issue #20): each law and tuning on a set of manoeuvres over seeds.

``airbearing trade-study [--seeds N] --out DIR`` runs the chapter-6 manoeuvre
(``orchestrator/scenarios/chapter6_fkeq.toml``) and two smaller slews from rest for every
:data:`TUNINGS` entry and seeds ``1 .. N`` (the plant's noise), and writes:

* ``DIR/trade_study.csv``: one row per law, tuning, manoeuvre and seed, with
  ``law, tuning, manoeuvre, seed, settling_time_s, settled_to_end_s, pointing_error_deg,
  pointing_error_x_deg .. _z_deg, max_error_deg, firings, firings_x .. _z, gas_kg,
  valve_open_time_s``, the definitions of :func:`orchestrator.summary.pointing_metrics`
  and :func:`~orchestrator.summary.valve_firings` (docs/laws.md), every run scored against
  the chapter-6 band of 1 deg (:data:`METRIC_BAND`) whatever its controller's dead band;
* ``DIR/trade_study_means.csv``: the means over seeds per law, tuning and manoeuvre;
* ``DIR/trade_study.json``: the same means, the goal's check per tuning, and what ran;
* ``DIR/trade_study.png``: the Pareto plot of the chapter-6 manoeuvre, gas against
  settling time, pointing error as colour, one marker per run.

The goal (issue #20): a tuning that on the chapter-6 manoeuvre, seed by seed against
bang-bang on the same seed, settles no later, has a largest and an RMS error after settling
no larger, and uses at least 30 % less gas. Same seeds, same numbers.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from fmus.errors import is_path, is_whole

from .scenario import Scenario, ScenarioError, load_scenario

__all__ = ["Tuning", "Manoeuvre", "TUNINGS", "MANOEUVRES", "COLUMNS", "GAS_SAVING_GOAL", "METRIC_BAND", "run_trade_study",
           "goal_check"]

_SCENARIOS = Path(__file__).resolve().parent / "scenarios"
_ANGLES = ("phi", "theta", "psi")
_AXES = ("x", "y", "z")
#: the goal's gas saving against bang-bang
GAS_SAVING_GOAL = 0.30
#: the band every run is scored against: the chapter-6 dead band (SPEC.md section 6), the same for
#: every law and tuning, whatever dead band a tuning gives its controller
METRIC_BAND = math.radians(1.0)


@dataclass(frozen=True)
class Tuning:
    """One law with its parameter overrides (``controller.*`` names, SI or unit strings).

    ``fmu``: a controller FMU of one's own instead of ours (a path; ``law`` is then its label in the
    table, ``controller.law`` is not set, and the scenario's ``controller.*`` values, which are our law's,
    are not given to it; ``parameters`` are its own, in the interface's names); ``mapping``: the
    name-mapping file of that FMU when its names differ from the interface's (docs/scenarios.md).
    """

    law: str
    name: str
    parameters: dict = field(default_factory=dict)
    fmu: Optional[str] = None
    mapping: Optional[str] = None


@dataclass(frozen=True)
class Manoeuvre:
    """Initial state (deg, deg/s) of the plant and the estimator; the reference is zero."""

    name: str
    angles_deg: tuple
    rates_deg_s: tuple
    stop_time: float


#: the laws and tunings compared (docs/laws.md explains each choice)
TUNINGS: tuple[Tuning, ...] = (
    Tuning("bang_bang", "document"),
    Tuning("bang_bang", "k_db=0.5deg", {"controller.k_db": math.radians(0.5)}),
    Tuning("pwm_pd", "k_u=100", {"controller.k_u": 100.0}),
    Tuning("pwm_pd", "k_u=50,k_db=0.5deg", {"controller.k_u": 50.0, "controller.k_db": math.radians(0.5)}),
    Tuning("pwpf", "default", {}),
    Tuning("pwpf", "k_db=0.5deg", {"controller.k_db": math.radians(0.5)}),
    Tuning("time_optimal", "alpha_scale=0.8", {"controller.alpha_scale": 0.8}),
    Tuning("time_optimal", "alpha_scale=0.8,k_db=0.5deg", {"controller.alpha_scale": 0.8,
                                                          "controller.k_db": math.radians(0.5)}),
)

MANOEUVRES: tuple[Manoeuvre, ...] = (
    Manoeuvre("chapter6", (-50.0, 28.0, 40.0), (-3.0, 1.5, 5.0), 60.0),
    Manoeuvre("slew10", (10.0, -8.0, 6.0), (0.0, 0.0, 0.0), 40.0),
    Manoeuvre("slew3", (3.0, -2.0, 2.5), (0.0, 0.0, 0.0), 40.0),
)

COLUMNS = ("law", "tuning", "manoeuvre", "seed", "settling_time_s", "settled_to_end_s", "pointing_error_deg",
           "pointing_error_x_deg", "pointing_error_y_deg", "pointing_error_z_deg", "max_error_deg", "firings",
           "firings_x", "firings_y", "firings_z", "gas_kg", "valve_open_time_s")
_NUMERIC = COLUMNS[4:]


def _scenario(base: Scenario, tuning: Tuning, manoeuvre: Manoeuvre, seed: int) -> Scenario:
    params = dict(base.parameters)
    own = {}
    if tuning.fmu is None:
        params["controller.law"] = tuning.law
    else:  # one's own controller in ours' place; the scenario's controller values are our law's
        params = {k: v for k, v in params.items() if not k.startswith("controller.")}
        own["replace"] = {"controller": str(Path(tuning.fmu).resolve())}
        if tuning.mapping is not None:
            own["mapping"] = {"controller": str(Path(tuning.mapping).resolve())}
    for name, a in zip(_ANGLES, manoeuvre.angles_deg):
        params[f"plant.{name}0"] = math.radians(a)
        params[f"estimator.{name}0"] = math.radians(a)
    for axis, w in zip(_AXES, manoeuvre.rates_deg_s):
        params[f"plant.w0_{axis}"] = math.radians(w)
    params.update(tuning.parameters)
    return base.with_overrides(name=f"trade-{tuning.law}-{tuning.name}-{manoeuvre.name}-seed{seed}",
                               parameters=params, seed=seed, stop_time=manoeuvre.stop_time,
                               outputs=["plant.*", "controller.*"], **own)


def _row(tuning: Tuning, manoeuvre: Manoeuvre, seed: int, data: dict, dead_band: float) -> dict:
    from .summary import gas_used, pointing_metrics, valve_firings, wrapped_difference

    t = np.asarray(data["time"], dtype=float)
    err = wrapped_difference(np.column_stack([data[f"plant.{a}"] for a in _ANGLES]), np.zeros((1, 3)))
    pm = pointing_metrics(t, err, dead_band)
    firings = valve_firings(np.column_stack([data[f"controller.u_{x}"] for x in _AXES]))
    axis_rms = pm["pointing_error_axis_deg"] or [None] * 3
    return {
        "law": tuning.law, "tuning": tuning.name, "manoeuvre": manoeuvre.name, "seed": seed,
        "settling_time_s": pm["settling_time_s"], "settled_to_end_s": pm["settled_to_end_s"],
        "pointing_error_deg": pm["pointing_error_deg"],
        "pointing_error_x_deg": axis_rms[0], "pointing_error_y_deg": axis_rms[1], "pointing_error_z_deg": axis_rms[2],
        "max_error_deg": pm["max_error_deg"],
        "firings": int(sum(firings)), "firings_x": firings[0], "firings_y": firings[1], "firings_z": firings[2],
        "gas_kg": gas_used(data),
        "valve_open_time_s": float(sum(float(np.asarray(data[f"plant.valve_time_{x}"])[-1]) for x in _AXES)),
    }


def _mean(values: list) -> Optional[float]:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if len(v) == len(values) and v else None


def goal_check(rows: Sequence[dict], manoeuvre: str = "chapter6") -> dict:
    """Each tuning against bang-bang, seed by seed, on one manoeuvre (the goal of issue #20).

    Returns
    -------
    dict
        ``"law/tuning"`` -> ``{"meets_goal", "settles_no_later", "max_error_no_larger",
        "rms_error_no_larger", "gas_saving_min", "gas_saving_mean", "seeds"}``; a seed where
        either run never enters the band fails the settling test.
    """
    base = {r["seed"]: r for r in rows if r["manoeuvre"] == manoeuvre and r["law"] == "bang_bang"
            and r["tuning"] == "document"}
    out = {}
    keys = dict.fromkeys((r["law"], r["tuning"]) for r in rows if r["manoeuvre"] == manoeuvre)
    for law, tuning in keys:
        mine = [r for r in rows if r["manoeuvre"] == manoeuvre and r["law"] == law and r["tuning"] == tuning
                and r["seed"] in base]
        if not mine:
            continue

        def no_worse(key, r):
            a, b = r[key], base[r["seed"]][key]
            return a is not None and b is not None and a <= b

        savings = [1.0 - r["gas_kg"] / base[r["seed"]]["gas_kg"] for r in mine]
        check = {
            "settles_no_later": all(no_worse("settling_time_s", r) for r in mine),
            "max_error_no_larger": all(no_worse("max_error_deg", r) for r in mine),
            "rms_error_no_larger": all(no_worse("pointing_error_deg", r) for r in mine),
            "gas_saving_min": float(min(savings)),
            "gas_saving_mean": float(np.mean(savings)),
            "seeds": sorted(r["seed"] for r in mine),
        }
        check["meets_goal"] = bool(check["settles_no_later"] and check["max_error_no_larger"]
                                   and check["rms_error_no_larger"] and check["gas_saving_min"] >= GAS_SAVING_GOAL)
        out[f"{law}/{tuning}"] = check
    return out


def _means(rows: Sequence[dict]) -> list[dict]:
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["law"], r["tuning"], r["manoeuvre"]), []).append(r)
    out = []
    for (law, tuning, manoeuvre), rs in groups.items():
        m = {"law": law, "tuning": tuning, "manoeuvre": manoeuvre, "runs": len(rs)}
        for key in _NUMERIC:
            m[key] = _mean([r[key] for r in rs])
        out.append(m)
    return out


def _write_csv(path: Path, rows: Sequence[dict], columns: Sequence[str]) -> None:
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for r in rows:
            writer.writerow(["" if r.get(c) is None else (repr(r[c]) if isinstance(r[c], float) else r[c])
                             for c in columns])


def _pareto_plot(rows: Sequence[dict], path: Path, title: str, manoeuvre: str = "chapter6") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import save_figure

    sel = [r for r in rows if r["manoeuvre"] == manoeuvre and r["settling_time_s"] is not None]
    fig, ax = plt.subplots(figsize=(8.0, 5.5))
    markers = {"bang_bang": "s", "pwm_pd": "o", "pwpf": "^", "time_optimal": "D"}
    errors = [r["pointing_error_deg"] for r in sel]
    norm = matplotlib.colors.Normalize(vmin=min(errors), vmax=max(errors)) if errors else None
    sc = None
    for key in dict.fromkeys((r["law"], r["tuning"]) for r in sel):
        rs = [r for r in sel if (r["law"], r["tuning"]) == key]
        sc = ax.scatter([r["settling_time_s"] for r in rs], [1e3 * r["gas_kg"] for r in rs],
                        c=[r["pointing_error_deg"] for r in rs], cmap="viridis", norm=norm,
                        marker=markers.get(key[0], "o"), s=60, edgecolors="k", label=f"{key[0]} {key[1]}")
    if sc is not None:
        fig.colorbar(sc, ax=ax, label="pointing error after settling, RMS [deg]")
    base = [r for r in sel if r["law"] == "bang_bang" and r["tuning"] == "document"]
    if base:
        g = 1e3 * float(np.mean([r["gas_kg"] for r in base]))
        ax.axhline((1.0 - GAS_SAVING_GOAL) * g, color="grey", ls="--", lw=0.8, label="30 % less gas than bang-bang (document)")
        ax.axvline(float(np.mean([r["settling_time_s"] for r in base])), color="grey", ls=":", lw=0.8,
                   label="bang-bang (document) settling time")
    ax.set_xlabel("settling time (first entry of all three errors into the 1 deg band) [s]")
    ax.set_ylabel("gas used [g]")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="best")
    ax.grid(True, lw=0.3)
    return save_figure(fig, path)


def run_trade_study(out_dir: Path, seeds: int = 2, tunings: Sequence[Tuning] = TUNINGS,
                    manoeuvres: Sequence[Manoeuvre] = MANOEUVRES, fmu_dir: Optional[Path] = None,
                    log: Optional[Callable[[str], None]] = None) -> dict:
    """Run the study and write its CSV, JSON and PNG files into ``out_dir``.

    Parameters
    ----------
    out_dir : Path
    seeds : int
        Seeds ``1 .. seeds`` of the plant's noise (>= 1).
    tunings, manoeuvres : sequences
        Default :data:`TUNINGS` and :data:`MANOEUVRES`.
    fmu_dir : Path, optional
        Build folder of our FMUs.
    log : callable, optional
        Called with one line per run.

    Returns
    -------
    dict
        The content of ``trade_study.json``.

    Raises
    ------
    ValueError
        If ``seeds < 1``.
    CosimError, ScenarioError
        A run that fails (the study is meaningless with a hole in it).
    """
    from .experiment import build_system, json_ready, name_mappings
    from .master import simulate

    if not is_whole(seeds):
        raise ValueError(f"--seeds {seeds!r}: a whole number of seeds is needed")
    if seeds < 1:
        raise ValueError(f"--seeds {seeds}: at least 1 seed is needed")
    if not is_path(out_dir):
        raise ValueError(f"run_trade_study's out_dir must be a folder's path (str or Path), not {type(out_dir).__name__}")
    for name, items, kind in (("tunings", tunings, Tuning), ("manoeuvres", manoeuvres, Manoeuvre)):
        if not isinstance(items, (list, tuple)) or not items or not all(isinstance(i, kind) for i in items):
            raise ValueError(f"run_trade_study's {name} must be a non-empty sequence of {kind.__name__} "
                             f"(orchestrator.trade_study.{kind.__name__}), not {str(items)[:80]!r}")
    labels = [(t.law, t.name) for t in tunings]
    twice = sorted({f"{law} {name}" for law, name in labels if labels.count((law, name)) > 1})
    if twice:
        raise ValueError(f"run_trade_study's tunings hold {twice[0]} twice: give each law and tuning one entry")
    base = load_scenario(_SCENARIOS / "chapter6_fkeq.toml")
    for tuning in tunings:  # a controller of one's own that cannot stand in is refused before any run
        if tuning.fmu is not None:
            try:
                build_system(_scenario(base, tuning, manoeuvres[0], 1), fmu_dir)
            except ScenarioError as exc:
                hint = (f"; in the trade study its name-mapping file is --mapping {tuning.law}=names.toml "
                        "(Tuning(mapping=...))" if tuning.mapping is None and "name-mapping file" in str(exc) else "")
                raise ScenarioError(f"controller {tuning.law} ({tuning.fmu}): {exc}{hint}") from None
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for tuning in tunings:
        # a controller of one's own through its mapping: the figures read the interface's names
        ours = {theirs: name for name, theirs in name_mappings(_scenario(base, tuning, manoeuvres[0], 1)).items()}
        for manoeuvre in manoeuvres:
            for seed in range(1, seeds + 1):
                scenario = _scenario(base, tuning, manoeuvre, seed)
                system, options = build_system(scenario, fmu_dir)
                result = simulate(system, options, outputs=scenario.outputs)
                data = result.as_dict()
                if ours:
                    data = {ours.get(k, k): v for k, v in data.items()}
                row = _row(tuning, manoeuvre, seed, data, METRIC_BAND)
                rows.append(row)
                if log is not None:
                    log(f"{tuning.law:12s} {tuning.name:28s} {manoeuvre.name:9s} seed {seed}: settling "
                        f"{_f(row['settling_time_s'])} s, RMS {_f(row['pointing_error_deg'])} deg, max "
                        f"{_f(row['max_error_deg'])} deg, {row['firings']} firings, {1e3 * row['gas_kg']:.2f} g")
    means = _means(rows)
    goal = goal_check(rows)
    _write_csv(out_dir / "trade_study.csv", rows, COLUMNS)
    _write_csv(out_dir / "trade_study_means.csv", means, ("law", "tuning", "manoeuvre", "runs") + _NUMERIC)
    shown = "chapter6" if any(m.name == "chapter6" for m in manoeuvres) else manoeuvres[0].name
    png = _pareto_plot(rows, out_dir / "trade_study.png",
                       f"trade study: manoeuvre {shown}, seeds 1-{seeds} ({out_dir.name})", manoeuvre=shown)
    doc = {
        "study": "airbearing trade-study (issue #20)",
        "seeds": list(range(1, seeds + 1)),
        "tunings": [{"law": t.law, "tuning": t.name, "parameters": t.parameters,
                     **({"fmu": str(t.fmu)} if t.fmu is not None else {}),
                     **({"mapping": str(t.mapping)} if t.mapping is not None else {})} for t in tunings],
        "manoeuvres": [{"name": m.name, "angles_deg": list(m.angles_deg), "rates_deg_s": list(m.rates_deg_s),
                        "stop_time_s": m.stop_time} for m in manoeuvres],
        "definitions": "docs/laws.md: settling = first entry of all three errors into the 1 deg band of chapter 6 "
                       "(whatever the tuning's own dead band); "
                       "pointing error = RMS of the error norm from then to the end; max error = largest |e_i| "
                       "from then; firings = valve openings; gas = plant.gas_total at the end",
        "goal": {"gas_saving": GAS_SAVING_GOAL, "manoeuvre": "chapter6", "per_tuning": goal,
                 "met_by": [k for k, v in goal.items() if v["meets_goal"] and not k.startswith("bang_bang")]},
        "means": means,
        "files": {"runs": "trade_study.csv", "means": "trade_study_means.csv", "plot": png.name},
    }
    (out_dir / "trade_study.json").write_text(json.dumps(json_ready(doc), indent=1) + "\n")
    return doc


def _f(v) -> str:
    return "-" if v is None else f"{v:.3f}"
