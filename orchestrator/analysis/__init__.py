"""Loop analysis with python-control (project issue #6).

Importable pieces (for notebooks) and one entry point, :func:`analyse`, which writes PNGs and
``analysis.json`` for a results folder or, with no folder, for the chapter-6 parameters and
its own plain-Python loop.

- :mod:`.phase_plane`: the single-axis closed loop as an ``nlsys`` and its phase plane
  (the document's figure 6.2);
- :mod:`.linear`: rigid body linearised about rest and a spin, the sampled unit-gain PD
  loop, the steady-state Kalman filter, margins and poles;
- :mod:`.limit_cycle`: the dead-band limit cycle, predicted (describing function,
  minimum impulse bit, switching-line cap) and measured;
- :mod:`.results`: reading ``results.csv`` / ``summary.json`` and the input errors;
- :mod:`.law_analysis` (no FMI) and :mod:`.law_report`: each control law of the controller
  FMU from its ``law`` parameter (switching curves, describing function or linear gain, the
  PWPF's wall-map cycle) beside the FMU in closed loop (issue #20).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Optional

import numpy as np

from fmus.errors import is_path

from .limit_cycle import (RelayDeadZone, describing_function_analysis, measure_limit_cycle,
                          minimum_impulse_bit_prediction, rate_lattice_residual, simulate_axis,
                          switching_line_prediction, wall_exit_speeds)
from .linear import (SteadyStateKalman, axis_plant, closed_loop_poles_3axis, gyroscopic_jacobian,
                     linearize_plant, loop_margins, loop_transfer, rigid_body_system,
                     steady_state_kalman)
from .phase_plane import axis_command, phase_plane_system, plot_phase_plane, switching_line_rate
from ..results import find_results
from .results import (ANGLES, AXES, AnalysisInputError, LoopParameters, MissingColumnsError,
                      ResultsNotFoundError, loop_parameters_from_summary, read_results_csv,
                      read_summary, require_columns)

__all__ = [
    "analyse", "analyse_linear_loop", "analyse_limit_cycle", "plot_phase_planes_from_results",
    "LoopParameters", "AnalysisInputError", "MissingColumnsError", "ResultsNotFoundError",
    "read_results_csv", "read_summary", "loop_parameters_from_summary", "require_columns",
    "phase_plane_system", "plot_phase_plane", "axis_command", "switching_line_rate",
    "rigid_body_system", "linearize_plant", "gyroscopic_jacobian", "axis_plant",
    "steady_state_kalman", "SteadyStateKalman", "loop_transfer", "loop_margins",
    "closed_loop_poles_3axis",
    "RelayDeadZone", "describing_function_analysis", "minimum_impulse_bit_prediction",
    "switching_line_prediction", "simulate_axis", "measure_limit_cycle", "wall_exit_speeds",
    "rate_lattice_residual", "CHAPTER6_INITIAL_ANGLES", "CHAPTER6_INITIAL_RATES",
    "REQUIRED_COLUMNS",
]

#: Table 6.2 (reconstructed signs, SPEC.md section 6), rad and rad/s
CHAPTER6_INITIAL_ANGLES = tuple(math.radians(v) for v in (-50.0, 28.0, 40.0))
CHAPTER6_INITIAL_RATES = tuple(math.radians(v) for v in (-3.0, 1.5, 5.0))

#: columns :func:`analyse` needs in a results.csv
REQUIRED_COLUMNS = tuple([f"plant.{a}" for a in ANGLES] + [f"plant.w_{x}" for x in AXES]
                         + [f"controller.u_{x}" for x in AXES])

_SPIN = (0.0, 0.0, 0.1)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> Path:
    """:func:`orchestrator.plots.save_figure` (imported when a plot is made: matplotlib stays unloaded)."""
    from ..plots import save_figure as save

    return save(fig, path)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else (None if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, complex):
        return [x.real, x.imag]
    return x


def _pairs(z: np.ndarray) -> list:
    return [[float(v.real), float(v.imag)] for v in np.asarray(z, dtype=complex)]


def analyse_linear_loop(params: LoopParameters, out_dir: Optional[Path] = None, *,
                        run: str = "chapter-6 defaults") -> dict:
    """Linearised plant and loop: linearisations, filter, margins with and without it, poles, plots.

    Parameters
    ----------
    params : LoopParameters
    out_dir : Path, optional
        Where to write ``bode.png``, ``nyquist.png`` and ``nyquist_df_max_gain.png``, all three
        axes (skipped if None).
    run : str
        Name of the run, in the plots' titles.

    Returns
    -------
    dict
        JSON-ready numbers (see the keys).
    """
    import control as ct

    J = params.inertia
    rest = linearize_plant(J)
    spin = linearize_plant(J, _SPIN)
    hand = gyroscopic_jacobian(J, _SPIN)
    out: dict = {
        "plant": {
            "kinematics": "Euler 1-2-3",
            "rest": {
                "A": rest.A, "B": rest.B,
                "per_axis_transfer": [f"1/({J[i, i]:.4g} s^2)" for i in range(3)],
                "max_abs_B_error_vs_inverse_J": float(np.max(np.abs(rest.B[3:, :] - np.linalg.inv(J)))),
            },
            "spin": {
                "w_rad_s": list(_SPIN), "A": spin.A,
                "A_rate_block_hand": hand,
                "max_abs_error_vs_hand": float(np.max(np.abs(spin.A[3:, 3:] - hand))),
                "eigenvalues": _pairs(np.linalg.eigvals(spin.A)),
                "note": ("z is the intermediate principal axis (2.21 > 2.17 > 1.91): a spin about it "
                         "is unstable, the x-y rates diverge at the real eigenvalue "
                         "sqrt((J_zz-J_yy)(J_xx-J_zz)/(J_xx J_yy)) w_z")
                if np.max(np.real(np.linalg.eigvals(spin.A))) > 1e-9 else "spin is neutrally stable",
            },
        },
        "linear_equivalent": (
            "unit gain on the switching function: T = -g T_q (k_p e + k_d w), g = 1 (the document's "
            "gains as they are; the relay has no single gain, its describing-function gain on s runs "
            "from 0 to 2/(pi k_p k_db)); also g = 4/(pi k_p |e0|), the relay's describing-function gain "
            "at the chapter-6 initial error, and g = 2/(pi k_p k_db), its largest"),
        "sampling": f"zero-order hold, dt = {params.dt} s, command from the sample at t_k over [t_k, t_k+1) (Gauss-Seidel)",
    }
    kf_step = steady_state_kalman(params.dt, q_noise="step")
    kf_dens = steady_state_kalman(params.dt, q_noise="density")
    out["kalman"] = {
        "model": "a_k+1 = a_k + dt g_k + n_k (gyro as input), y_k = a_k + v_k; Q angle sigma = 2 x 0.002, R sigma 0.001 rad",
        "step": kf_step.as_dict(), "density": kf_dens.as_dict(),
        "transfer_from_measurement_step": str(kf_step.transfer_from_measurement()),
        "transfer_from_gyro_step": str(kf_step.transfer_from_gyro()),
    }
    gains = {
        "unit": 1.0,
        "df_initial_error": 4.0 / (math.pi * params.k_p * max(abs(v) for v in CHAPTER6_INITIAL_ANGLES)),
        "df_max": 2.0 / (math.pi * params.k_p * params.k_db),
    }
    margins = loop_margins

    loops: dict = {}
    for i, axis in enumerate(AXES):
        per_axis: dict = {"continuous_no_filter_unit_gain": loop_margins(loop_transfer(params, i, sampled=False))}
        for gname, g in gains.items():
            entry = {"gain": g,
                     "no_filter": margins(loop_transfer(params, i, gain=g)),
                     "filter_step": margins(loop_transfer(params, i, gain=g, kalman=kf_step)),
                     "filter_density": margins(loop_transfer(params, i, gain=g, kalman=kf_dens)),
                     "filter_without_gyro_step": margins(_angle_only_loop(params, i, g, kf_step))}
            for fname in ("filter_step", "filter_density", "filter_without_gyro_step"):
                pm0, pm1 = entry["no_filter"]["phase_margin_deg"], entry[fname]["phase_margin_deg"]
                entry[f"phase_margin_cost_deg_{fname}"] = (pm0 - pm1) if pm0 is not None and pm1 is not None else None
            per_axis[gname] = entry
        loops[axis] = per_axis
    out["loops"] = loops
    out["three_axis_closed_loop_poles_unit_gain"] = {
        "rest_abs_z": np.abs(closed_loop_poles_3axis(params, rest)),
        "spin_abs_z": np.abs(closed_loop_poles_3axis(params, spin)),
        "spin_poles_z": _pairs(closed_loop_poles_3axis(params, spin)),
    }

    if out_dir is not None:
        plt = _plt()
        omega = np.geomspace(1e-3, 0.99 * math.pi / params.dt, 800)
        unit = [loop_transfer(params, i, kalman=kf_dens) for i in range(3)]
        labels = [f"axis {x}: sampled + KF (Q density)" for x in AXES]
        fig = plt.figure(figsize=(8, 6))
        ct.bode_plot(unit, omega, label=labels, title=f"{run}: loop transfer, unit-gain PD on the switching function")
        save_figure(fig, out_dir / "bode.png")
        fig = plt.figure(figsize=(7, 6))
        ct.nyquist_plot(unit, omega, label=labels, warn_encirclements=False, warn_nyquist=False,
                        title=f"{run}: Nyquist, unit-gain PD (sampled)")
        save_figure(fig, out_dir / "nyquist.png")
        big = [loop_transfer(params, i, gain=gains["df_max"], kalman=kf_dens) for i in range(3)]
        fig = plt.figure(figsize=(7, 6))
        ct.nyquist_plot(big, omega, label=labels, warn_encirclements=False, warn_nyquist=False,
                        title=f"{run}: Nyquist at gain {gains['df_max']:.0f} (relay's largest DF gain)")
        save_figure(fig, out_dir / "nyquist_df_max_gain.png")
    return out


def _angle_only_loop(params: LoopParameters, axis: int, gain: float, kf: SteadyStateKalman):
    """Same loop with the filter propagated without the gyro (a_hat = K z/(z-(1-K)) a): the lag a gyro saves."""
    import control as ct

    K = kf.gain
    plant_d = ct.sample_system(axis_plant(params, axis), params.dt, method="zoh")
    est = ct.ss([[1.0 - K]], [[K, 0.0]], [[1.0 - K], [0.0]], [[K, 0.0], [0.0, 1.0]], params.dt,
                inputs=["a", "w"], outputs=["a_hat", "w"])
    ctrl = ct.ss([], [], [], gain * params.T_q * np.array([[params.k_p, params.k_d]]), params.dt)
    return ct.series(plant_d, est, ctrl)


def analyse_limit_cycle(params: LoopParameters, *, label: str = "chapter 6", duration: float = 1500.0,
                        sweep: int = 8, describing_function: bool = True) -> dict:
    """Predicted and measured dead-band cycle on every axis for one tuning.

    The measured cycle comes from :func:`simulate_axis` started in the minimum-impulse-bit
    state (``e0 = 0``, ``w0 = dw / 2``), plus a sweep of initial rates
    ``w0 = (j + 1/2) dw / sweep`` and the chapter-6 initial condition (statistics only).
    """
    out: dict = {"label": label, "parameters": params.as_dict(), "axes": {}}
    for i, axis in enumerate(AXES):
        dw = params.T_q * params.dt / float(params.inertia[i, i])
        entry: dict = {
            "minimum_impulse_bit": minimum_impulse_bit_prediction(params, i),
            "switching_line": switching_line_prediction(params, i),
        }
        if describing_function:
            entry["describing_function"] = describing_function_analysis(params, i, n_amplitudes=120)
        sim = simulate_axis(params, i, e0=0.0, w0=0.5 * dw, duration=duration)
        meas = measure_limit_cycle(sim["time"], sim["angle"], sim["rate"], sim["command"], params.k_db, settle_walls=6)
        t_x, w_x = wall_exit_speeds(sim["time"], sim["angle"], sim["rate"], params.k_db)
        meas["start"] = {"e0_deg": 0.0, "w0_deg_s": math.degrees(0.5 * dw), "w0_over_impulse_bit": 0.5}
        meas["first_exit_speed_over_impulse_bit"] = float(abs(w_x[0]) / dw) if w_x.size else None
        meas["rate_lattice_residual"] = rate_lattice_residual(sim["rate"], dw)
        entry["measured_from_mib_start"] = meas
        periods, fpm, amps = [], [], []
        ics = [(0.0, (j + 0.5) * dw / sweep) for j in range(sweep)]
        ics.append((CHAPTER6_INITIAL_ANGLES[i], CHAPTER6_INITIAL_RATES[i]))
        for e0, w0 in ics:
            s = simulate_axis(params, i, e0=e0, w0=w0, duration=duration)
            m = measure_limit_cycle(s["time"], s["angle"], s["rate"], s["command"], params.k_db, settle_walls=6)
            if m.get("valid"):
                periods.append(m["period_s"])
                fpm.append(m["firings_per_minute"])
                amps.append(m["amplitude_deg"])
        if periods:
            entry["measured_sweep"] = {
                "initial_conditions": len(ics), "valid": len(periods),
                "period_s": {"min": min(periods), "median": float(np.median(periods)), "max": max(periods)},
                "firings_per_minute": {"min": min(fpm), "median": float(np.median(fpm)), "max": max(fpm)},
                "amplitude_deg": {"min": min(amps), "max": max(amps)},
            }
        sl = entry["switching_line"]
        mib = entry["minimum_impulse_bit"]
        if meas.get("valid"):
            entry["comparison"] = {
                "period_measured_over_switching_line": meas["period_s"] / sl["period_s"],
                "amplitude_measured_over_switching_line": meas["amplitude_deg"] / sl["amplitude_deg"],
                "firings_measured_over_switching_line": meas["firings_per_minute"] / sl["firings_per_minute"],
                "period_measured_over_mib_brief": meas["period_s"] / mib["brief"]["period_s"],
                "period_measured_over_mib_symmetric": meas["period_s"] / mib["symmetric"]["period_s"],
                "firings_measured_over_mib_brief": meas["firings_per_minute"] / mib["brief"]["firings_per_minute"],
                "period_within_20pct_of_switching_line": abs(meas["period_s"] / sl["period_s"] - 1.0) <= 0.2,
                "period_within_switching_line_bounds": sl["period_bounds_s"][0] <= meas["period_s"] <= sl["period_bounds_s"][1],
            }
        out["axes"][axis] = entry
    return out


def plot_phase_planes_from_results(results: dict, params: LoopParameters, out_dir: Path, *,
                                   prefix: str = "phase_plane", run: str = "chapter-6 defaults") -> list[str]:
    """Per-axis phase planes (full view and dead-band zoom) with the recorded trajectory on top.

    Parameters
    ----------
    results : dict
        ``plant.phi .. plant.psi`` and ``plant.w_x .. plant.w_z`` arrays (rad, rad/s).
    params : LoopParameters
    out_dir : Path
    prefix : str

    Returns
    -------
    list of str
        File names written.
    """
    plt = _plt()
    written = []
    for view in ("full", "zoom"):
        fig, axes = plt.subplots(1, 3, figsize=(16, 5))
        for i, (ax, ang, x) in enumerate(zip(axes, ANGLES, AXES)):
            e = np.asarray(results[f"plant.{ang}"], dtype=float)
            w = np.asarray(results[f"plant.w_{x}"], dtype=float)
            limits = None
            if view == "zoom":
                db = math.degrees(params.k_db)
                wc = math.degrees(params.k_p / params.k_d * params.k_db)
                limits = [-1.6 * db, 1.6 * db, -4.0 * wc, 4.0 * wc]
            plot_phase_plane(ax, params, i, trajectory=(e, w), limits=limits, grid=19)
        fig.suptitle(f"{run}: phase plane per axis (figure 6.2) of the built-in law from its parameters (assumed, "
                     "not probed), continuous vector field, sampled trajectory" + (" - dead band" if view == "zoom" else ""))
        name = f"{prefix}.png" if view == "full" else f"{prefix}_deadband.png"
        save_figure(fig, out_dir / name)
        written.append(name)
    return written


def _own_trajectories(params: LoopParameters, duration: float = 120.0) -> dict:
    """Decoupled single-axis loops from the chapter-6 initial condition (no cross coupling, no noise)."""
    res: dict = {}
    for i, (ang, x) in enumerate(zip(ANGLES, AXES)):
        s = simulate_axis(params, i, e0=CHAPTER6_INITIAL_ANGLES[i], w0=CHAPTER6_INITIAL_RATES[i], duration=duration)
        res["time"] = s["time"]
        res[f"plant.{ang}"] = s["angle"]
        res[f"plant.w_{x}"] = s["rate"]
        res[f"controller.u_{x}"] = s["command"]
    return res


def _plot_limit_cycles(tunings: list[tuple[str, LoopParameters]], out_dir: Path, run: str = "chapter-6 defaults") -> str:
    plt = _plt()
    fig, axes = plt.subplots(2, len(tunings), figsize=(7 * len(tunings), 6), sharex=True, squeeze=False)
    for c, (label, p) in enumerate(tunings):
        dw = p.T_q * p.dt / float(p.inertia[0, 0])
        s = simulate_axis(p, 0, e0=0.0, w0=0.5 * dw, duration=300.0)
        axes[0, c].plot(s["time"], np.degrees(s["angle"]), lw=1)
        for v in (-1, 1):
            axes[0, c].axhline(v * math.degrees(p.k_db), color="C2", lw=0.8)
        axes[0, c].set_ylabel("phi [deg]")
        axes[0, c].set_title(f"{label}: axis x from the minimum-impulse-bit state (w0 = dw/2)")
        axes[1, c].step(s["time"], s["command"], where="post", lw=0.8)
        axes[1, c].set_ylabel("u_x")
        axes[1, c].set_xlabel("time [s]")
    fig.suptitle(f"{run}: the built-in law's dead-band cycle, plain-Python loop (reference)")
    save_figure(fig, out_dir / "limit_cycle.png")
    return "limit_cycle.png"


def _summary_for(csv_path: Path) -> Optional[dict]:
    """The ``summary.json`` beside a results file, if it is that file's (its ``results_csv`` names it)."""
    summary = read_summary(csv_path.parent)
    if summary is None:
        return None
    named = summary.get("results_file") or summary.get("results_csv")
    if csv_path.name in ("results.csv", "results.parquet") or (named and Path(named).name == csv_path.name):
        return summary
    return None


def _apply_mapping(results: dict, summary: Optional[dict]) -> dict:
    """The run's name mappings (``summary.json`` ``mapping``: a replacement with other names) applied to its
    columns: ``controller.cmd_1`` is also read as the interface's ``controller.u_x``. Returns what was mapped,
    interface name -> recorded column."""
    done = {}
    mapping = (summary or {}).get("mapping")
    if not isinstance(mapping, dict):
        return done
    for comp, entry in mapping.items():
        names = entry.get("variables") if isinstance(entry, dict) else None
        if not isinstance(names, dict):
            continue
        for ours, theirs in names.items():
            key, recorded = f"{comp}.{ours}", f"{comp}.{theirs}"
            if recorded in results and key not in results:
                results[key] = results[recorded]
                done[key] = recorded
    return done


def _map_views(results: Optional[dict]):
    """``map_limits(axis, entry)`` for the probed phase planes: the trajectory's range and the dead band."""

    def limits(i: int, entry: dict) -> dict:
        db = max(entry.get("dead_band_rad") or 0.0, math.radians(0.2))
        slope = abs(entry.get("switching_slope_per_s") or 0.2)
        if results is not None:
            e = np.asarray(results[f"plant.{ANGLES[i]}"], dtype=float)
            w = np.asarray(results[f"plant.w_{AXES[i]}"], dtype=float)
            emax = max(float(np.nanmax(np.abs(e))), 2.0 * db)
            wmax = max(float(np.nanmax(np.abs(w))), 2.0 * slope * db)
        else:
            emax, wmax = 60 * db, 40 * slope * db
        wc = max(slope * db, math.radians(0.05))
        return {"full": (-1.1 * emax, 1.1 * emax, -1.25 * wmax, 1.25 * wmax),
                "zoom": (-1.6 * db, 1.6 * db, -4.0 * wc, 4.0 * wc)}

    return limits


def analyse(results_dir: Path | None, out_dir: Path, *, ssp: Optional[Path] = None, algorithm: Optional[str] = None,
            probe: bool = True, reference: bool = True, k_p: Optional[float] = None, k_d: Optional[float] = None,
            k_db: Optional[float] = None, T_q: Optional[float] = None, J: Any = None) -> dict:
    """Run the loop analysis of a run from its own FMUs; write PNGs, ``analysis.json`` and ``analysis.md``.

    The run's controller, plant and estimator FMUs (named in ``summary.json`` or in ``ssp``)
    are probed through FMI (:mod:`.controller_probe`, :mod:`.components`); the loop is
    assembled with the run's algorithm and order (:mod:`.identified_loop`). The analytic
    analysis of the built-in law (:func:`analyse_linear_loop`, :func:`analyse_limit_cycle`)
    is added as the reference when the run's controller is ours, or when nothing can be
    probed (then labelled as assumed). When the run records a controller FMU, its ``law``
    parameter selects the law part (:mod:`.law_report`, section ``law``, figures
    ``law_phase_plane.png`` and for the PWPF ``pwpf_static.png``); a controller without one
    gets a one-line note there.

    Parameters
    ----------
    results_dir : Path or None
        A results folder (``results.csv``, ``summary.json``), a results CSV file (ours or
        libcosim's), or None for the chapter-6 defaults and the plain-Python loop.
    out_dir : Path
        Created if needed.
    ssp : Path, optional
        The SSP file of the system, for a CSV without ``summary.json`` (e.g. from libcosim,
        whose algorithm is Jacobi).
    algorithm : {"gauss-seidel", "jacobi"}, optional
        Overrides the recorded algorithm.
    probe : bool
        Probe the FMUs (False: only the analytic reference).
    reference : bool
        Add the analytic analysis of the built-in law (about a minute: its limit-cycle sweeps)
        when the run's controller is ours, or, labelled "assumed", when no controller was
        probed and none other is recorded.
    k_p, k_d, k_db, T_q, J : optional
        Override the reference's parameters (SI: rad for ``k_db``; ``J`` scalar, 3 principal
        values or 3x3).

    Returns
    -------
    dict
        Everything written to ``analysis.json`` (``headline`` per axis first).

    Raises
    ------
    ResultsNotFoundError
        The folder, its ``results.csv`` or the file does not exist.
    MissingColumnsError
        The results lack a column in :data:`REQUIRED_COLUMNS` (the message names them).
    """
    from .controller_probe import ProbeOptions
    from .probed_plots import plot_loop_bode_nyquist, plot_probed_phase_planes
    from .report import headline, markdown
    from .run_analysis import OUR_MODELS, analyse_components, run_components

    if results_dir is not None and not is_path(results_dir):
        raise AnalysisInputError(f"analyse needs a results folder's or file's path (str or Path) or None, not "
                                 f"{type(results_dir).__name__}")
    if not is_path(out_dir):
        raise AnalysisInputError(f"analyse needs an output folder's path (str or Path), not {type(out_dir).__name__}")
    out_dir = Path(out_dir)
    params = LoopParameters()
    source: dict = {"kind": "defaults"}
    results = None
    summary = None
    run_name = "chapter-6 defaults"
    if results_dir is not None:
        results_dir = Path(results_dir)
        if not results_dir.exists():
            raise ResultsNotFoundError(f"no results folder {results_dir}" if not results_dir.suffix
                                       else f"no results file {results_dir}")
        csv_path = ((find_results(results_dir) or results_dir / "results.csv") if results_dir.is_dir()
                    else results_dir)
        results = read_results_csv(csv_path)
        summary = _summary_for(csv_path)
        mapped = _apply_mapping(results, summary)
        require_columns(results, REQUIRED_COLUMNS, path=csv_path, purpose="the phase plane and the limit cycle")
        recorded_algorithm = (summary or {}).get("algorithm")
        if algorithm is not None and recorded_algorithm is not None and algorithm != recorded_algorithm:
            raise AnalysisInputError(f"the run was recorded with the {recorded_algorithm} algorithm "
                                     f"({csv_path.parent / 'summary.json'}); algorithm {algorithm!r} contradicts it "
                                     "(it is for runs whose records do not say, e.g. libcosim's CSV)")
        params = loop_parameters_from_summary(summary, params)
        source = {"kind": "results", "path": str(csv_path), "summary_json": summary is not None}
        if mapped:
            source["mapping"] = mapped
        run_name = str((summary or {}).get("scenario") or (csv_path.parent.name if csv_path.stem == "results"
                                                           else csv_path.stem))
    params = params.with_overrides(k_p=k_p, k_d=k_d, k_db=k_db, T_q=T_q, J=J)
    out_dir.mkdir(parents=True, exist_ok=True)

    report: dict = {"run": run_name, "source": source, "figures": []}
    comp = None
    rc = None
    if probe and (summary is not None or ssp is not None):
        rc = run_components(summary, ssp=Path(ssp) if ssp else None, algorithm=algorithm)
        comp = analyse_components(rc, results, options=ProbeOptions(), map_limits=_map_views(results))
    maps = comp.pop("_maps") if comp else {}
    lin_loops = comp.pop("_loops") if comp else {}
    ctrl = comp["controller"] if comp else None
    if comp:
        report.update({k: comp[k] for k in ("controller", "plant", "estimator", "timing", "loop", "not_analysed",
                                             "notes")})
    if ctrl is None:
        reason = ("no run given" if results_dir is None else
                  "probing was turned off (--no-probe)" if not probe else
                  "the run's records name no controller FMU (no summary.json with components, no --ssp)"
                  if comp is None else "; ".join(g["why"] for g in comp["not_analysed"] if g["component"] == "controller"))
        report["controller"] = {"source": "not probed", "reason": reason,
                                "assumed": "the built-in law (fmus.controller.law) with the parameters below"}
    recorded = (summary or {}).get("components", {}).get("controller", {}) if isinstance(
        (summary or {}).get("components"), dict) else {}
    recorded_model = recorded.get("model") if isinstance(recorded, dict) else None
    # the built-in law's analytic figures belong to a run whose controller is ours, or to no run
    builtin = (ctrl["model_name"] == OUR_MODELS["controller"] if ctrl is not None
               else recorded_model in (None, OUR_MODELS["controller"]))
    report["parameters"] = params.as_dict() if builtin else None
    if builtin and not reference:
        builtin = False
        report["reference_builtin"] = "not computed (reference=False)"

    if rc is not None and "controller" in rc.fmus and Path(rc.fmus["controller"]).is_file():
        report["law"] = _law_part(rc, ctrl, comp, results, out_dir, run_name)
        report["figures"] += report["law"].get("figures", [])
    else:
        report["law"] = {"law": None, "note": "no controller FMU to read: the law's switching curves, describing "
                                              "function / linear gain and predicted cycle skipped"}
    if ctrl is not None and maps:
        report["figures"] += plot_probed_phase_planes(maps, ctrl["identified"], out_dir, run=run_name,
                                                      model=ctrl["model_name"], trajectory=results)
    if lin_loops:
        report["figures"] += plot_loop_bode_nyquist(lin_loops, out_dir, run=run_name, dt=comp["plant"]["step_s"])
    if builtin:
        trajectories = results if results is not None else _own_trajectories(params)
        label = "reference" if ctrl is not None else "assumed"
        if ctrl is None:
            report["figures"] += plot_phase_planes_from_results(trajectories, params, out_dir, run=run_name)
        report["phase_plane"] = {
            "label": f"{label}: the built-in law from its parameters",
            "system": "nlsys, states (e, w), law of fmus.controller.law (dead band on e, rate limit, sign of k_p e + k_d w)",
            "switching_line_slope_per_s": -params.k_p / params.k_d,
            "dead_band_deg": math.degrees(params.k_db),
            "w_lim_deg_s": math.degrees(params.rate_limit),
            "trajectory": "results.csv (plant angles and rates)" if results is not None
            else "plain-Python decoupled single-axis loops from the chapter-6 initial condition",
        }
        ref_dir = out_dir if ctrl is None else None
        report["linear"] = analyse_linear_loop(params, ref_dir, run=run_name)
        report["linear"]["label"] = f"{label}: the built-in law's analytic loop (Gauss-Seidel, no extra delay)"
        if (report.get("timing") or {}).get("algorithm") == "jacobi":
            report["linear"]["label"] += "; NOT the run's timing (Jacobi): the run's loop is under 'loop'"
        if ctrl is None:
            report["figures"] += ["bode.png", "nyquist.png", "nyquist_df_max_gain.png"]
        other = params.with_overrides(k_db=params.k_db / 2.0)
        report["limit_cycle"] = {
            "label": f"{label}: the built-in law's analytic cycle",
            "explanation": limit_cycle_explanation(),
            "tunings": {
                "main": analyse_limit_cycle(params, label="main"),
                "half_dead_band": analyse_limit_cycle(other, label="k_db / 2"),
            },
        }
        report["figures"].append(_plot_limit_cycles([("main", params), ("k_db / 2", other)], out_dir, run_name))
    else:
        model = ctrl["model_name"] if ctrl is not None else recorded_model
        report.setdefault("reference_builtin", f"not computed: the run's controller is {model}, not the "
                                               "built-in law; every figure here is the probed one")
        report["limit_cycle"] = {}
    if results is not None:
        t = np.asarray(results["time"], dtype=float)
        measured = {}
        for i, (ang, x) in enumerate(zip(ANGLES, AXES)):
            if ctrl is None and not builtin:
                measured[x] = {"valid": False, "note": "the controller was not probed: its dead band is unknown"}
                continue
            db = ctrl["identified"][x]["dead_band_rad"] if ctrl is not None else params.k_db
            if db <= 0.0:
                measured[x] = {"valid": False, "note": "no dead band identified: no dead-band cycle to measure"}
                continue
            measured[x] = measure_limit_cycle(t, np.asarray(results[f"plant.{ang}"]), np.asarray(results[f"plant.w_{x}"]),
                                              np.asarray(results[f"controller.u_{x}"]), db)
        report["limit_cycle"]["measured_from_results"] = measured
    report = {"headline": None, **report}
    report["headline"] = headline(report)
    report = _jsonable(report)
    with (out_dir / "analysis.json").open("w") as handle:
        json.dump(report, handle, indent=2)
    report["figures"] = [f for f in report["figures"] if (out_dir / f).is_file()]
    (out_dir / "analysis.md").write_text(markdown(report))
    return report


def _initial_states(results: Optional[dict]) -> list[tuple[float, float]]:
    """Per axis (angle error, rate) at the run's first row, the chapter-6 start where not recorded."""
    out = []
    for i, (ang, x) in enumerate(zip(ANGLES, AXES)):
        e, w = CHAPTER6_INITIAL_ANGLES[i], CHAPTER6_INITIAL_RATES[i]
        if results is not None and len(results.get(f"plant.{ang}", ())) and math.isfinite(results[f"plant.{ang}"][0]):
            ref = next((results[k][0] for k in results if k.endswith(f".{ang}_ref")), 0.0)
            e, w = float(results[f"plant.{ang}"][0] - ref), float(results[f"plant.w_{x}"][0])
        out.append((e, w))
    return out


def _law_part(rc, ctrl: Optional[dict], comp: dict, results: Optional[dict], out_dir: Path, run: str) -> dict:
    """The law section (:mod:`.law_report`), also when the generic probe failed; figures under ``figures``."""
    from .law_report import analyse_law, law_figure_title, plot_law_phase_planes

    section, loops = analyse_law(Path(rc.fmus["controller"]), comp.get("plant"), comp.get("timing"),
                                 rc.parameters.get("controller", {}), step=rc.step or 0.05,
                                 initial_states=_initial_states(results))
    if ctrl is None and section.get("law"):
        section["note"] = ("the generic probe could not identify this controller (see not_analysed); the law part "
                           "reads its law parameter and drives the FMU in closed loop instead")
    if loops:
        section["figure_title"] = law_figure_title(run, section["law"], section["model_name"])
        section["figures"] = plot_law_phase_planes(section, loops, out_dir, title=section["figure_title"],
                                                   trajectory=results)
    return section


def limit_cycle_explanation() -> str:
    """The finding in one paragraph (also in :mod:`.limit_cycle`'s docstring)."""
    return (
        "Noise-free and sampled, the rate only changes by whole impulse bits dw = T_q dt / J, so the "
        "drift speeds across the band are m dw + r and m dw - r with r = w0 mod dw set by the initial "
        "rate: the cycle depends on the initial condition. At each wall the law fires until the first "
        "sample back inside, which comes up to one step late, so the exit speed exceeds the entry speed "
        "(the ZOH lag of the describing-function analysis): the minimum-impulse-bit cycle (dw/2, one "
        "pulse per wall) is not an attractor - started in it, the first wall returns 1.5 dw. The growth "
        "stops at the switching line: an inward rate above (k_p/k_d)|e| outside the band makes the law "
        "brake, so the exit speeds settle within one impulse bit of w_c = (k_p/k_d) k_db and the period "
        "is about 4 k_d/k_p + 4 w_c/alpha, nearly independent of the dead band. The prediction is tight "
        "when w_c >> dw (chapter 6: w_c = 2.6-3 dw) and loose when w_c ~ dw (half dead band: the lattice "
        "decides the speeds).")
