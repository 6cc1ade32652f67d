"""Unit tests of the attitude EKF core (no FMU): models, Jacobians, propagation, update, failures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmus.attitude import (euler123_to_dcm, euler123_to_quaternion, quaternion_to_euler123,
                           quaternion_transition, rotation_vector_between, xi_matrix)
from fmus.errors import ParameterError
from fmus.estimator.core import AttitudeEstimator, Sample
from fmus.estimator.ekf import (DEFAULT_B_CAL, DEFAULT_B_CAL_DEG, AttitudeFilter, CovarianceError, FilterConfig,
                                attitude_error_covariance)
from fmus.estimator.measurements import (DEFAULT_M_REF, euler_from_accmag, euler_measurement,
                                         euler_measurement_jacobian)
from fmus.estimator.truth import TruthScenario, perturb_attitude, simulate_truth

DEG = math.pi / 180.0


def _random_attitudes(n: int, seed: int, theta_max_deg: float = 80.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    angles = np.column_stack((rng.uniform(-math.pi, math.pi, n),
                              rng.uniform(-theta_max_deg * DEG, theta_max_deg * DEG, n),
                              rng.uniform(-math.pi, math.pi, n)))
    return np.array([euler123_to_quaternion(a) for a in angles])


def _finite_difference_jacobian(q: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(4):
        d = np.zeros(4)
        d[i] = eps
        plus = np.array(euler_measurement(q + d))
        minus = np.array(euler_measurement(q - d))
        cols.append((plus - minus) / (2.0 * eps))
    return np.column_stack(cols)


# -- measurement model -----------------------------------------------------------------------
def test_euler_measurement_equals_attitude_module():
    for q in _random_attitudes(200, seed=1, theta_max_deg=89.0):
        np.testing.assert_allclose(euler_measurement(q), quaternion_to_euler123(q), rtol=0, atol=1e-12)


def test_analytic_jacobian_equals_finite_differences_at_1000_attitudes():
    """Relative to the largest element of H, 1e-6 (central differences, step 1e-6), |theta| < 80 deg."""
    worst = 0.0
    for q in _random_attitudes(1000, seed=2):
        H = euler_measurement_jacobian(q)
        H_fd = _finite_difference_jacobian(q)
        worst = max(worst, float(np.abs(H - H_fd).max() / np.abs(H).max()))
    assert worst < 1e-6


def test_jacobian_is_blind_to_the_quaternion_norm():
    """h(s q) = h(q), hence H q = 0 (to rounding)."""
    for q in _random_attitudes(100, seed=3):
        assert np.abs(euler_measurement_jacobian(q) @ q).max() < 1e-12


def test_fkeqb_jacobian_is_hq_then_zeros():
    """H = [dh/dq, 0] (3x7), checked against finite differences of h over the 7-state vector."""
    q = _random_attitudes(1, seed=4)[0]
    f = AttitudeFilter(FilterConfig.from_tuning("FKEqb", "bias"), q0=q)
    H = f.measurement_jacobian()
    assert H.shape == (3, 7)
    np.testing.assert_array_equal(H[:, 4:], 0.0)
    np.testing.assert_allclose(H[:, :4], _finite_difference_jacobian(q), rtol=0, atol=1e-6 * np.abs(H).max())


def test_accmag_gives_back_the_true_angles_without_noise():
    g_ref = np.array([0.0, 0.0, 1.0])
    m_ref = np.array(DEFAULT_M_REF)
    rng = np.random.default_rng(5)
    for _ in range(200):
        angles = np.array([rng.uniform(-math.pi, math.pi), rng.uniform(-1.5, 1.5), rng.uniform(-math.pi, math.pi)])
        C = euler123_to_dcm(angles)
        got = euler_from_accmag(C @ -g_ref, C @ m_ref, m_ref)
        np.testing.assert_allclose(got, angles, rtol=0, atol=1e-12)


def test_accmag_rejects_parallel_vectors():
    with pytest.raises(ValueError, match="non-parallel"):
        euler_from_accmag([0.0, 0.0, -1.0], [0.0, 0.0, -5.0])


# -- propagation -------------------------------------------------------------------------------
def test_quaternion_propagation_is_the_exact_transition():
    """The scalar code equals fmus.attitude.quaternion_transition at the corrected rate."""
    q0 = _random_attitudes(1, seed=6)[0]
    f = AttitudeFilter(FilterConfig.from_tuning("FKEq", "document"), q0=q0)
    gyro = (0.3, -0.2, 0.5)
    f.propagate(gyro, 0.05)
    S_g = np.array(f.config.S_g)
    w = S_g @ np.array(gyro) - np.array(DEFAULT_B_CAL)
    Phi = quaternion_transition(w, 0.05)
    np.testing.assert_allclose(f.q, Phi @ q0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(f.transition_matrix, Phi, rtol=0, atol=1e-15)


def test_psi_closed_form_equals_the_integral():
    """Psi = -0.5 int_0^dt Phi_q(dt - s) Xi(q(s)) ds, by the midpoint rule on 4000 intervals (error ~1e-9)."""
    q0 = _random_attitudes(1, seed=7)[0]
    dt = 0.5  # a long step and a fast rate, so that the closed form's rotation terms matter
    f = AttitudeFilter(FilterConfig.from_tuning("FKEqb", "bias"), q0=q0)
    gyro = (0.6, -1.0, 1.6)
    f.propagate(gyro, dt)
    w = np.array(f.w_corrected)
    n = 4000
    Psi = np.zeros((4, 3))
    for k in range(n):
        s = (k + 0.5) * dt / n
        Psi += quaternion_transition(w, dt - s) @ xi_matrix(quaternion_transition(w, s) @ q0)
    Psi *= -0.5 * dt / n
    Phi = f.transition_matrix
    np.testing.assert_allclose(Phi[:4, 4:], Psi, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(Phi[4:, 4:], np.eye(3))
    np.testing.assert_array_equal(Phi[4:, :4], 0.0)


def test_psi_small_rate_series_is_continuous():
    """The series below |w| dt = 1e-2 and the closed form above agree across the switch."""
    q0 = _random_attitudes(1, seed=8)[0]
    out = []
    for wdt in (0.999999e-2, 1.000001e-2):
        f = AttitudeFilter(FilterConfig.from_tuning("FKEqb", "bias"), q0=q0)
        f.propagate(np.linalg.solve(np.array(f.config.S_g), [wdt / 0.05, 0.0, 0.0]), 0.05)
        out.append(f.transition_matrix[:4, 4:])
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("q_noise, scale", [("step", 1.0), ("density", 0.05)])
def test_covariance_propagation_adds_g_q_g_transpose(q_noise, scale):
    q0 = _random_attitudes(1, seed=9)[0]
    cfg = FilterConfig.from_tuning("FKEqb", "bias", q_noise)
    f = AttitudeFilter(cfg, q0=q0)
    P0 = f.P.copy()
    f.propagate((0.1, 0.2, -0.3), 0.05)
    Phi = f.transition_matrix
    G = np.zeros((7, 6))
    G[:4, :3] = -0.5 * xi_matrix(f.q)
    G[4:, 3:] = np.eye(3)
    Q = np.diag(np.square(cfg.Q_sigma))
    np.testing.assert_allclose(f.P, Phi @ P0 @ Phi.T + scale * G @ Q @ G.T, rtol=1e-12, atol=1e-20)


# -- update ------------------------------------------------------------------------------------
def test_update_renormalises_and_projects_the_covariance():
    """|q| = 1 after the update and P_q q = 0 (the norm carries no variance)."""
    q0 = _random_attitudes(1, seed=10)[0]
    for joseph in (True, False):
        f = AttitudeFilter(FilterConfig.from_tuning("FKEqb", "document", joseph=joseph), q0=q0)
        f.measurement_update(np.array(euler_measurement(q0)) + 0.01)
        assert abs(float(f.q @ f.q) - 1.0) < 1e-15
        assert np.abs(f.P[:4, :4] @ f.q).max() < 1e-15
        np.testing.assert_allclose(f.P, f.P.T, rtol=0, atol=1e-20)


def test_joseph_and_short_form_agree():
    q0 = _random_attitudes(1, seed=11)[0]
    filters = [AttitudeFilter(FilterConfig.from_tuning("FKEqb", "bias", joseph=j), q0=q0) for j in (True, False)]
    truth = simulate_truth(TruthScenario(euler0=tuple(quaternion_to_euler123(q0)), duration=2.0),
                           np.random.default_rng(0))
    for f in filters:
        for g, y in zip(truth.gyro, truth.meas):
            f.update_sample(y)
            f.propagate(g, 0.05)
    np.testing.assert_allclose(filters[0].q, filters[1].q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(filters[0].P, filters[1].P, rtol=1e-6, atol=1e-16)


def test_residual_is_wrapped():
    f = AttitudeFilter(FilterConfig.from_tuning("FKEq", "document"), euler0=(0.0, 0.0, math.pi - 0.001))
    res = f.measurement_update((0.0, 0.0, -math.pi + 0.001))
    assert res[2] == pytest.approx(0.002, abs=1e-12)


def test_attitude_error_covariance_is_the_small_angle_covariance():
    """Sample covariance of 2 Xi(q)^T dq for dq ~ N(0, P_q) equals 4 Xi^T P_q Xi, and
    rotation_vector_between of q + dq (normalised) against q is 2 Xi^T dq to first order."""
    q = _random_attitudes(1, seed=12)[0]
    dq = 1e-7 * np.random.default_rng(1).standard_normal(4)
    qe = (q + dq) / np.linalg.norm(q + dq)
    np.testing.assert_allclose(rotation_vector_between(qe, q), 2.0 * xi_matrix(q).T @ dq, rtol=1e-6)
    A = np.random.default_rng(2).standard_normal((4, 4))
    P = A @ A.T
    np.testing.assert_allclose(attitude_error_covariance(q, P), 4.0 * xi_matrix(q).T @ P @ xi_matrix(q),
                               rtol=1e-14)


def test_euler_covariance_is_h_p_h_transpose():
    q = _random_attitudes(1, seed=13)[0]
    f = AttitudeFilter(FilterConfig.from_tuning("FKEq", "document"), q0=q)
    H = euler_measurement_jacobian(q)
    np.testing.assert_allclose(f.euler_covariance(), H @ f.P @ H.T, rtol=1e-14)


# -- convergence -------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["FKEq", "FKEqb"])
def test_converges_from_5_deg_error_within_5_s(variant):
    """At rest, chapter-6 noise, document tuning: after 5 s the error stays below 0.3 deg (noise ~0.05 deg)."""
    euler_true = np.array([-50.0, 28.0, 40.0]) * DEG
    truth = simulate_truth(TruthScenario(euler0=tuple(euler_true), duration=15.0), np.random.default_rng(3))
    q0 = perturb_attitude(truth.q[0], 5.0 * DEG * np.array([1.0, -1.0, 1.0]) / math.sqrt(3.0))
    f = AttitudeFilter(FilterConfig.from_tuning(variant, "document"), q0=q0)
    errors = []
    for k in range(len(truth.t)):
        f.update_sample(truth.meas[k])
        errors.append(np.linalg.norm(rotation_vector_between(f.q, truth.q[k])))
        f.propagate(truth.gyro[k], 0.05)
    errors = np.degrees(errors)
    assert errors[0] > 0.1  # the first update does not make it all (checks the set-up)
    assert errors[truth.t >= 5.0].max() < 0.3


# -- bad input and parameters --------------------------------------------------------------------
def test_nan_measurement_skips_the_update_and_counts():
    est = AttitudeEstimator(FilterConfig.from_tuning("FKEq", "document"))
    P_before = est.filter.P.copy()
    out = est.step(Sample((0.0, 0.0, 0.0), (0.0, math.nan, 0.0)), 0.05)
    assert not out.update_made
    assert out.skipped_updates == 1
    assert out.residual == (0.0, 0.0, 0.0)
    assert np.array_equal(out.P, P_before)  # not updated
    assert np.trace(est.filter.P) > np.trace(P_before)  # propagated
    out = est.step(Sample((0.0, 0.0, 0.0), None), 0.05)
    assert out.skipped_updates == 2


def test_non_finite_gyro_holds_the_last_good_reading():
    est = AttitudeEstimator(FilterConfig.from_tuning("FKEq", "document"))
    g = (0.01, 0.02, -0.03)
    est.step(Sample(g, (0.0, 0.0, 0.0)), 0.05)
    out = est.step(Sample((math.inf, 0.0, 0.0), (0.0, 0.0, 0.0)), 0.05)
    assert out.held_gyro_samples == 1
    assert out.w_hat == est.filter.corrected_rate(g)
    assert est.filter.w_corrected == est.filter.corrected_rate(g)


def test_update_again_restarts_from_the_prior():
    """Two updates at one time: the second starts from the prior, as if the first had not been made."""
    a = AttitudeEstimator(FilterConfig.from_tuning("FKEqb", "document"))
    b = AttitudeEstimator(FilterConfig.from_tuning("FKEqb", "document"))
    y = (0.01, -0.02, 0.03)
    a.update(Sample((0.1, 0.0, 0.0), (0.5, 0.5, 0.5)))
    a.update(Sample((math.nan, 0.0, 0.0), (math.nan, 0.0, 0.0)))  # counted, then forgotten
    out_a = a.update(Sample((0.01, 0.0, 0.0), y))
    out_b = b.update(Sample((0.01, 0.0, 0.0), y))
    assert (out_a.q, out_a.b, out_a.skipped_updates, out_a.held_gyro_samples) == \
        (out_b.q, out_b.b, 0, 0)
    a.propagate(0.05)
    b.propagate(0.05)
    assert a.filter.quaternion() == b.filter.quaternion()
    assert np.array_equal(a.filter.P, b.filter.P)


def test_propagate_needs_an_update_first():
    est = AttitudeEstimator(FilterConfig.from_tuning("FKEq", "document"))
    with pytest.raises(RuntimeError, match=r"propagate\(\) needs an update\(\) at the current time first"):
        est.propagate(0.05)


def test_non_finite_covariance_fails_with_time_and_cause():
    f = AttitudeFilter(FilterConfig.from_tuning("FKEqb", "document"))
    f.P[5, 6] = f.P[6, 5] = math.nan
    with pytest.raises(CovarianceError, match=r"at t = 1\.25 s: the covariance is not finite after the propagation"):
        f.propagate((0.0, 0.0, 0.0), 0.05, t=1.25)


def test_non_positive_innovation_covariance_fails_with_time_and_cause():
    f = AttitudeFilter(FilterConfig.from_tuning("FKEq", "document"))
    f.P = -np.eye(4)
    with pytest.raises(CovarianceError, match=r"at t = 2 s: the innovation covariance .* is not positive definite"):
        f.measurement_update((0.0, 0.0, 0.0), t=2.0)


def test_negative_covariance_diagonal_fails():
    f = AttitudeFilter(FilterConfig.from_tuning("FKEqb", "document"))
    f.P[6, 6] = -1.0
    with pytest.raises(CovarianceError, match="diagonal element 7"):
        f.propagate((0.0, 0.0, 0.0), 0.05, t=0.0)


@pytest.mark.parametrize("kwargs, name", [
    (dict(variant="FKEx"), "variant"),
    (dict(tuning="best"), "tuning"),
    (dict(q_noise="both"), "q_noise"),
    (dict(P0_sigma=[0.0, -0.01, 0, 0, 0, 0, 0]), "P0_sigma_2"),
    (dict(Q_sigma=[0.0, 0.0, math.nan, 0, 0, 0]), "Q_sigma_3"),
    (dict(R_sigma=[-1e-3, 0.0, 0.0]), "R_sigma_1"),
])
def test_bad_parameters_raise_parameter_error_naming_them(kwargs, name):
    with pytest.raises(ParameterError, match=rf"^parameter {name} = "):
        FilterConfig.from_tuning(**kwargs)


def test_zero_p0_sigma_is_not_positive_definite():
    with pytest.raises(ParameterError, match=r"^parameter P0_sigma_3 = 0.0 .* positive definite"):
        FilterConfig(variant="FKEq", P0_sigma=(0.01, 0.01, 0.0, 0.01))


def test_presets_and_calibration_constants():
    doc = FilterConfig.from_tuning("FKEqb", "document")
    assert doc.P0_sigma == (0.003, 0.003, 0.003, 0.001, 0.0001, 0.0001, 0.0001)
    assert doc.Q_sigma == (0.005, 0.005, 0.005, 0.000002, 0.000002, 0.000002)
    assert FilterConfig.from_tuning("FKEq", "document").Q_sigma == (0.002, 0.002, 0.002, 0.00002)
    assert FilterConfig.from_tuning("FKEq", "document", R_sigma=[0.0, 0.002, 0.0]).R_sigma == (0.001, 0.002, 0.001)
    np.testing.assert_allclose(np.degrees(DEFAULT_B_CAL), DEFAULT_B_CAL_DEG, rtol=1e-15)


def test_fkeq_bias_is_the_calibrated_one_and_fkeqb_starts_from_b0():
    assert tuple(AttitudeFilter(FilterConfig.from_tuning("FKEq"), b0=(1.0, 1.0, 1.0)).b) == DEFAULT_B_CAL
    assert tuple(AttitudeFilter(FilterConfig.from_tuning("FKEqb")).b) == (0.0, 0.0, 0.0)
    assert tuple(AttitudeFilter(FilterConfig.from_tuning("FKEqb"), b0=DEFAULT_B_CAL).b) == DEFAULT_B_CAL


@pytest.mark.parametrize("gyro", [None, (0.0, 0.0), ("a", 0.0, 0.0)])
def test_a_sample_without_three_gyro_rates_is_named(gyro):
    """A Sample whose gyro is missing, short or not numbers: one line naming sample.gyro and what it needs (it
    was "cannot unpack non-iterable NoneType object")."""
    est = AttitudeEstimator(FilterConfig.from_tuning("MEKF", "document"))
    with pytest.raises(ValueError, match=r"^sample\.gyro = .*: a Sample needs the three gyro rates in rad/s"):
        est.step(Sample(gyro, (0.0, 0.0, 0.0)), 0.05)
    assert not est.updated  # refused before anything changed: no update made
