"""The plant's sensors: truth when noise-free, noise statistics, seeding."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fmus.attitude import euler123_of_quaternion, euler123_to_quaternion, quaternion_to_dcm, quaternion_to_euler123
from fmus.errors import ParameterError
from fmus.plant.sensors import DEFAULT_M_REF, NOISE_BLOCK, SensorModel, SensorParameters

N = 10_000
DT = 0.05
NOISE_FREE = SensorParameters(nu=(0.0,) * 3, mu=(0.0,) * 3, acc_sigma=0.0, mag_sigma=0.0)
S_G_DOC = (0.999998, 0.001119, -0.001261, -0.000909, 0.999999, 0.000079, 0.002063, 0.001298, 0.999996)


def _state(angles_deg, w=(0.02, -0.03, 0.05)) -> tuple:
    q = euler123_to_quaternion(np.radians(angles_deg))
    return (*q.tolist(), *w)


STATE = _state((-50.0, 28.0, 40.0))


def test_noise_free_sensors_give_the_true_state():
    for angles in [(-50.0, 28.0, 40.0), (179.9, -10.0, -179.9), (10.0, 89.9, -30.0), (0.0, 0.0, 0.0)]:
        state = _state(angles)
        r = SensorModel(NOISE_FREE, seed=3).read(state)
        assert_allclose(r.meas_euler, np.radians(angles), rtol=0, atol=1e-12)
        assert_allclose(r.meas_euler, quaternion_to_euler123(state[:4]), rtol=0, atol=1e-14)
        assert r.meas_euler == euler123_of_quaternion(*state[:4])
        assert r.gyro == state[4:]
        C = quaternion_to_dcm(state[:4])
        assert_allclose(r.acc, C @ [0.0, 0.0, -1.0], rtol=0, atol=1e-15)  # g
        assert_allclose(r.mag, C @ np.array(DEFAULT_M_REF), rtol=0, atol=1e-10)  # nT


def test_accelerometer_at_rest_and_level_reads_minus_one_g_down():
    r = SensorModel(NOISE_FREE, seed=0).read((0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    assert r.acc == (0.0, 0.0, -1.0)
    assert r.mag == DEFAULT_M_REF


def test_gyro_raw_model_inverts_the_estimators_calibration():
    bias = (1e-3, -2e-3, 5e-4)
    params = SensorParameters(nu=(0.0,) * 3, mu=(0.0,) * 3, bias=bias, S_g=S_G_DOC, acc_sigma=0.0, mag_sigma=0.0)
    r = SensorModel(params, seed=0).read(STATE)
    S_g = np.array(S_G_DOC).reshape(3, 3)
    # the estimator's model (4.2): w = S_g w_g - b
    assert_allclose(S_g @ np.array(r.gyro) - np.array(bias), STATE[4:], rtol=0, atol=1e-17)


def test_plant_estimator_and_attitude_module_share_one_euler_conversion():
    """The plant's angle sensor, the estimator's h(q) and the attitude module give the same bits."""
    from fmus.attitude import dcm_to_euler123
    from fmus.estimator.measurements import euler_measurement, euler_measurement_and_jacobian

    rng = np.random.default_rng(11)
    model = SensorModel(NOISE_FREE, 1)
    for _ in range(500):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        angles = euler123_of_quaternion(*q)
        assert angles == euler_measurement(q) == euler_measurement_and_jacobian(q)[0]
        assert angles == tuple(quaternion_to_euler123(q)) == tuple(dcm_to_euler123(quaternion_to_dcm(q)))
        assert model.read(np.concatenate([q, np.zeros(3)]), DT).meas_euler == angles


def _samples(params: SensorParameters, seed: int = 5, state=STATE) -> dict[str, np.ndarray]:
    model = SensorModel(params, seed)
    rows = [model.read(state, DT) for _ in range(N)]
    return {name: np.array([getattr(r, name) for r in rows]) for name in ("meas_euler", "gyro", "acc", "mag", "bias")}


def _check_noise(errors: np.ndarray, sigma: float) -> None:
    # 4 standard errors: sample mean sigma/sqrt(N) = 1 % of sigma, sample sigma sigma/sqrt(2N) = 0.71 %
    assert abs(errors.mean()) < 4.0 * sigma / math.sqrt(N)
    assert abs(errors.std(ddof=1) / sigma - 1.0) < 4.0 / math.sqrt(2 * N)


def test_noise_statistics_match_the_sigmas():
    params = SensorParameters()  # the chapter-6 nu, mu and the raw-sensor defaults
    s = _samples(params)
    true = euler123_of_quaternion(*STATE[:4])
    C = quaternion_to_dcm(STATE[:4])
    acc_true = C @ [0.0, 0.0, -1.0]
    mag_true = C @ np.array(DEFAULT_M_REF)
    for i in range(3):
        _check_noise(s["meas_euler"][:, i] - true[i], params.nu[i])
        _check_noise(s["gyro"][:, i] - STATE[4 + i], params.mu[i])
        _check_noise(s["acc"][:, i] - acc_true[i], params.acc_sigma)
        _check_noise(s["mag"][:, i] - mag_true[i], params.mag_sigma)
    # independent channels: sample correlations within 4 / sqrt(N)
    channels = np.column_stack([s["meas_euler"], s["gyro"], s["acc"], s["mag"]])
    corr = np.corrcoef(channels, rowvar=False)
    assert np.max(np.abs(corr - np.eye(12))) < 4.0 / math.sqrt(N)


def test_bias_random_walk_increments_have_the_density_sigma():
    walk = 1e-4  # rad/s/sqrt(s)
    params = SensorParameters(bias_walk=walk)
    s = _samples(params)
    increments = np.diff(s["bias"], axis=0)
    for i in range(3):
        _check_noise(increments[:, i], walk * math.sqrt(DT))
    # the gyro reads the walked bias
    assert_allclose(s["gyro"].mean(axis=0) - np.array(STATE[4:]) - s["bias"].mean(axis=0), 0.0,
                    atol=4.0 * params.mu[0] / math.sqrt(N))


def test_first_sample_uses_the_initial_bias():
    params = SensorParameters(nu=(0.0,) * 3, mu=(0.0,) * 3, bias=(1e-3, 0.0, 0.0), bias_walk=1.0)
    r = SensorModel(params, seed=1).read(STATE, 0.0)
    assert r.bias == (1e-3, 0.0, 0.0)


def test_measured_angles_are_wrapped():
    state = _state((0.0, 0.0, 180.0))
    params = SensorParameters(nu=(0.0, 0.0, 0.1))
    model = SensorModel(params, seed=2)
    psi = np.array([model.read(state).meas_euler[2] for _ in range(200)])
    assert np.all(psi > -math.pi) and np.all(psi <= math.pi)
    assert np.any(psi < 0.0) and np.any(psi > 0.0)  # both sides of the cut


def test_same_seed_gives_bit_identical_readings_and_another_seed_does_not():
    params = SensorParameters(bias_walk=1e-4)
    a = [SensorModel(params, 42).read(STATE, DT) for _ in range(1)]
    m1, m2, m3 = SensorModel(params, 42), SensorModel(params, 42), SensorModel(params, 43)
    r1 = [m1.read(STATE, DT) for _ in range(100)]
    r2 = [m2.read(STATE, DT) for _ in range(100)]
    r3 = [m3.read(STATE, DT) for _ in range(100)]
    assert r1 == r2
    assert r1[0] == a[0]
    assert all(x.meas_euler != y.meas_euler and x.gyro != y.gyro for x, y in zip(r1, r3))


def test_each_sample_draws_one_fixed_block_whatever_the_sigmas():
    m1 = SensorModel(NOISE_FREE, seed=9)
    m2 = SensorModel(SensorParameters(), seed=9)
    for _ in range(3):
        m1.read(STATE, DT)
        m2.read(STATE, DT)
    expected = np.random.Generator(np.random.PCG64(9))
    expected.standard_normal(3 * NOISE_BLOCK)
    nxt = expected.standard_normal(NOISE_BLOCK)
    r = m2.read(STATE, DT)
    assert r.gyro[0] == STATE[4] + m2.params.mu[0] * nxt[3]


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(nu=(-1e-3, 0.0, 0.0)), "nu_phi"),
        (dict(mu=(0.0, 0.0, math.nan)), "mu_z"),
        (dict(acc_sigma=-1.0), "acc_sigma"),
        (dict(mag_sigma=math.inf), "mag_sigma"),
        (dict(bias_walk=-1e-5), "bias_walk"),
        (dict(bias=(0.0, math.nan, 0.0)), "bias_y"),
        (dict(m_ref=(1.0, 2.0, math.inf)), "m_ref_d"),
        (dict(S_g=(1.0, 0, 0, 0, 1.0, 0, 0, 0, math.nan)), "S_g_33"),
        (dict(S_g=(1.0, 0, 0, 0, 1.0, 0, 0, 0, 0.0)), "S_g_11 .. S_g_33"),
    ],
)
def test_bad_sensor_parameters_raise_naming_the_parameter(kwargs, name):
    with pytest.raises(ParameterError, match=r"^parameter " + name):
        SensorParameters(**kwargs)


def test_negative_seed_is_refused():
    with pytest.raises(ParameterError, match=r"^parameter seed = -1 "):
        SensorModel(SensorParameters(), -1)
