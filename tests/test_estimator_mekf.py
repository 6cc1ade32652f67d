"""The multiplicative EKF (MEKF): Jacobians against finite differences, unit quaternion, reset,
consistency (NEES/NIS), bias convergence, the bias models, rest detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmus.attitude import euler123_to_quaternion, quaternion_multiply, quaternion_to_dcm, rotation_vector_between
from fmus.errors import ParameterError
from fmus.estimator.core import AttitudeEstimator, Sample
from fmus.estimator.ekf import FilterConfig, VectorModel
from fmus.estimator.measurements import DEFAULT_M_REF, euler_measurement, field_azimuth
from fmus.estimator.mekf import MultiplicativeFilter
from fmus.estimator.truth import (TruthScenario, bias_convergence_runs, matched_q_sigma, perturb_attitude,
                                  run_filter, simulate_truth)

DEG = math.pi / 180.0
Q0 = euler123_to_quaternion(np.radians([25.0, -15.0, 100.0]))


def _dq(dtheta) -> np.ndarray:
    """The exact error quaternion of a rotation vector (``C = exp(-[dtheta x])``)."""
    dtheta = np.asarray(dtheta, dtype=float)
    n = np.linalg.norm(dtheta)
    if n == 0.0:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.concatenate((math.sin(0.5 * n) * dtheta / n, [math.cos(0.5 * n)]))


def _perturbed(q, dtheta) -> np.ndarray:
    """``q_true = dq(dtheta) (x) q``: ``C_true = (I - [dtheta x]) C(q)`` to first order."""
    return quaternion_multiply(_dq(dtheta), q)


def _filter(mode: str = "full", **config) -> MultiplicativeFilter:
    return MultiplicativeFilter(FilterConfig.from_tuning("MEKF", "recorded", **config), q0=Q0,
                                vectors=VectorModel(DEFAULT_M_REF, mode))


def _fd_jacobian(h, n_out: int, eps: float = 1e-6) -> np.ndarray:
    J = np.zeros((n_out, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        J[:, j] = (np.asarray(h(d)) - np.asarray(h(-d))) / (2.0 * eps)
    return J


# -- Jacobians -------------------------------------------------------------------------------------------
def test_euler_jacobian_matches_finite_differences():
    f = _filter()
    J = _fd_jacobian(lambda d: euler_measurement(_perturbed(Q0, d)), 3)
    np.testing.assert_allclose(f.euler_jacobian(), J, rtol=0, atol=1e-8)


def test_vector_jacobian_matches_finite_differences():
    f = _filter()
    r1 = np.array([0.0, 0.0, -1.0])
    r2 = np.array(DEFAULT_M_REF) / np.linalg.norm(DEFAULT_M_REF)
    J = _fd_jacobian(lambda d: np.concatenate((quaternion_to_dcm(_perturbed(Q0, d)) @ r1,
                                               quaternion_to_dcm(_perturbed(Q0, d)) @ r2)), 6)
    np.testing.assert_allclose(f.vector_jacobian(), J, rtol=0, atol=1e-8)


def test_heading_jacobian_is_the_residual_along_the_vertical():
    """The heading residual (declination minus the field's azimuth through the estimate) of a field
    measured at the true attitude: its derivative along a rotation about the vertical is H_psi,
    and H_psi is blind to rotations about horizontal axes (the magnetometer cannot tilt)."""
    f = _filter("heading")
    H = f.heading_jacobian()[0]
    C = quaternion_to_dcm(Q0)
    down_body = C @ np.array([0.0, 0.0, 1.0])

    def residual(eps):
        m_true = quaternion_to_dcm(_perturbed(Q0, eps * down_body)) @ np.array(DEFAULT_M_REF)
        return f.vectors.declination - field_azimuth(Q0, m_true)

    slope = (residual(1e-6) - residual(-1e-6)) / 2e-6
    assert float(H @ down_body) == pytest.approx(slope, abs=1e-8)
    assert slope == pytest.approx(1.0, abs=1e-8)
    north_body = C @ np.array([1.0, 0.0, 0.0])
    assert abs(float(H @ north_body)) < 1e-15


@pytest.mark.parametrize("bias_model", ["walk", "markov"])
def test_transition_matches_finite_differences(bias_model):
    """Phi maps a small error (dtheta, db) at t to the error at t + dt of two filters propagated
    with the same gyro reading from the estimate and from the perturbed state."""
    cfg = FilterConfig.from_tuning("MEKF", "recorded", bias_model=bias_model, bias_tau=2.0)
    gyro, dt = (0.3, -0.5, 0.8), 0.2
    b = np.array([0.01, -0.02, 0.005])
    est = MultiplicativeFilter(cfg, q0=Q0, b0=b)
    w = est.corrected_rate(gyro)
    Phi = est.transition(w, dt)
    est.propagate(gyro, dt)
    cols = []
    for j in range(6):
        x0 = np.zeros(6)
        x0[j] = 1e-6
        true = MultiplicativeFilter(cfg, q0=_perturbed(Q0, x0[:3]), b0=b + x0[3:])
        if bias_model == "markov":  # the Gauss-Markov mean is the estimate's b0
            true._b0 = tuple(b)
        true.propagate(gyro, dt)
        d_theta = rotation_vector_between(true.q, est.q)
        cols.append(np.concatenate((d_theta, true.b - est.b)) / 1e-6)
    # the Markov Phi neglects the decay within the step in its cross term: dt / tau = 0.1
    tol = 2e-6 if bias_model == "walk" else 0.06 * dt
    np.testing.assert_allclose(np.array(cols).T, Phi, rtol=0, atol=tol)


# -- unit quaternion and reset -----------------------------------------------------------------------------
def test_quaternion_stays_unit_by_construction():
    f = _filter()
    rng = np.random.default_rng(3)
    C = quaternion_to_dcm(euler123_to_quaternion(np.radians([40.0, 10.0, -60.0])))
    for _ in range(3000):
        f.update_vectors_sample(C @ [0.0, 0.0, -1.0] + rng.standard_normal(3) * 0.05,
                                C @ np.array(DEFAULT_M_REF) + rng.standard_normal(3) * 2000.0)
        f.propagate(rng.standard_normal(3), 0.01)
        assert abs(float(f.q @ f.q) - 1.0) < 1e-15  # rounding of |q|^2 itself: a few ulp, no drift


def test_reset_maps_the_covariance_to_the_error_about_the_new_estimate():
    """The reset q_new = dq(d_hat) (x) q, and P <- T P T^T with T = I - [d_hat/2 x]: an error s about
    the old estimate is the error e = rotvec(dq(d_hat + s) (x) dq(d_hat)^-1) about the new one, and
    e = T s to first order in d_hat (e = s does not hold): per sample, |e - T s| is second order
    (about |d_hat|^2 / 6 |s|), |e - s| first order (|d_hat| / 2 |s|). Hence cov(e) = T P T^T."""
    rng = np.random.default_rng(4)
    A = rng.standard_normal((3, 3))
    P = 0.02 * (A @ A.T + 0.2 * np.eye(3))
    d_hat = np.array([0.06, -0.04, 0.07])
    f = MultiplicativeFilter(FilterConfig.from_tuning("MEKF", "recorded"), q0=Q0)
    f.P = np.zeros((6, 6))
    f.P[:3, :3] = P
    f._apply(list(d_hat) + [0.0, 0.0, 0.0])
    q_new = _perturbed(Q0, d_hat)
    np.testing.assert_allclose(f.q, q_new, rtol=0, atol=1e-15)
    T = np.eye(3) - 0.5 * np.array([[0.0, -d_hat[2], d_hat[1]], [d_hat[2], 0.0, -d_hat[0]],
                                    [-d_hat[1], d_hat[0], 0.0]])
    np.testing.assert_allclose(f.P[:3, :3], T @ P @ T.T, rtol=0, atol=1e-15)
    samples = rng.multivariate_normal(np.zeros(3), P, size=200) * 1e-3  # small errors
    e = np.array([rotation_vector_between(_perturbed(Q0, d_hat + s), q_new) for s in samples])
    with_reset = np.linalg.norm(e - samples @ T.T, axis=1) / np.linalg.norm(samples, axis=1)
    without = np.linalg.norm(e - samples, axis=1) / np.linalg.norm(samples, axis=1)
    d = np.linalg.norm(d_hat)
    assert with_reset.max() < 0.3 * d * d  # second order (d^2/6 for the SO(3) Jacobian, and ~|s| terms)
    assert without.mean() > 0.2 * d  # first order (zero only for s along d_hat)


# -- consistency and bias ----------------------------------------------------------------------------------
RUNS = 50
BAND = (2.36, 3.72)  # two-sided 95 % band of the mean of 50 chi-square(3)


@pytest.mark.parametrize("rate, q_noise", [((0.0, 0.0, 0.0), "density"), ((0.02, -0.03, 0.05), "density"),
                                           ((0.02, -0.03, 0.05), "step")],
                         ids=["rest", "rotation", "rotation-step"])
def test_nees_and_nis_are_consistent(rate, q_noise):
    """The ``bias`` preset with Q matched to the simulated gyro (chapter-6 noise) and R the simulated
    sigmas; initial errors drawn from P0: mean NEES and NIS over 50 seeds inside the 95 % band."""
    scenario = TruthScenario(euler0=(0.3, -0.2, 0.5), rate=rate, bias=(0.0, 0.0, 0.0), duration=20.0)
    Q = matched_q_sigma(scenario.gyro_sigma, scenario.dt, q_noise, "MEKF", (2e-6,) * 3)
    config = FilterConfig.from_tuning("MEKF", "bias", q_noise, Q_sigma=Q, R_sigma=scenario.euler_sigma)
    nees, nis = [], []
    for seed in range(RUNS):
        rng = np.random.default_rng(1000 + seed)
        truth = simulate_truth(scenario, rng)
        s = config.P0_sigma
        q0 = perturb_attitude(truth.q[0], rng.standard_normal(3) * np.array(s[:3]))
        b0 = rng.standard_normal(3) * np.array(s[4:])
        run = run_filter(MultiplicativeFilter(config, q0=q0, b0=b0), truth)
        nees.append(run.nees)
        nis.append(run.nis)
    nees, nis = np.mean(nees, axis=0), np.mean(nis, axis=0)
    late = truth.t >= 5.0
    for name, values in (("NEES", nees), ("NIS", nis)):
        assert BAND[0] < values[-1] < BAND[1], name
        assert BAND[0] < values[late].mean() < BAND[1], name
        assert np.mean((values[late] > BAND[0]) & (values[late] < BAND[1])) >= 0.90, name


def test_hidden_bias_converges_as_fkeqb():
    """From b0 = 0 on the true bias (0.10, -0.05, 0.08) deg/s: on >= 19 of 20 seeds |error| < 3 sigma at
    30, 60, 120 s and < 0.02 deg/s at 120 s, and the errors are those of FKEqb within 1e-4 deg/s."""
    errors, sigmas = bias_convergence_runs("bias", variant="MEKF")
    good = np.all(np.abs(errors) < 3.0 * sigmas, axis=(1, 2)) & np.all(np.abs(errors[:, -1]) < 0.02 * DEG, axis=1)
    assert int(good.sum()) >= 19
    errors_b, _ = bias_convergence_runs("bias", variant="FKEqb")
    assert np.abs(errors - errors_b).max() < 1e-4 * DEG


def test_markov_bias_covariance_reaches_the_stationary_value():
    """With no measurement the Gauss-Markov bias variance tends to s_b^2 tau / 2; the walk's grows."""
    tau, sb = 5.0, 1e-3
    var = {}
    for model in ("markov", "walk"):
        f = MultiplicativeFilter(FilterConfig.from_tuning("MEKF", "recorded", Q_sigma=(1e-4,) * 3 + (sb,) * 3,
                                                          bias_model=model, bias_tau=tau), q0=Q0)
        for _ in range(2000):
            f.propagate((0.0, 0.0, 0.0), 0.05)
        var[model] = f.P[3, 3]
    assert var["markov"] == pytest.approx(sb * sb * tau / 2.0, rel=1e-3)
    assert var["walk"] > 10.0 * var["markov"]


def test_markov_bias_estimate_decays_to_the_initial_bias():
    f = MultiplicativeFilter(FilterConfig.from_tuning("MEKF", "recorded", bias_model="markov", bias_tau=10.0),
                             q0=Q0, b0=(0.01, 0.0, 0.0))
    f._b = [0.02, 0.0, 0.0]  # as after updates that moved it
    for _ in range(200):
        f.propagate((0.0, 0.0, 0.0), 0.05)  # 10 s = tau
    assert f.b[0] == pytest.approx(0.01 + 0.01 * math.exp(-1.0), rel=1e-12)


def test_bad_mekf_parameters_are_refused():
    with pytest.raises(ParameterError, match=r"parameter bias_model = 'drift'"):
        FilterConfig.from_tuning("MEKF", "recorded", bias_model="drift")
    with pytest.raises(ParameterError, match=r"parameter bias_tau = 0.0"):
        FilterConfig.from_tuning("MEKF", "recorded", bias_model="markov", bias_tau=0.0)
    with pytest.raises(ParameterError, match=r"parameter rest_rate = -1.0"):
        FilterConfig.from_tuning("MEKF", "recorded", rest_rate=-1.0)


# -- rest detection ----------------------------------------------------------------------------------------
def _still_table(seconds: float, bias, rate_hz: float = 100.0, seed: int = 5):
    rng = np.random.default_rng(seed)
    q = euler123_to_quaternion(np.radians([2.0, -1.0, 30.0]))
    C = quaternion_to_dcm(q)
    n = int(seconds * rate_hz)
    gyro = np.array(bias) + rng.standard_normal((n, 3)) * 1.7e-3
    acc = C @ np.array([0.0, 0.0, -1.0]) + rng.standard_normal((n, 3)) * 5e-3
    mag = C @ np.array(DEFAULT_M_REF) + rng.standard_normal((n, 3)) * 100.0
    return q, gyro, acc, mag, 1.0 / rate_hz


def test_rest_detection_refines_the_gyro_bias():
    """A still table whose gyro bias is 0.1 deg/s off the initial estimate (``recorded`` preset,
    vectors with the heading mode): with rest detection the bias error is below 0.01 deg/s after
    5 s, where without it (bias learnt through the accelerometer and the heading only) it is
    still above 0.02 deg/s; every sample of the still table is detected as at rest."""
    bias = np.radians([0.1, -0.06, 0.08])
    q, gyro, acc, mag, dt = _still_table(5.0, bias)
    out = {}
    for rest in (0.0, 0.01):
        cfg = FilterConfig.from_tuning("MEKF", "recorded", rest_rate=rest, rest_samples=50.0, rest_sigma=2e-3)
        est = AttitudeEstimator(cfg, "vectors", q0=q, b0=(0.0, 0.0, 0.0),
                                vectors=VectorModel(DEFAULT_M_REF, "heading"))
        for k in range(len(gyro)):
            est.step(Sample(tuple(gyro[k]), None, tuple(acc[k]), tuple(mag[k])), dt)
        out[rest] = (np.abs(est.filter.b - bias).max() / DEG, est.filter.rest_updates)
    assert out[0.01][1] == len(gyro)
    assert out[0.01][0] < 0.01
    assert out[0.0][0] > 0.02 and out[0.0][1] == 0


def test_rest_detection_ignores_motion():
    """A rotation at 0.1 rad/s (above rest_rate) makes no rest update."""
    f = MultiplicativeFilter(FilterConfig.from_tuning("MEKF", "recorded", rest_rate=0.01), q0=Q0)
    for _ in range(500):
        f.propagate((0.1, 0.0, 0.0), 0.01)
    assert f.rest_updates == 0


# -- robustness on synthetic recordings with a disturbance injected ----------------------------------------
def _disturbed_run(weights: dict, translation: bool = False, magnet: bool = False, seconds: float = 30.0,
                   **config):
    """A slow rotation at 100 Hz (our kinematics, gyro noise 1.7e-3 rad/s, accelerometer 5e-3 g,
    magnetometer 100 nT per sample) with, from 10 to 20 s, a horizontal translation (specific force
    0.4 g sin(2 pi t / 2 s) along north) or a magnet (a field of 30 uT east, 20 uT down added in NED).
    Returns the inclination and heading errors (deg) per sample."""
    from fmus.attitude import quaternion_transition

    rng = np.random.default_rng(21)
    dt = 0.01
    w = np.array([0.02, -0.03, 0.05])
    q = euler123_to_quaternion(np.radians([5.0, -3.0, 20.0]))
    cfg = FilterConfig.from_tuning("MEKF", "recorded", S_g=np.eye(3), heading_decoupled=True, **config)
    vectors = VectorModel(DEFAULT_M_REF, "heading", **weights)
    est = AttitudeEstimator(cfg, "vectors", q0=q, vectors=vectors)
    incl, head = [], []
    Phi = quaternion_transition(w, dt)
    for k in range(int(seconds / dt)):
        t = k * dt
        C = quaternion_to_dcm(q)
        f_ned = np.array([0.0, 0.0, -1.0])
        m_ned = np.array(DEFAULT_M_REF, dtype=float)
        if 10.0 <= t < 20.0:
            if translation:
                f_ned = f_ned + [0.4 * math.sin(math.pi * t), 0.0, 0.0]
            if magnet:
                m_ned = m_ned + [0.0, 30000.0, 20000.0]
        out = est.step(Sample(tuple(w + rng.standard_normal(3) * 1.7e-3), None,
                              tuple(C @ f_ned + rng.standard_normal(3) * 5e-3),
                              tuple(C @ m_ned + rng.standard_normal(3) * 100.0)), dt)
        e = rotation_vector_between(np.array(out.q), q)
        e_ned = C.T @ e  # the error in the reference frame: vertical part = heading
        incl.append(math.degrees(math.hypot(e_ned[0], e_ned[1])))
        head.append(math.degrees(abs(e_ned[2])))
        q = Phi @ q
    return np.array(incl), np.array(head)


def test_accelerometer_weight_falls_during_a_translation():
    """Adaptive accelerometer noise (acc_norm_weight = 3 rad/g): through 10 s of 0.4 g translation the
    inclination error stays below 1.5 deg where the plain MEKF's passes 4 deg.

    A horizontal acceleration ``a`` changes the norm of the specific force by about ``a^2 / 2``
    only (0.08 g here) while it tilts its direction by ``a`` rad: the norm is a weak detector of
    horizontal translations, which is why the error is reduced (by a factor above 3), not removed."""
    plain, _ = _disturbed_run({}, translation=True)
    adaptive, _ = _disturbed_run({"acc_norm_weight": 3.0}, translation=True)
    print(f"\ntranslation: max inclination error plain {plain.max():.2f} deg, adaptive {adaptive.max():.2f} deg")
    assert plain.max() > 4.0
    assert adaptive.max() < 1.5
    assert plain.max() > 3.0 * adaptive.max()
    assert adaptive[:1000].max() < 0.5  # and it costs nothing before the disturbance


def test_accelerometer_low_pass_averages_a_translation_out():
    """The accelerometer direction low-passed in the reference frame over 200 samples (2 s): the
    translation back and forth (period 2 s) is attenuated (by about 1/sqrt(1 + (2 pi)^2) = 0.16 in
    direction), the inclination error stays below 2.5 deg where the plain MEKF's passes 4 deg."""
    plain, _ = _disturbed_run({}, translation=True)
    lp, _ = _disturbed_run({}, translation=True, acc_lp_samples=200.0)
    print(f"\ntranslation: max inclination error plain {plain.max():.2f} deg, low-pass {lp.max():.2f} deg")
    assert plain.max() > 4.0
    assert lp.max() < 2.5 and lp.max() < 0.6 * plain.max()


def test_magnetometer_weight_falls_near_a_magnet_and_the_gyro_holds_the_heading():
    """Field-deviation weighting (mag_dev_weight = 5, averaged over 50 samples): near the magnet (its
    field turns the reference 30 deg in azimuth and changes its norm and dip) the heading error stays
    below 2 deg, the gyro carrying it, where the plain MEKF's follows the field past 10 deg."""
    _, plain = _disturbed_run({}, magnet=True)
    _, weighted = _disturbed_run({"mag_dev_weight": 5.0, "mag_dev_samples": 50.0}, magnet=True)
    print(f"\nmagnet: max heading error plain {plain.max():.2f} deg, weighted {weighted.max():.2f} deg")
    assert plain.max() > 10.0
    assert weighted.max() < 2.0
    assert weighted[2500:].max() < 1.0  # back on the true field after the magnet


def test_gyro_scale_noise_grows_the_attitude_variance_with_the_rate():
    """gyro_scale_sigma s adds (s |w|)^2 dt per step to each attitude variance (density)."""
    grown = {}
    for s in (0.0, 0.01):
        f = MultiplicativeFilter(FilterConfig.from_tuning("MEKF", "recorded", S_g=np.eye(3), gyro_scale_sigma=s),
                                 q0=Q0)
        f.P = np.zeros((6, 6))
        f.propagate((0.0, 0.0, 2.0), 0.01)
        grown[s] = f.P[2, 2]
    assert grown[0.01] - grown[0.0] == pytest.approx((0.01 * 2.0) ** 2 * 0.01, rel=1e-9)


# -- the accelerometer low-pass of the specific force (acc_lp_filter) ----------------------------------------
def test_butterworth_coefficients_match_scipy():
    """The second-order Butterworth of time constant tau (cut-off sqrt(2) / (2 pi tau) per sample) has
    scipy.signal.butter's coefficients at that cut-off (bilinear, pre-warped), and unit gain at zero
    frequency."""
    from scipy.signal import butter

    from fmus.estimator.mekf import butterworth_coefficients

    tau = 857.0
    b0, b1, b2, a1, a2 = butterworth_coefficients(tau)
    b, a = butter(2, 2.0 * math.sqrt(2.0) / (2.0 * math.pi * tau))  # Wn relative to Nyquist (0.5 per sample)
    np.testing.assert_allclose([b0, b1, b2], b, rtol=1e-9)
    np.testing.assert_allclose([1.0, a1, a2], a, rtol=1e-9)
    assert (b0 + b1 + b2) / (1.0 + a1 + a2) == pytest.approx(1.0, abs=1e-9)  # 1 + a1 + a2 ~ 1e-5: rounding


def test_strapdown_low_pass_does_not_depend_on_the_estimate():
    """acc_lp_filter = strapdown: the low-passed direction (the vector residual plus h of the prior) is
    the same for two filters started 10 deg apart and corrected differently: the low-pass runs in
    the gyro-only frame, the measurement is a function of the sensor data and the bias estimate alone
    (frozen here: bias sigmas 1e-12 rad/s and 1e-14 rad/s/sqrt(s); with the gated preset's 1e-5 and
    1e-8 the two differ by 1e-8 after 300 samples, through the bias each learns)."""
    rng = np.random.default_rng(3)
    w = np.array([0.3, -0.2, 0.5])
    cfg = FilterConfig.from_tuning("MEKF", "gated", S_g=np.eye(3), acc_lp_samples=50.0,
                                   acc_lp_filter="strapdown", R_sigma=(0.003, 0.003, 0.03),
                                   P0_sigma=(0, 0, 0, 0, 1e-12, 1e-12, 1e-12), Q_sigma=(0, 0, 0, 1e-14, 1e-14, 1e-14))
    filters = [MultiplicativeFilter(cfg, euler0=np.radians(e), vectors=VectorModel(DEFAULT_M_REF, "heading"))
               for e in ((5.0, -3.0, 20.0), (12.0, 4.0, 25.0))]
    q = euler123_to_quaternion(np.radians([5.0, -3.0, 20.0]))
    from fmus.attitude import quaternion_transition

    Phi = quaternion_transition(w, 0.01)
    for k in range(300):
        C = quaternion_to_dcm(q)
        f = C @ (np.array([0.0, 0.0, -1.0]) + [0.3 * math.sin(0.05 * k), 0.0, 0.0]) + rng.standard_normal(3) * 5e-3
        m = C @ np.array(DEFAULT_M_REF, dtype=float)
        seen = []
        for flt in filters:
            h = quaternion_to_dcm(np.array(flt.quaternion())) @ np.array([0.0, 0.0, -1.0])
            flt.update_vectors_sample(tuple(f), tuple(m))
            seen.append(np.array(flt.vector_residual[:3]) + h)
            flt.propagate(tuple(w), 0.01)
        np.testing.assert_allclose(seen[0], seen[1], atol=1e-12)
        q = Phi @ q
    e = [math.degrees(np.linalg.norm(rotation_vector_between(np.array(flt.quaternion()), q))) for flt in filters]
    assert abs(e[0] - e[1]) > 0.01  # the two estimates are not the same (the test is not vacuous)


def test_strapdown_low_pass_of_the_specific_force_averages_a_translation_out():
    """The specific force low-passed in the gyro-only frame by a second-order Butterworth
    (acc_lp_filter = strapdown, 200 samples) beside the first-order low-pass of the direction through
    the prior (the same 200 samples, the same R): through the 0.4 g translation the inclination error
    stays below 2 deg, 15 % under the direction low-pass's and under half the plain MEKF's. (This
    translation's velocity does not come back to zero, so its mean acceleration over a window is
    not zero either: no low-pass removes it all.)"""
    plain, _ = _disturbed_run({}, translation=True)
    lp, _ = _disturbed_run({}, translation=True, acc_lp_samples=200.0)
    sd, _ = _disturbed_run({}, translation=True, acc_lp_samples=200.0, acc_lp_filter="strapdown")
    print(f"\ntranslation: max inclination error plain {plain.max():.2f}, direction low-pass {lp.max():.2f}, "
          f"strapdown Butterworth {sd.max():.2f} deg")
    assert sd.max() < 2.0
    assert sd.max() < 0.85 * lp.max() and sd.max() < 0.5 * plain.max()


def test_bad_acc_lp_filter_is_refused():
    with pytest.raises(ParameterError, match="acc_lp_filter"):
        FilterConfig.from_tuning("MEKF", "recorded", acc_lp_filter="median")


def _moved_field_run(mag_ref_samples: float, seconds: float = 60.0, weight: float = 5.0, scale: float = 1.12,
                     steeper_deg: float = 4.0, **config):
    """Rotation about the vertical at 100 Hz, the gyro's z reading 0.2 deg/s off (the bias frozen at 0: the
    gated preset's bias sigmas), the field ``scale`` times stronger (12 %) and ``steeper_deg`` steeper (4 deg)
    from 10 s on (another place in the room), field-deviation weighting 5 over 50 samples. Returns the
    heading error (deg) and the magnitude deviation per sample."""
    from fmus.attitude import quaternion_transition

    rng = np.random.default_rng(8)
    dt = 0.01
    w = np.array([0.0, 0.0, 0.1])
    q = euler123_to_quaternion(np.radians([2.0, -1.0, 10.0]))
    cfg = FilterConfig.from_tuning("MEKF", "gated", S_g=np.eye(3), heading_decoupled=True,
                                   mag_ref_samples=mag_ref_samples, **config)
    est = AttitudeEstimator(cfg, "vectors", q0=q, vectors=VectorModel(DEFAULT_M_REF, "heading", mag_dev_weight=weight,
                                                                      mag_dev_samples=50.0))
    m0 = np.array(DEFAULT_M_REF, dtype=float)
    dip0, n0 = math.atan2(m0[2], math.hypot(m0[0], m0[1])), np.linalg.norm(m0)
    dip1 = dip0 + math.radians(steeper_deg)
    az = math.atan2(m0[1], m0[0])
    m1 = scale * n0 * np.array([math.cos(dip1) * math.cos(az), math.cos(dip1) * math.sin(az), math.sin(dip1)])
    Phi = quaternion_transition(w, dt)
    head, dev = [], []
    for k in range(int(seconds / dt)):
        C = quaternion_to_dcm(q)
        m = m0 if k * dt < 10.0 else m1
        out = est.step(Sample(tuple(w + [0.0, 0.0, math.radians(0.2)] + rng.standard_normal(3) * 1.7e-3), None,
                              tuple(C @ np.array([0.0, 0.0, -1.0]) + rng.standard_normal(3) * 5e-3),
                              tuple(C @ m + rng.standard_normal(3) * 100.0)), dt)
        e_ned = C.T @ rotation_vector_between(np.array(out.q), q)
        head.append(math.degrees(abs(e_ned[2])))
        dev.append(est.filter.mag_deviation[0])
        q = Phi @ q
    return np.array(head), np.array(dev)


def test_a_field_changed_for_good_is_believed_again_with_a_following_reference():
    """mag_ref_samples = 500 (5 s): after the field moves for good, its deviation from the followed
    reference decays below 0.01 and the magnetometer holds the heading: over the last 20 s the error
    stays at the lag of the heading correction behind the gyro's 0.2 deg/s offset (about 2 deg: the
    offset times the correction's time constant of about 10 s), below 2.5 deg and steady within 0.2 deg;
    with the fixed reference the deviation stays at 0.12, the magnetometer is believed less and the
    heading drifts further (past 3 deg, still growing)."""
    fixed_head, fixed_dev = _moved_field_run(0.0)
    head, dev = _moved_field_run(500.0)
    print(f"\nmoved field: heading error over the last 20 s fixed {fixed_head[-2000:].max():.2f}, following "
          f"{head[-2000:].max():.2f} deg; deviation {fixed_dev[-1]:.3f} / {dev[-1]:.3f}")
    assert abs(fixed_dev[-1] - 0.12) < 0.01 and abs(dev[-1]) < 0.01
    assert fixed_head[-2000:].max() > 3.0 and fixed_head[-1] > fixed_head[-2000] + 0.5
    assert head[-2000:].max() < 2.5 and np.ptp(head[-2000:]) < 0.2
    assert head[:900].max() < 1.0 and fixed_head[:900].max() < 1.0  # the same before the move


def test_bad_mag_ref_samples_is_refused():
    with pytest.raises(ParameterError, match="mag_ref_samples"):
        FilterConfig.from_tuning("MEKF", "recorded", mag_ref_samples=0.5)


def test_disturbance_gate_rejects_a_magnet_and_the_gyro_holds_the_heading():
    """The magnetic-disturbance gate (mag_gate_norm = 0.1, the dip's 10 deg; deviations averaged over 5
    samples, so that the gate shuts before the field has pulled the heading; no field weighting): the
    magnet (10 to 20 s) moves the field's magnitude and dip far past the thresholds, the magnetometer
    is rejected and the gyro holds the heading: the error stays below 1 deg where the plain MEKF's
    follows the field past 10 deg, and below the weighted filter's (weight 5 over 50 samples, which
    still believes the disturbed field a little); before the magnet the gate costs nothing."""
    _, plain = _disturbed_run({}, magnet=True)
    _, weighted = _disturbed_run({"mag_dev_weight": 5.0, "mag_dev_samples": 50.0}, magnet=True)
    _, gated = _disturbed_run({"mag_dev_samples": 5.0}, magnet=True, mag_gate_norm=0.1)
    print(f"\nmagnet: max heading error plain {plain.max():.2f}, weighted {weighted.max():.2f}, "
          f"gated {gated.max():.2f} deg")
    assert plain.max() > 10.0
    assert gated.max() < 1.0 and gated.max() < weighted.max()
    assert abs(gated[:1000].max() - plain[:1000].max()) < 0.05


def test_disturbance_gate_takes_a_lasting_disturbance_as_the_new_field():
    """The gate's time limit (mag_gate_samples = 1000, 10 s at 100 Hz): the field moves for good at 10 s
    (12 % stronger, 4 deg steeper) while the gyro's z reading is 0.2 deg/s off (the bias frozen).
    Without a limit the magnetometer stays rejected and the heading drifts with the offset (past
    5 deg by 60 s); with it the moved field becomes the reference after the limit (once), is believed
    again, and over the last 20 s the heading error stays at the correction's lag (below 2.5 deg,
    steady within 0.2 deg)."""
    from fmus.estimator.mekf import MultiplicativeFilter

    forever, _ = _moved_field_run(0.0, weight=0.0, mag_gate_norm=0.05)
    limited, dev = _moved_field_run(0.0, weight=0.0, mag_gate_norm=0.05, mag_gate_samples=1000.0)
    print(f"\nmoved field: heading error at the end, rejected for good {forever[-1]:.2f}, "
          f"with the time limit {limited[-2000:].max():.2f} deg")
    assert forever[-1] > 5.0 and forever[-1] > forever[-2000] + 2.0
    assert limited[-2000:].max() < 2.5 and np.ptp(limited[-2000:]) < 0.2
    assert abs(dev[-1]) < 0.01
    assert limited[:900].max() < 1.0 and forever[:900].max() < 1.0  # the same before the move
    flt = MultiplicativeFilter(FilterConfig.from_tuning("MEKF", "gated", mag_gate_norm=0.05, mag_gate_samples=3.0),
                               vectors=VectorModel(DEFAULT_M_REF, "heading", mag_dev_samples=1.0))
    m = 1.2 * np.array(DEFAULT_M_REF, dtype=float)
    flags = []
    for _ in range(6):
        flt.update_vectors_sample((0.0, 0.0, -1.0), tuple(m))
        flags.append(flt.mag_disturbed)
    assert flags == [True, True, True, False, False, False] and flt.mag_reacquired == 1


def test_disturbance_gate_keeps_its_count_in_the_state():
    """state() / restore() bring back the gate's count and flags: a restored filter repeats the updates."""
    from fmus.estimator.mekf import MultiplicativeFilter

    flt = MultiplicativeFilter(FilterConfig.from_tuning("MEKF", "gated", mag_gate_norm=0.05, mag_gate_samples=3.0),
                               vectors=VectorModel(DEFAULT_M_REF, "heading", mag_dev_samples=1.0))
    m = tuple(1.2 * np.array(DEFAULT_M_REF, dtype=float))
    flt.update_vectors_sample((0.0, 0.0, -1.0), m)
    saved = flt.state()
    first = []
    for _ in range(3):
        flt.update_vectors_sample((0.0, 0.0, -1.0), m)
        first.append((flt.mag_disturbed, flt.mag_reacquired))
    flt.restore(saved)
    again = []
    for _ in range(3):
        flt.update_vectors_sample((0.0, 0.0, -1.0), m)
        again.append((flt.mag_disturbed, flt.mag_reacquired))
    assert first == again and first[-1] == (False, 1)


def test_weighting_dead_zone_believes_a_field_a_few_percent_off_as_without_the_weighting():
    """The dead zone of the field-deviation weighting (mag_dev_deadband = 0.06, mag_dev_deadband_dip =
    3 deg): the field moves for good at 10 s to one 4 % stronger and 2 deg steeper (another spot of the
    room) while the gyro's z reading is 0.2 deg/s off. Inside the zone the magnetometer's variance is
    R_mag's, so the estimate is the unweighted filter's bit for bit, and the heading stays at the
    correction's lag behind the offset; without the zone the weighting (5) believes the moved field
    less and the heading drifts with the offset (9.5 deg at the end against 2.0)."""
    moved = {"scale": 1.04, "steeper_deg": 2.0}
    plain, _ = _moved_field_run(0.0, weight=0.0, **moved)
    weighted, _ = _moved_field_run(0.0, **moved)
    banded, _ = _moved_field_run(0.0, mag_dev_deadband=0.06, mag_dev_deadband_dip=math.radians(3.0), **moved)
    print(f"\nfield 4 % off: heading error at the end unweighted {plain[-1]:.2f}, weighted {weighted[-1]:.2f}, "
          f"weighted beyond the dead zone {banded[-1]:.2f} deg")
    np.testing.assert_array_equal(banded, plain)
    assert banded[-2000:].max() < 2.5 and weighted[-1] > banded[-1] + 5.0


def test_weighting_dead_zone_still_believes_a_magnet_less():
    """The magnet of the weighting's test (10 to 20 s; it more than doubles the field and turns it far in
    azimuth) is far outside a dead zone of 6 % and 3 deg: with the weighting 5 beyond it the heading
    error stays below 3 deg (2.4; 0.75 without the zone, which the averaged deviation crosses a few
    samples later) where the plain MEKF's follows the field past 10 deg (76), and is back below 1 deg
    after the magnet."""
    _, plain = _disturbed_run({}, magnet=True)
    _, banded = _disturbed_run({"mag_dev_weight": 5.0, "mag_dev_samples": 50.0}, magnet=True, mag_dev_deadband=0.06,
                               mag_dev_deadband_dip=math.radians(3.0))
    print(f"\nmagnet: max heading error plain {plain.max():.2f}, weighted beyond the dead zone {banded.max():.2f} deg")
    assert plain.max() > 10.0
    assert banded.max() < 3.0
    assert banded[2500:].max() < 1.0


def test_weighting_dead_zone_of_zero_is_the_weighting():
    """mag_dev_deadband = mag_dev_deadband_dip = 0 (the default) is the weighting as before, bit for bit."""
    weighted, _ = _moved_field_run(0.0, seconds=20.0)
    zero, _ = _moved_field_run(0.0, seconds=20.0, mag_dev_deadband=0.0, mag_dev_deadband_dip=0.0)
    np.testing.assert_array_equal(zero, weighted)


@pytest.mark.parametrize("name", ["mag_dev_deadband", "mag_dev_deadband_dip"])
def test_bad_weighting_dead_zone_is_refused(name):
    with pytest.raises(ParameterError, match=name):
        FilterConfig.from_tuning("MEKF", "recorded", **{name: -0.01})


@pytest.mark.parametrize("name, value", [("mag_gate_norm", -0.1), ("mag_gate_dip", 0.0), ("mag_gate_samples", -1.0)])
def test_bad_mag_gate_is_refused(name, value):
    with pytest.raises(ParameterError, match=name):
        FilterConfig.from_tuning("MEKF", "recorded", **{name: value})


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("bad", [math.nan, math.inf])
@pytest.mark.parametrize("where", ["propagation", "measurement update"])
def test_a_covariance_not_finite_off_its_diagonal_is_named(where, bad):
    """The covariance check reads the diagonal only (a non-finite element anywhere in the factors of
    the products reaches every diagonal element): one put off the diagonal, between the attitude and
    the bias, is still named, after the propagation and after a vector update of the heading mode."""
    from fmus.estimator.ekf import CovarianceError

    f = _filter("heading")
    f.P = f.P.copy()
    f.P[1, 4] = f.P[4, 1] = bad
    with pytest.raises(CovarianceError, match=rf"at t = 2\.5 s: the covariance is not finite after the {where}"):
        if where == "propagation":
            f.propagate((0.01, 0.0, 0.0), 0.01, t=2.5)
        else:
            C = quaternion_to_dcm(Q0)
            f.vector_update(tuple(C @ np.array([0.0, 0.0, -1.0])), tuple(C @ np.array(DEFAULT_M_REF, float)), t=2.5)


# -- the same filter as the one recorded before the speed rewrite (tests/mekf_reference.py) -----------------
@pytest.fixture(scope="module")
def mekf_reference():
    from mekf_reference import read

    return read()


@pytest.mark.slow
@pytest.mark.parametrize("name", __import__("mekf_reference").CASES)
def test_mekf_reproduces_the_recorded_runs(mekf_reference, name):
    """The MEKF of today against its runs recorded before the speed rewrite (issue #19 point 5): the
    same arithmetic in another order, so rounding only. Over the whole run (56 940 BROAD samples, or
    20 000 Euler samples) every recorded quaternion component within 1e-9, every bias component within
    1e-12 rad/s, the final P within 1e-9 of its largest diagonal element (relative), and the same count
    of rest updates (a decision that rounding moved would show as a larger jump). Rounding alone gives a
    few 1e-13 in the quaternion and 1e-16 rad/s in the bias (printed); a change of the filter's
    arithmetic (a wrong sign, a term left out) gives 1e-6 or more."""
    from mekf_reference import BROAD_01, BROAD_CASES, run_case

    if name in BROAD_CASES and not BROAD_01.is_file():
        pytest.skip("BROAD data not present")
    ref = mekf_reference[name]
    q, b, P, rest = run_case(name)
    assert len(q) == ref["samples"]
    dq = np.abs(q[ref["k"]] - ref["q"]).max()
    db = np.abs(b[ref["k"]] - ref["b"]).max()
    dP = np.abs(P - ref["P"]).max() / np.diagonal(ref["P"]).max()
    print(f"\n{name}: max |dq| {dq:.2e}, max |db| {db:.2e} rad/s, max |dP| / max P_ii {dP:.2e}")
    assert dq < 1e-9
    assert db < 1e-12
    assert dP < 1e-9
    assert rest == ref["rest_updates"]


def _turned_field_run(seconds: float = 30.0, turn_deg: float = 30.0, heading_off_deg: float = 0.0,
                      turn_s: tuple = (10.0, 12.0), **config):
    """The slow rotation of :func:`_disturbed_run` (100 Hz, the same sensor noise), the MEKF with the
    ``recorded`` preset's magnetometer believed more (``R_sigma_3 = 0.03``), the decoupled heading, no
    field weighting; over ``turn_s`` (10 to 12 s) the field turned ``turn_deg`` in azimuth about the vertical, its
    magnitude and dip unchanged (a disturbance no magnitude or dip test sees); the estimate starting
    ``heading_off_deg`` off in heading. Returns the heading error (deg) per sample."""
    from fmus.attitude import quaternion_transition

    rng = np.random.default_rng(21)
    dt = 0.01
    w = np.array([0.02, -0.03, 0.05])
    q = euler123_to_quaternion(np.radians([5.0, -3.0, 20.0]))
    q0 = euler123_to_quaternion(np.radians([5.0, -3.0, 20.0 + heading_off_deg]))
    cfg = FilterConfig.from_tuning("MEKF", "recorded", S_g=np.eye(3), heading_decoupled=True,
                                   R_sigma=(0.01, 0.01, 0.03), **config)
    est = AttitudeEstimator(cfg, "vectors", q0=q0, vectors=VectorModel(DEFAULT_M_REF, "heading"))
    a = math.radians(turn_deg)
    turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    head = []
    Phi = quaternion_transition(w, dt)
    for k in range(int(seconds / dt)):
        C = quaternion_to_dcm(q)
        m_ned = np.array(DEFAULT_M_REF, dtype=float)
        if turn_s[0] <= k * dt < turn_s[1]:
            m_ned = turn @ m_ned
        out = est.step(Sample(tuple(w + rng.standard_normal(3) * 1.7e-3), None,
                              tuple(C @ np.array([0.0, 0.0, -1.0]) + rng.standard_normal(3) * 5e-3),
                              tuple(C @ m_ned + rng.standard_normal(3) * 100.0)), dt)
        e_ned = C.T @ rotation_vector_between(np.array(out.q), q)
        head.append(math.degrees(abs(e_ned[2])))
        q = Phi @ q
    return np.array(head)


def test_innovation_gate_holds_the_heading_through_a_field_turned_in_azimuth():
    """The soft innovation gate (mag_innovation_gate = 3 sigmas): a field turned 30 deg in azimuth for
    2 s, its magnitude and dip unchanged, so that the field weighting and the disturbance gate cannot
    see it: the plain filter's heading follows it past 20 deg, with the gate it stays below 5 deg and is
    back below 1 deg by the end; before the turn the gate costs nothing (within 0.05 deg). (A turn that
    lasts is followed in the end: the bound of a sample's correction grows with the heading's variance,
    which the gated updates leave growing; over 10 s the gated heading reaches the field after about
    8 s, against 1 s without the gate.)"""
    plain = _turned_field_run()
    gated = _turned_field_run(mag_innovation_gate=3.0)
    print(f"\nfield turned 30 deg for 2 s: max heading error plain {plain.max():.2f}, gated {gated.max():.2f} deg; "
          f"at the end {plain[-1]:.2f} / {gated[-1]:.2f}")
    assert plain.max() > 20.0
    assert gated.max() < 5.0 and gated[-500:].max() < 1.0
    assert abs(gated[:1000].max() - plain[:1000].max()) < 0.05


def test_innovation_gate_still_corrects_a_lasting_heading_error():
    """A soft gate has no lock-out: an estimate started 20 deg off in heading (every residual far beyond
    3 sigmas at first) is still corrected, more slowly than without the gate, to below 1 deg within 30 s."""
    plain = _turned_field_run(turn_deg=0.0, heading_off_deg=20.0)
    gated = _turned_field_run(turn_deg=0.0, heading_off_deg=20.0, mag_innovation_gate=3.0)
    first = {name: int(np.argmax(h < 1.0)) / 100.0 for name, h in (("plain", plain), ("gated", gated))}
    print(f"\nstarted 20 deg off: below 1 deg after {first['plain']:.2f} s plain, {first['gated']:.2f} s gated; "
          f"at the end {gated[-1]:.2f} deg")
    assert gated[0] > 19.0 and gated[-1000:].max() < 1.0
    assert first["gated"] > first["plain"]


def test_innovation_gate_of_zero_is_the_filter_without_it():
    np.testing.assert_array_equal(_turned_field_run(seconds=12.0, mag_innovation_gate=0.0),
                                  _turned_field_run(seconds=12.0))


def test_bad_innovation_gate_is_refused():
    with pytest.raises(ParameterError, match="mag_innovation_gate"):
        FilterConfig.from_tuning("MEKF", "recorded", mag_innovation_gate=-1.0)
