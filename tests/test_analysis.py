"""Loop analysis (issue #6): linearisation, phase plane, Kalman filter, limit cycle, inputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import control as ct

from fmus.attitude import euler123_to_quaternion, quaternion_to_euler123, quaternion_transition
from orchestrator.analysis import (REQUIRED_COLUMNS, LoopParameters, MissingColumnsError, RelayDeadZone,
                                   ResultsNotFoundError, analyse, axis_command, axis_plant,
                                   describing_function_analysis, gyroscopic_jacobian, linearize_plant,
                                   loop_margins, loop_parameters_from_summary, loop_transfer,
                                   measure_limit_cycle, minimum_impulse_bit_prediction,
                                   phase_plane_system, rate_lattice_residual, read_results_csv,
                                   read_summary, rigid_body_system, simulate_axis,
                                   steady_state_kalman, switching_line_prediction, wall_exit_speeds)

CH6 = LoopParameters()
HALF_DB = CH6.with_overrides(k_db=math.radians(0.5))
J_FULL = np.array([[2.21, 0.02, -0.01], [0.02, 1.91, 0.03], [-0.01, 0.03, 2.17]])


# --- linearised plant -------------------------------------------------------------------

def test_rest_linearisation_is_double_integrator_per_axis():
    lin = linearize_plant(CH6.inertia)
    expected_A = np.block([[np.zeros((3, 3)), np.eye(3)], [np.zeros((3, 3)), np.zeros((3, 3))]])
    np.testing.assert_allclose(lin.A, expected_A, atol=1e-9)
    np.testing.assert_allclose(lin.B[3:], np.linalg.inv(CH6.inertia), rtol=1e-6)
    np.testing.assert_allclose(lin.B[:3], 0.0, atol=1e-12)
    for i in range(3):
        tf = ct.ss2tf(axis_plant(CH6, i)[0, 0])
        J = CH6.inertia[i, i]
        reference = ct.tf([1.0 / J], [1.0, 0.0, 0.0])
        for w in (0.01, 0.3, 5.0):  # frequency responses agree to 1e-6 relative
            assert tf(1j * w) == pytest.approx(reference(1j * w), rel=1e-6)


def test_spin_linearisation_matches_hand_derived_gyroscopic_block():
    w0 = (0.0, 0.0, 0.1)
    lin = linearize_plant(CH6.inertia, w0)
    Jx, Jy, Jz = CH6.J_axes
    hand_diag = np.array([[0.0, (Jy - Jz) * 0.1 / Jx, 0.0], [(Jz - Jx) * 0.1 / Jy, 0.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(lin.A[3:, 3:], hand_diag, atol=1e-9)
    # full tensor, arbitrary rate: J^-1 ([J w x] - [w x] J)
    w1 = (0.03, -0.05, 0.1)
    lin_full = linearize_plant(J_FULL, w1, eps=1e-9)  # forward differences: error ~ eps x curvature
    np.testing.assert_allclose(lin_full.A[3:, 3:], gyroscopic_jacobian(J_FULL, w1), atol=1e-9)
    # z is the intermediate axis of the chapter-6 table: the spin about it is unstable
    growth = math.sqrt((Jz - Jy) * (Jx - Jz) / (Jx * Jy)) * 0.1
    assert np.max(np.linalg.eigvals(lin.A).real) == pytest.approx(growth, rel=1e-6)


def test_euler_kinematics_match_quaternion_propagation():
    sys = rigid_body_system(J_FULL)
    angles = np.array([0.3, -0.4, 1.1])
    w = np.array([0.02, -0.05, 0.08])
    dt = 1e-5
    q = euler123_to_quaternion(angles)
    q1 = quaternion_transition(w, dt) @ q
    finite = (quaternion_to_euler123(q1) - angles) / dt
    rates = sys.dynamics(0.0, np.concatenate([angles, w]), np.zeros(3))[:3]
    np.testing.assert_allclose(rates, finite, rtol=1e-4, atol=1e-8)


# --- phase plane --------------------------------------------------------------------------

def test_phase_plane_command_zero_inside_band_and_switches_across_line():
    sys = phase_plane_system(CH6, 0)
    alpha = CH6.T_q / CH6.inertia[0, 0]
    for e in np.linspace(-0.99, 0.99, 9) * CH6.k_db:
        for w in (-0.05, -1e-3, 0.0, 2e-3, 0.05):
            assert sys.dynamics(0.0, [e, w], []) == pytest.approx([w, 0.0])
    slope = -CH6.k_p / CH6.k_d
    for e in (1.5 * CH6.k_db, -3.0 * CH6.k_db, 0.5, -0.7):
        on_line = slope * e
        above = sys.dynamics(0.0, [e, on_line + 1e-6], [])[1]
        below = sys.dynamics(0.0, [e, on_line - 1e-6], [])[1]
        assert above == pytest.approx(-alpha)  # k_p e + k_d w > 0 -> u = -1
        assert below == pytest.approx(alpha)
    # rate-limit mode: |w| > w_lim brakes the rate even where k_p e + k_d w has the other sign
    w = 1.1 * CH6.rate_limit
    e = 2.8  # rad (< pi, no wrap): k_p e > k_d w, so the switching function alone has e's sign
    assert CH6.k_p * (-e) + CH6.k_d * w < 0.0
    assert axis_command(-e, w, CH6) == -1.0  # the switching function alone would say +1
    assert axis_command(e, -w, CH6) == 1.0


def test_phase_plane_plot_marks_controller_parameters(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from orchestrator.analysis import plot_phase_plane

    fig, ax = plt.subplots()
    drawn = plot_phase_plane(ax, HALF_DB, 1, grid=7)
    fig.savefig(tmp_path / "pp.png")
    plt.close(fig)
    assert drawn["switching_slope_per_s"] == pytest.approx(-0.140 / 0.805, rel=1e-12)
    assert drawn["dead_band_deg"] == pytest.approx(0.5, rel=1e-12)
    assert drawn["w_lim_deg_s"] == pytest.approx(math.degrees(math.sqrt(2 * math.pi * 0.0445 / 2.21)), rel=1e-12)


# --- Kalman filter and loop margins -------------------------------------------------------

@pytest.mark.parametrize("q_noise, q", [("step", 0.004 ** 2), ("density", 0.004 ** 2 * 0.05)])
def test_steady_state_kalman_matches_scalar_riccati(q_noise, q):
    kf = steady_state_kalman(0.05, q_noise=q_noise)
    r = 0.001 ** 2
    p_prior = (q + math.sqrt(q * q + 4.0 * q * r)) / 2.0
    assert kf.p_prior == pytest.approx(p_prior, rel=1e-9)
    assert kf.gain == pytest.approx(p_prior / (p_prior + r), rel=1e-9)
    tf = kf.transfer_from_measurement()
    assert tf(1.0) + kf.transfer_from_gyro()(1.0) * 0.0 == pytest.approx(1.0, rel=1e-12)  # unit DC gain from y


def test_filter_in_loop_costs_almost_no_phase_margin():
    kf = steady_state_kalman(0.05, q_noise="density")
    for axis in range(3):
        m0 = loop_margins(loop_transfer(CH6, axis))
        m1 = loop_margins(loop_transfer(CH6, axis, kalman=kf))
        assert m0["stable"] and m1["stable"]
        # documented result: the gyro-propagated filter is complementary, its lag < 0.001 deg at crossover
        assert abs(m0["phase_margin_deg"] - m1["phase_margin_deg"]) < 1e-3
        assert 15.0 < m0["phase_margin_deg"] < 20.0
        # the sampled unit-gain loop's gain margin sits at the Nyquist frequency: 1/|L(-1)|,
        # L(-1) = -T_q k_d dt / (2 J) (the angle term vanishes there)
        J = CH6.inertia[axis, axis]
        assert m0["phase_crossover_rad_s"] == pytest.approx(math.pi / 0.05)
        assert m0["gain_margin"] == pytest.approx(2.0 * J / (CH6.T_q * CH6.k_d * 0.05), rel=1e-9)


# --- limit cycle --------------------------------------------------------------------------

def test_relay_dead_zone_describing_function_matches_numerical():
    F = RelayDeadZone(0.02)
    A = np.array([0.021, 0.03, 0.05, 0.2])
    analytic = ct.describing_function(F, A)
    numeric = ct.describing_function(F, A, num_points=4000, try_method=False)
    np.testing.assert_allclose(analytic.real, numeric.real, rtol=2e-3)
    np.testing.assert_allclose(numeric.imag, 0.0, atol=1e-3)
    assert F.max_gain == pytest.approx(np.max(ct.describing_function(F, np.linspace(0.0201, 0.1, 4000)).real), rel=1e-4)


def test_describing_functions_predict_no_cycle_for_chapter6():
    df = describing_function_analysis(CH6, 0, n_amplitudes=60)
    assert df["on_angle"]["intersections"] == []
    assert df["on_angle"]["phase_lag_below_minus180_deg"] == pytest.approx(df["on_angle"]["zoh_half_step_lag_deg"], rel=1e-6)
    sw = df["on_switching_function"]
    assert sw["intersections"] == []
    assert sw["df_max_gain"] < sw["loop_gain_margin_at_nyquist"]


def _steady(params, axis, w0_bits=0.5, e0=0.0, duration=1500.0):
    dw = params.T_q * params.dt / params.inertia[axis, axis]
    sim = simulate_axis(params, axis, e0=e0, w0=w0_bits * dw, duration=duration)
    meas = measure_limit_cycle(sim["time"], sim["angle"], sim["rate"], sim["command"], params.k_db, settle_walls=6)
    return sim, meas, dw


@pytest.mark.parametrize("params", [CH6, HALF_DB], ids=["chapter6", "half_dead_band"])
def test_rate_lattice_and_minimum_impulse_bit_cycle_is_not_an_attractor(params):
    for axis in range(3):
        sim, meas, dw = _steady(params, axis)
        assert rate_lattice_residual(sim["rate"], dw) < 1e-9  # every step is a whole impulse bit
        _, exits = wall_exit_speeds(sim["time"], sim["angle"], sim["rate"], params.k_db)
        assert abs(exits[0]) / dw == pytest.approx(1.5, abs=1e-9)  # dw/2 in, 1.5 dw out at the first wall
        assert meas["valid"]
        assert meas["min_abs_exit_speed_deg_s"] > math.degrees(0.5 * dw) * 1.01 or \
            meas["max_abs_exit_speed_deg_s"] > math.degrees(1.5 * dw) * 0.99


@pytest.mark.parametrize("params", [CH6, HALF_DB], ids=["chapter6", "half_dead_band"])
def test_steady_speeds_lie_within_one_impulse_bit_of_the_switching_line(params):
    alpha_dt = params.T_q * params.dt
    for axis in range(3):
        sim, meas, dw = _steady(params, axis)
        w_c = params.k_p / params.k_d * params.k_db
        overshoot = math.radians(meas["amplitude_deg"]) - params.k_db
        lo = math.degrees(w_c - dw)
        hi = math.degrees(w_c * (1.0 + overshoot / params.k_db) + dw)
        assert lo < meas["min_abs_exit_speed_deg_s"]
        assert meas["max_abs_exit_speed_deg_s"] <= hi
        # the period is the crossing times at those speeds plus the reversals at the walls
        v = np.radians(np.abs(meas["drift_speeds_deg_s"]))
        v1, v2 = v.min(), v.max()
        alpha = alpha_dt / params.dt / params.inertia[axis, axis]
        kinematic = 2 * params.k_db / v1 + 2 * params.k_db / v2 + 2 * (v1 + v2) / alpha
        if len(set(np.round(v, 9))) <= 2:  # a two-speed cycle (one speed per direction)
            assert meas["period_s"] == pytest.approx(kinematic, rel=0.03)
        sl = switching_line_prediction(params, axis)
        assert sl["period_bounds_s"][0] <= meas["period_s"] <= sl["period_bounds_s"][1]


def test_chapter6_cycle_agrees_with_switching_line_not_minimum_impulse_bit():
    for axis in range(3):
        _, meas, _ = _steady(CH6, axis)
        sl = switching_line_prediction(CH6, axis)
        mib = minimum_impulse_bit_prediction(CH6, axis)
        assert meas["period_s"] == pytest.approx(sl["period_s"], rel=0.20)
        assert meas["amplitude_deg"] == pytest.approx(sl["amplitude_deg"], rel=0.20)
        lo, hi = sl["firings_per_minute_bounds"]
        assert lo <= meas["firings_per_minute"] <= hi
        # the minimum-impulse-bit cycle fails by a factor: it is not what the sampled loop does
        assert meas["period_s"] < 0.5 * mib["brief"]["period_s"]
        assert meas["firings_per_minute"] > 3.0 * mib["brief"]["firings_per_minute"]


def test_half_dead_band_period_is_set_by_the_lattice_not_the_dead_band():
    # w_c ~ 1.5 dw: the central prediction holds on two axes, the third picks dw/2 one way
    ratios = []
    for axis in range(3):
        _, meas, dw = _steady(HALF_DB, axis)
        ratios.append(meas["period_s"] / switching_line_prediction(HALF_DB, axis)["period_s"])
    assert ratios[0] == pytest.approx(1.0, abs=0.2)
    assert ratios[1] == pytest.approx(1.0, abs=0.2)
    _, meas_z, dw_z = _steady(HALF_DB, 2)
    assert min(np.abs(meas_z["drift_speeds_deg_s"])) == pytest.approx(math.degrees(0.5 * dw_z), rel=1e-6)
    assert ratios[2] > 1.5


def test_measure_limit_cycle_reports_too_short_records():
    sim = simulate_axis(CH6, 0, e0=0.0, w0=1e-4, duration=30.0)
    meas = measure_limit_cycle(sim["time"], sim["angle"], sim["rate"], sim["command"], CH6.k_db)
    assert meas["valid"] is False
    assert "fewer than two full cycles" in meas["note"]


# --- inputs -------------------------------------------------------------------------------

def test_missing_columns_error_names_them(tmp_path):
    (tmp_path / "results.csv").write_text("time,plant.phi,plant.theta,plant.w_x\n0,0,0,0\n0.05,0,0,0\n")
    with pytest.raises(MissingColumnsError) as info:
        analyse(tmp_path, tmp_path / "out")
    message = str(info.value)
    for name in ("plant.psi", "plant.w_y", "plant.w_z", "controller.u_x", "controller.u_y", "controller.u_z"):
        assert name in message
    assert "plant.phi," not in message
    assert "controller FMU" in message and "plant FMU" in message
    assert isinstance(info.value, ValueError)
    assert info.value.missing == ["plant.psi", "plant.w_y", "plant.w_z", "controller.u_x", "controller.u_y", "controller.u_z"]


def test_missing_results_folder_raises_file_not_found(tmp_path):
    with pytest.raises(ResultsNotFoundError, match="no results folder"):
        analyse(tmp_path / "nope", tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="results.csv"):
        read_results_csv(tmp_path)


def test_parameters_from_summary_and_results_columns(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps(
        {"parameters": {"controller.k_p": 0.2, "controller.k_db": 0.01, "plant.J_yy": 1.5, "plant.T_q": 0.05}}))
    p = loop_parameters_from_summary(read_summary(tmp_path))
    assert (p.k_p, p.k_d, p.k_db, p.T_q) == (0.2, 0.805, 0.01, 0.05)
    assert p.J_axes == (2.21, 1.5, 2.17)
    assert p.with_overrides(k_d=1.0, J=2.0).J_axes == (2.0, 2.0, 2.0)
    header = ",".join(("time",) + REQUIRED_COLUMNS)
    (tmp_path / "results.csv").write_text(header + "\n" + ",".join(["0"] * 10) + "\n")
    cols = read_results_csv(tmp_path)
    assert list(cols) == ["time", *REQUIRED_COLUMNS]


def test_analyse_results_folder_end_to_end(tmp_path):
    from orchestrator.analysis import CHAPTER6_INITIAL_ANGLES, CHAPTER6_INITIAL_RATES

    cols = {}
    for i, (ang, x) in enumerate(zip(("phi", "theta", "psi"), "xyz")):
        s = simulate_axis(CH6, i, e0=CHAPTER6_INITIAL_ANGLES[i], w0=CHAPTER6_INITIAL_RATES[i], duration=300.0)
        cols["time"] = s["time"]
        cols[f"plant.{ang}"], cols[f"plant.w_{x}"], cols[f"controller.u_{x}"] = s["angle"], s["rate"], s["command"]
    names = list(cols)
    np.savetxt(tmp_path / "results.csv", np.column_stack([cols[n] for n in names]), delimiter=",",
               header=",".join(names), comments="")
    (tmp_path / "summary.json").write_text(json.dumps({"parameters": {"controller.k_db": math.radians(1.0)}}))
    report = analyse(tmp_path, tmp_path / "out")
    written = json.loads((tmp_path / "out" / "analysis.json").read_text())
    assert written["source"]["summary_json"] is True
    assert written["controller"]["source"] == "not probed"  # the summary names no FMU
    assert written["linear"]["label"].startswith("assumed")
    assert (tmp_path / "out" / "analysis.md").is_file()
    for name in report["figures"]:
        assert (tmp_path / "out" / name).stat().st_size > 10_000
    for x in "xyz":
        m = written["limit_cycle"]["measured_from_results"][x]
        assert m["valid"]
        assert m["amplitude_deg"] == pytest.approx(1.02, abs=0.02)
    assert written["linear"]["loops"]["x"]["unit"]["no_filter"]["stable"] is True


def test_analyse_names_a_wrong_argument(tmp_path):
    """analyse(42, out) and analyse(None, None) were "expected str, bytes or os.PathLike object"."""
    from orchestrator.analysis import analyse
    from orchestrator.analysis.results import AnalysisInputError

    with pytest.raises(AnalysisInputError, match=r"analyse needs a results folder's or file's path \(str or Path\) "
                                                 r"or None, not int"):
        analyse(42, tmp_path / "a")
    with pytest.raises(AnalysisInputError, match=r"analyse needs an output folder's path \(str or Path\), not NoneType"):
        analyse(None, None)
    assert not (tmp_path / "a").exists()
