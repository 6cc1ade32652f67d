"""Bench mode: recordings, conventions, self-alignment, error measures, the player FMU and the runner."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from fmus.attitude import euler123_to_quaternion, quaternion_to_dcm, rotation_vector_between
from fmus.estimator.alignment import AlignmentError, detect_still_interval, self_align
from fmus.player.recording import (G0, Recording, RecordingError, hamilton_product, ours_to_reference_quaternion,
                                   read_broad_mat, read_recording, read_recording_csv, reference_to_ours_quaternion,
                                   write_recording_csv)
from orchestrator.bench import (BenchError, BenchOptions, adapted_sigmas, align_recording, error_angles, error_rmse,
                                magnetic_north_check, run_bench, run_core, sample_counts)
from synthetic_recording import synthesize_recording  # tests/synthetic_recording.py

DEG = math.pi / 180.0
BROAD = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
BROAD_01 = BROAD / "01_undisturbed_slow_rotation_A.mat"


def _unit_quaternions(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _hamilton_matrix(q_wxyz) -> np.ndarray:
    """Rotation matrix of a Hamilton quaternion (w, x, y, z), written out independently."""
    w, x, y, z = q_wxyz
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# -- conventions ---------------------------------------------------------------------------------
def test_our_quaternion_read_as_hamilton_rotates_body_into_ned():
    """C(q)^T (our 2.10, reference -> body) is the Hamilton rotation matrix of (eta, e1, e2, e3)."""
    for q in _unit_quaternions(50, 1):
        np.testing.assert_allclose(quaternion_to_dcm(q).T, _hamilton_matrix((q[3], q[0], q[1], q[2])), atol=1e-15)


def test_enu_body_to_reference_conversion_is_T_C_transpose():
    """BROAD's convention: R_ENU<-body = T C^T with T = [[0,1,0],[1,0,0],[0,0,-1]] (swap x, y, negate z)."""
    T = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    q = _unit_quaternions(50, 2)
    q_rec = ours_to_reference_quaternion(q, "ENU", "body-to-reference")
    for qo, qr in zip(q, q_rec):
        assert qr[0] >= 0.0
        np.testing.assert_allclose(_hamilton_matrix(qr), T @ quaternion_to_dcm(qo).T, atol=1e-14)
    # reference-to-body is the inverse rotation
    q_inv = ours_to_reference_quaternion(q, "ENU", "reference-to-body")
    for qo, qi in zip(q, q_inv):
        np.testing.assert_allclose(_hamilton_matrix(qi), quaternion_to_dcm(qo) @ T, atol=1e-14)


@pytest.mark.parametrize("frame", ["NED", "ENU"])
@pytest.mark.parametrize("convention", ["body-to-reference", "reference-to-body"])
def test_conversion_round_trip(frame, convention):
    q = _unit_quaternions(100, 3)
    q = np.where(q[:, 3:] < 0.0, -q, q)
    back = reference_to_ours_quaternion(ours_to_reference_quaternion(q, frame, convention), frame, convention)
    np.testing.assert_allclose(back, q, atol=1e-15)


def test_gravity_and_field_through_the_converted_reference():
    """Specific force up and a NED field, seen through a body -> ENU quaternion, come out in ENU."""
    q = euler123_to_quaternion(np.radians([20.0, -35.0, 140.0]))
    C = quaternion_to_dcm(q)
    f_body = C @ [0.0, 0.0, -1.0]
    m_ned = np.array([13000.0, 2000.0, 39000.0])
    R = _hamilton_matrix(ours_to_reference_quaternion(q, "ENU"))
    np.testing.assert_allclose(R @ f_body, [0.0, 0.0, 1.0], atol=1e-14)
    np.testing.assert_allclose(R @ (C @ m_ned), [2000.0, 13000.0, -39000.0], atol=1e-9)


# -- error measures ------------------------------------------------------------------------------------
def _rot(axis, angle_deg) -> np.ndarray:
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    h = 0.5 * math.radians(angle_deg)
    return np.r_[math.cos(h), math.sin(h) * a]


def test_pure_heading_error():
    """Estimate = truth turned 10 deg about the reference vertical: total 10, heading 10, inclination 0."""
    truth = _rot([0.3, -0.5, 0.8], 70.0)
    est = hamilton_product(_rot([0, 0, 1], 10.0), truth)
    total, heading, inclination = error_angles(est[None], truth[None])
    assert total[0] / DEG == pytest.approx(10.0, abs=1e-12)
    assert heading[0] / DEG == pytest.approx(10.0, abs=1e-12)
    assert inclination[0] / DEG == pytest.approx(0.0, abs=1e-6)


def test_pure_tilt_error():
    """Estimate = truth tilted 5 deg about a horizontal reference axis: total 5, heading 0, inclination 5."""
    truth = _rot([0.3, -0.5, 0.8], 70.0)
    est = hamilton_product(_rot([1, 1, 0], 5.0), truth)
    total, heading, inclination = error_angles(est[None], truth[None])
    assert total[0] / DEG == pytest.approx(5.0, abs=1e-12)
    assert heading[0] / DEG == pytest.approx(0.0, abs=1e-12)
    assert inclination[0] / DEG == pytest.approx(5.0, abs=1e-12)


def test_rmse_skips_nan_and_uses_the_movement_mask():
    truth = np.tile(_rot([0, 1, 0], 30.0), (4, 1))
    est = np.array([hamilton_product(_rot([0, 0, 1], a), truth[0]) for a in (2.0, 4.0, 100.0, 6.0)])
    truth[1] = np.nan
    r = error_rmse(est, truth, movement=np.array([True, True, False, True]))
    assert r["samples"] == 2
    assert r["heading_rmse_deg"] == pytest.approx(math.sqrt((4.0 + 36.0) / 2.0), abs=1e-9)
    assert r["inclination_rmse_deg"] == pytest.approx(0.0, abs=1e-5)


# -- recordings ---------------------------------------------------------------------------------------
def _write_own_units(path: Path, rec: Recording) -> None:
    """The recording in m/s^2, uT, deg/s, quaternion columns scalar last, reference-to-body, ENU."""
    q = ours_to_reference_quaternion(rec.q_ref, "ENU", "reference-to-body")
    data = np.column_stack((rec.time, np.degrees(rec.gyro), rec.acc * G0, rec.mag / 1000.0, q[:, 1:], q[:, :1],
                            rec.movement.astype(float)))
    header = ("# airbearing recording 1\n# frame: ENU\n# quaternion: reference-to-body\n# gyro_unit: deg/s\n"
              "# acc_unit: m/s^2\n# mag_unit: uT\n# source: test\n"
              "time,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z,q_ref_x,q_ref_y,q_ref_z,q_ref_w,movement\n")
    with open(path, "w") as f:
        f.write(header)
        np.savetxt(f, data, delimiter=",", fmt="%.17g")


def test_csv_in_the_recordings_own_units_reads_back_in_ours(tmp_path):
    rec = synthesize_recording(duration_s=3.0, still_s=1.0, seed=4)
    _write_own_units(tmp_path / "r.csv", rec)
    back = read_recording_csv(tmp_path / "r.csv")
    np.testing.assert_allclose(back.gyro, rec.gyro, rtol=1e-14, atol=1e-18)
    np.testing.assert_allclose(back.acc, rec.acc, rtol=1e-14)
    np.testing.assert_allclose(back.mag, rec.mag, rtol=1e-14)
    np.testing.assert_allclose(back.q_ref, rec.q_ref, atol=1e-15)
    assert back.frame == "ENU" and back.quaternion == "reference-to-body"
    assert back.timing()["uniform"] and back.timing()["sample_rate_hz"] == pytest.approx(2000.0 / 7.0)


def test_csv_errors_name_the_problem(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("time,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y\n0,0,0,0,0,0,1,1,0\n")
    with pytest.raises(RecordingError, match=r"missing column\(s\) mag_z"):
        read_recording_csv(p)
    p.write_text("# acc_unit: furlong\ntime,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z\n0,0,0,0,0,0,1,1,0,0\n")
    with pytest.raises(RecordingError, match=r"acc_unit 'furlong' is not one of g, m/s\^2"):
        read_recording_csv(p)
    p.write_text("time,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z,q_ref_w,q_ref_x,q_ref_y,q_ref_z\n"
                 "0,0,0,0,0,0,1,1,0,0,1,0,0,0\n1,0,0,0,0,0,1,1,0,0,1,0,0,0\n")
    with pytest.raises(RecordingError, match=r"needs the header keys 'frame'"):
        read_recording_csv(p)
    head = "time,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z\n"
    p.write_text(head + "0,0,0,0,0,0,1,1,0,0\n0.1,0,0\n")
    with pytest.raises(RecordingError, match=r"bad.csv: line 3 has 3 values where the header names 10 columns"):
        read_recording_csv(p)
    p.write_text("# a comment\n" + head + "0,0,0,0,0,0,1,1,0,0\n0.1,0,0,x1,0,0,1,1,0,0\n")
    with pytest.raises(RecordingError, match=r"line 4, column gyro_z: 'x1' is not a number"):
        read_recording_csv(p)
    p.write_text(head + "0,0,0,0,nan,0,1,1,0,0\n0.1,0,0,0,nan,0,1,1,0,0\n")
    with pytest.raises(RecordingError, match=r"column\(s\) acc_x hold no number"):
        read_recording_csv(p)


def test_csv_as_other_tools_write_it(tmp_path):
    """A spreadsheet's byte-order mark and R's quoted column names are read as the plain file; a clock in
    ms or us is read by its time_unit; semicolons, tabs and an unnamed column are refused with the fix."""
    rec = synthesize_recording(duration_s=2.0, still_s=1.0, seed=4)
    plain = write_recording_csv(tmp_path / "plain.csv", rec)
    text = plain.read_text()
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("time,"))
    (tmp_path / "bom.csv").write_text(text, encoding="utf-8-sig")
    quoted = lines[:header] + [",".join(f'"{c}"' for c in lines[header].split(","))] + lines[header + 1:]
    (tmp_path / "quoted.csv").write_text("\n".join(quoted) + "\n")
    for name in ("bom.csv", "quoted.csv"):
        back = read_recording_csv(tmp_path / name)
        np.testing.assert_array_equal(back.time, read_recording_csv(plain).time)
        np.testing.assert_array_equal(back.mag, read_recording_csv(plain).mag)
    for k, value, message in ((5, "x", r"data row 5 \(t = .* s\) has the same time as the row before it"),
                              (7, "-1", r"data row 7 \(t = -1.0 s\) has an earlier time than the row before it"),
                              (3, "nan", r"data row 3 has time nan")):
        rows = lines[header + 1:]
        cells = rows[k - 1].split(",")
        cells[0] = rows[k - 2].split(",")[0] if value == "x" else value
        rows[k - 1] = ",".join(cells)
        (tmp_path / "time.csv").write_text("\n".join(lines[:header + 1] + rows) + "\n")
        with pytest.raises(RecordingError, match=r"time must be finite and strictly increasing: " + message):
            read_recording_csv(tmp_path / "time.csv")
    for unit, scale in (("ms", 1e3), ("us", 1e6)):
        rows = [",".join([repr(float(v.split(",", 1)[0]) * scale), v.split(",", 1)[1]]) for v in lines[header + 1:]]
        (tmp_path / "clock.csv").write_text("\n".join(lines[:header] + [f"# time_unit: {unit}", lines[header]] + rows))
        np.testing.assert_allclose(read_recording_csv(tmp_path / "clock.csv").time, rec.time, rtol=1e-12, atol=1e-15)
    (tmp_path / "clock.csv").write_text(text.replace("time,", "# time_unit: min\ntime,", 1))
    with pytest.raises(RecordingError, match=r"time_unit 'min' is not one of s, ms, us"):
        read_recording_csv(tmp_path / "clock.csv")
    for mark, what in ((";", "semicolons"), ("\t", "tabs")):
        (tmp_path / "sep.csv").write_text(text.replace(",", mark))
        with pytest.raises(RecordingError, match=f"the header line is separated by {what}: the format is comma-sep"):
            read_recording_csv(tmp_path / "sep.csv")
    (tmp_path / "dup.csv").write_text("\n".join(lines[:header] + [lines[header] + ",gyro_x"] +
                                                [row + ",0" for row in lines[header + 1:]]))
    with pytest.raises(RecordingError, match=r"column 'gyro_x' appears twice in the header line \(columns 2 and "):
        read_recording_csv(tmp_path / "dup.csv")
    (tmp_path / "upper.csv").write_text("\n".join(lines[:header] + [lines[header].upper()] + lines[header + 1:]))
    with pytest.raises(RecordingError, match=r"\(the names are lower case with '_': TIME -> time, GYRO_X -> gyro_x"):
        read_recording_csv(tmp_path / "upper.csv")
    (tmp_path / "index.csv").write_text("\n".join(lines[:header] + ["," + lines[header]] +
                                                  [f"{k},{v}" for k, v in enumerate(lines[header + 1:])]))
    with pytest.raises(RecordingError, match=r"column 1 of the header line has no name .*index=False"):
        read_recording_csv(tmp_path / "index.csv")


def test_files_that_are_not_a_csv_recording_say_what_they_are(tmp_path):
    """A folder, a workbook (zip), a binary file, UTF-16 and Latin-1 text: each one line saying what it is and
    what to do, none a UnicodeDecodeError (an .xlsx was a traceback)."""
    import zipfile

    (tmp_path / "trial.mat").mkdir()
    with zipfile.ZipFile(tmp_path / "book.xlsx", "w") as z:
        z.writestr("xl/workbook.xml", "<workbook/>")
    for name in ("model.fmu", "data.zip"):
        with zipfile.ZipFile(tmp_path / name, "w") as z:
            z.writestr("modelDescription.xml", "<fmiModelDescription/>")
    (tmp_path / "bin.csv").write_bytes(b"\x00\x01\x02\x03")
    (tmp_path / "u16.csv").write_text("time,gyro_x\n0,0\n", encoding="utf-16")
    (tmp_path / "latin.csv").write_bytes("# source: caf\u00e9\ntime,gyro_x\n".encode("latin-1"))
    for name, message in (("trial.mat", r"is a folder, not a file: name the recording file"),
                          ("book.xlsx", r"a zip archive .*export it as CSV"),
                          ("model.fmu", r"an FMU, not a recording: a recording is a CSV text file or a BROAD .mat"),
                          ("data.zip", r"a zip archive, not a CSV text file: unzip it"),
                          ("bin.csv", r"a binary file, not a CSV text file"),
                          ("u16.csv", r"UTF-16 text: save the CSV as UTF-8"),
                          ("latin.csv", r"not UTF-8 text .*save the CSV as UTF-8")):
        with pytest.raises(RecordingError, match=message):
            read_recording(tmp_path / name)
    with pytest.raises(RecordingError, match=r"is a folder, not a file"):
        read_recording_csv(tmp_path)


def test_a_bad_option_is_refused_before_the_run_naming_it(tmp_path):
    """A value the estimator refuses is a BenchError naming the parameter before any FMU is built (not the FMU's
    failed initialisation); an output path that is a file is refused too."""
    rec = write_recording_csv(tmp_path / "r.csv", synthesize_recording(duration_s=3.0, still_s=2.0, seed=3))
    with pytest.raises(BenchError, match=r"estimator parameter mag_dev_weight = -1.0 is not allowed: it must be a "
                                         r"finite number >= 0") as info:
        run_bench(rec, tmp_path / "out", BenchOptions(mag_dev_weight=-1.0), fmu_dir=tmp_path / "no-fmus")
    assert (info.value.parameter, info.value.value) == ("mag_dev_weight", -1.0)
    assert not (tmp_path / "no-fmus").exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(BenchError, match=r"file is a file: the bench writes its results into a folder"):
        run_bench(rec, tmp_path / "file", BenchOptions())


@pytest.mark.parametrize("name, value, says", [("rest_rate", "a", "a number"), ("acc_lp_samples", "x", "a number (or None)"),
                                               ("align", "no", "True or False"), ("record_all", 1, "True or False"),
                                               ("bias_tau", True, "a number")])
def test_an_option_of_the_wrong_type_is_named_when_made(name, value, says):
    """An option of the wrong type is refused when the options are made, naming it: a string for a number
    had been "could not convert string to float: 'a'" at the run, and align = "no" (a string, so true)
    had run the self-alignment; numpy's numbers and booleans are taken."""
    with pytest.raises(BenchError, match=rf"^bench option {name} = {value!r} is not allowed: it must be "
                                         rf"{re.escape(says)}$") as info:
        BenchOptions(**{name: value})
    assert (info.value.parameter, info.value.value) == (name, value)
    assert BenchOptions(rest_rate=np.float64(0.01), align=np.bool_(False), mag_dev_samples=None).align == False  # noqa: E712


def test_run_bench_and_read_recording_name_a_wrong_argument(tmp_path):
    """run_bench(None, ...) and read_recording(None) were "expected str, bytes or os.PathLike object, not
    NoneType"; options given as a dict, "'dict' object has no attribute 'source'". Refused before the
    output folder is made."""
    from fmus.player.recording import RecordingError, read_recording

    with pytest.raises(BenchError, match=r"run_bench needs the recording's path \(str or Path\), not NoneType"):
        run_bench(None, tmp_path / "out")
    with pytest.raises(TypeError, match=r"run_bench's options must be a BenchOptions .* not dict"):
        run_bench(tmp_path / "r.csv", tmp_path / "out", {"align": False})
    assert not (tmp_path / "out").exists()
    with pytest.raises(RecordingError, match=r"a recording is named by its file's path \(str or Path\), not int"):
        read_recording(42)


def test_jittered_or_rounded_stamps_are_replayed_on_the_uniform_grid_and_a_gap_is_named():
    """Stamps rounded to the millisecond or jittered by a fifth of a step (a logger's clock) are replayed on the
    least-squares grid: the core's attitude as from the exact stamps (to 1e-5 in the quaternion, 1e-3 deg: the
    period fitted to 600 stamps jittered by +-2 ms is the exact one to 5e-6, and the attitude integrates it; measured
    1.4e-6, 1.4e-8 for the rounded stamps); a missing sample, or stamps that
    drift, are refused naming where; the player FMU, which replays stamps as they are, is refused jitter."""
    import dataclasses

    from orchestrator.bench import uniform_grid

    rec = synthesize_recording(duration_s=6.0, still_s=2.0, sample_rate=100.0, seed=4)
    same, timing = uniform_grid(rec)
    assert same is rec and "regridded" not in timing
    options = BenchOptions()
    al, _ = align_recording(rec, options)
    exact = run_core(rec, options, al)
    rng = np.random.default_rng(1)
    for stamps in (np.round(rec.time, 3) + 1e-4 * (np.arange(len(rec)) % 3),
                   rec.time + rng.uniform(-2e-3, 2e-3, len(rec))):
        grid, timing = uniform_grid(dataclasses.replace(rec, time=stamps))
        assert timing["regridded"] and 0.0 < timing["jitter_s"] <= 0.25 * timing["period_s"]
        assert timing["uniform"] and timing["sample_rate_hz"] == pytest.approx(100.0, rel=1e-5)
        np.testing.assert_allclose(run_core(grid, options, al), exact, rtol=0, atol=1e-5)
        with pytest.raises(BenchError, match=r"jittered .* use source 'table'"):
            uniform_grid(dataclasses.replace(rec, time=stamps), "fmu")
    gap = np.concatenate((rec.time[:300], rec.time[301:]))
    gapped = dataclasses.replace(rec, time=gap, gyro=rec.gyro[1:], acc=rec.acc[1:], mag=rec.mag[1:], q_ref=rec.q_ref[1:],
                                 movement=rec.movement[1:])
    with pytest.raises(BenchError, match=r"the step from data row 300 \(t = 2.99 s\) to row 301 is 0.02 s where the "
                                         r"median step is 0.01 s: a sample missing or repeated; a missing sample is a "
                                         r"row of nan"):
        uniform_grid(gapped)
    # stamps rounded to a clock coarser than the step (833 Hz in whole ms: 1, 1, 1, 1, 2 ms): not a lost sample
    coarse = np.round(np.arange(len(rec)) * 1.2e-3, 3)
    with pytest.raises(BenchError, match=r"the steps are 0.001, 0.002 s around a mean step of 0.0012 s: a clock "
                                         r"that rounds the stamps to about 0.001 s, too coarse for this rate"):
        uniform_grid(dataclasses.replace(rec, time=coarse))
    drift = rec.time + 0.008 * np.sin(np.linspace(0.0, 3.0, len(rec)))  # 0.48 of a step off the fitted grid
    with pytest.raises(BenchError, match=r"drift up to .* resample the recording to a uniform rate"):
        uniform_grid(dataclasses.replace(rec, time=drift))


def test_a_mat_file_that_is_not_a_whole_broad_trial_is_named(tmp_path):
    """A .mat with BROAD's fields but a reference one row short (a traceback deep in the error measures), or a
    zero sampling rate: one RecordingError naming the field."""
    import scipy.io

    n = 200
    fields = {"imu_gyr": np.zeros((n, 3)), "imu_acc": np.tile([0.0, 0.0, 9.81], (n, 1)),
              "imu_mag": np.tile([20.0, 0.0, 40.0], (n, 1)), "opt_quat": np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
              "movement": np.ones(n), "sampling_rate": 100.0}
    scipy.io.savemat(tmp_path / "whole.mat", fields)
    assert len(read_broad_mat(tmp_path / "whole.mat")) == n
    scipy.io.savemat(tmp_path / "short.mat", {**fields, "opt_quat": fields["opt_quat"][:-5]})
    with pytest.raises(RecordingError, match=r"opt_quat is 195 x 4 where a BROAD trial has 200 x 4"):
        read_broad_mat(tmp_path / "short.mat")
    scipy.io.savemat(tmp_path / "rate.mat", {**fields, "sampling_rate": 0.0})
    with pytest.raises(RecordingError, match=r"sampling_rate 0.0 is not a rate in Hz"):
        read_broad_mat(tmp_path / "rate.mat")


def test_a_magnetometer_in_another_unit_is_warned_about():
    """A magnetometer in uT (or G, mG) read as nT: one warning naming the magnitude and the unit to declare; an
    Earth-like field (41 600 nT) none, and a magnitude no unit explains a warning without a guess."""
    import dataclasses

    from orchestrator.bench import magnetometer_check

    rec = synthesize_recording(duration_s=4.0, still_s=3.0, seed=7)
    al, _ = align_recording(rec, BenchOptions())
    assert magnetometer_check(rec, al) == []
    for scale, unit in ((1e-3, "uT"), (1e-5, "G"), (1e-2, "mG")):
        (warning,) = magnetometer_check(dataclasses.replace(rec, mag=rec.mag * scale), al)
        assert warning.startswith("magnetometer: at rest it reads ") and f"declare '# mag_unit: {unit}'" in warning
    (odd,) = magnetometer_check(dataclasses.replace(rec, mag=rec.mag * 1e-8), None)
    assert "over the recording" in odd and "check mag_unit" in odd


def test_a_clock_read_1000_times_too_slow_is_warned_about(tmp_path):
    """A recording whose time column is in ms but read as s (0.05 Hz): a warning naming time_unit; the same
    recording declared in ms, and a 20-Hz one, give none."""
    import dataclasses

    from orchestrator.bench import sample_rate_check

    rec = synthesize_recording(duration_s=4.0, still_s=2.0, sample_rate=50.0, seed=1)
    assert sample_rate_check(rec) == []
    slow = dataclasses.replace(rec, time=rec.time * 1000.0)
    (warning,) = sample_rate_check(slow)
    assert "0.05 Hz, a sample every 20 s" in warning and "'# time_unit: ms'" in warning
    declared = dataclasses.replace(slow, meta={"time_unit": "s"})
    assert "its time_unit is 's'" in sample_rate_check(declared)[0]
    assert sample_rate_check(synthesize_recording(duration_s=4.0, still_s=2.0, sample_rate=20.0, seed=1)) == []


def test_csv_magnetometer_in_gauss_and_accelerometer_in_mg(tmp_path):
    """Units many MEMS parts report in: G and mG (1e5 and 100 nT), mg (1e-3 g)."""
    p = tmp_path / "units.csv"
    p.write_text("# acc_unit: mg\n# mag_unit: G\ntime,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z\n"
                 "0,0,0,0,0,0,-1000,0.2,0,0.4\n0.1,0,0,0,0,0,-1000,0.2,0,0.4\n")
    rec = read_recording_csv(p)
    np.testing.assert_allclose(rec.acc[0], (0.0, 0.0, -1.0), rtol=1e-15)
    np.testing.assert_allclose(rec.mag[0], (20000.0, 0.0, 40000.0), rtol=1e-15)
    p.write_text(p.read_text().replace("# mag_unit: G", "# mag_unit: mG").replace("0.2,0,0.4", "200,0,400"))
    np.testing.assert_allclose(read_recording_csv(p).mag[0], (20000.0, 0.0, 40000.0), rtol=1e-15)


def test_a_csv_with_units_in_its_column_names_is_told_where_units_go(tmp_path):
    """'gyro_x [deg/s]' or 'acc_x (g)', as many loggers write them: the missing columns are named with each
    one's unit-suffixed match and the header keys that declare units; lower-case hints still come first."""
    from fmus.player.recording import RecordingError

    p = tmp_path / "units.csv"
    p.write_text("time [s],gyro_x [deg/s],gyro_y [deg/s],gyro_z [deg/s],acc_x (g),acc_y (g),acc_z (g),"
                 "mag_x [uT],mag_y [uT],mag_z [uT]\n0,0,0,0,0,0,-1,20,0,40\n0.1,0,0,0,0,0,-1,20,0,40\n")
    with pytest.raises(RecordingError, match=r"\(a unit is not part of a column's name: time \[s\] -> time, "
                                             r"gyro_x \[deg/s\] -> gyro_x, gyro_y \[deg/s\] -> gyro_y, \.\.\.; units "
                                             r"go in the header keys, e\.g\. '# gyro_unit: deg/s'"):
        read_recording_csv(p)
    p.write_text(p.read_text().replace("time [s]", "Time"))
    with pytest.raises(RecordingError, match=r"the names are lower case with '_': Time -> time\)"):
        read_recording_csv(p)


@pytest.mark.skipif(not BROAD_01.is_file(), reason="BROAD data not present")
def test_broad_reader_and_its_magnetic_north():
    """The BROAD ENU frame is aligned with magnetic north (within a few degrees): no heading offset to remove."""
    rec = read_broad_mat(BROAD_01)
    assert len(rec) == 56940 and rec.frame == "ENU"
    assert rec.timing()["sample_rate_hz"] == pytest.approx(285.714285, rel=1e-6)
    assert np.nanmean(np.linalg.norm(rec.acc, axis=1)) == pytest.approx(1.0, abs=0.02)  # g
    assert 35000 < np.mean(np.linalg.norm(rec.mag, axis=1)) < 55000  # nT
    check = magnetic_north_check(rec)
    assert abs(check["field_azimuth_mean_deg"]) < 5.0


# -- self-alignment -------------------------------------------------------------------------------------
def test_self_alignment_leaves_missing_samples_out():
    """Missing samples (NaN rows) in the still interval are data: a recording with its first sample and a tenth of
    a window missing aligns as the same recording without those rows (within 0.01 deg and 1e-4 rad/s; was: "no
    still interval", "still for 0 s"); a window with more than half of its samples missing ends the interval, and
    the error says so."""
    from fmus.estimator.alignment import AlignmentError, self_align

    rec = synthesize_recording(duration_s=6.0, still_s=3.0, sample_rate=100.0, seed=2)
    gyro, acc, mag = rec.gyro.copy(), rec.acc.copy(), rec.mag.copy()
    missing = np.r_[0, 100:105]
    for a in (gyro, acc, mag):
        a[missing] = np.nan
    keep = np.setdiff1d(np.arange(300), missing)
    full = self_align(rec.gyro[keep], rec.acc[keep], rec.mag[keep], 100.0, still=None, max_duration_s=2.9)
    holed = self_align(gyro, acc, mag, 100.0, max_duration_s=2.9)
    assert holed.still.duration_s >= 2.5 and np.all(np.isfinite(holed.still.gyro_std))
    assert np.degrees(np.max(np.abs(np.subtract(holed.euler0, full.euler0)))) < 0.01
    assert np.max(np.abs(np.subtract(holed.gyro_bias, full.gyro_bias))) < 1e-4
    gyro[60:90] = np.nan  # 30 of the 50 samples of the window from 0.5 s
    with pytest.raises(AlignmentError, match=r"still for 0.5 s .*the window from 0.5 s has 30 of its 50 samples "
                                             r"missing \(nan\)"):
        self_align(gyro, acc, mag, 100.0)


def test_self_alignment_on_a_still_recording_within_a_tenth_of_a_degree():
    rec = synthesize_recording(duration_s=10.0, still_s=10.0, euler0=(0.4, -0.6, 2.5), seed=5)
    al = self_align(rec.gyro, rec.acc, rec.mag, rec.timing()["sample_rate_hz"])
    assert al.still.duration_s == pytest.approx(10.0, abs=0.5)
    err = rotation_vector_between(np.array(al.q0), rec.q_ref[0])
    assert np.linalg.norm(err) < 0.1 * DEG
    np.testing.assert_allclose(al.gyro_bias, (0.002, -0.001, 0.003), atol=1e-4)  # rad/s, noise 1.7e-3/sqrt(2860)
    assert al.dip == pytest.approx(math.atan2(39400.0, 13300.0), abs=0.1 * DEG)


def test_still_interval_ends_where_the_motion_starts():
    rec = synthesize_recording(duration_s=8.0, still_s=3.0, seed=6)
    still = detect_still_interval(rec.gyro, rec.acc, rec.timing()["sample_rate_hz"])
    assert 2.5 <= still.duration_s <= 3.0


def test_no_still_interval_is_an_error_naming_it():
    rec = synthesize_recording(duration_s=5.0, still_s=0.0, rate=(0.5, 0.2, 0.1), seed=7)
    with pytest.raises(AlignmentError, match=r"no still interval of at least 1 s"):
        detect_still_interval(rec.gyro, rec.acc, rec.timing()["sample_rate_hz"])
    with pytest.raises(AlignmentError) as error:
        detect_still_interval(rec.gyro, rec.acc, rec.timing()["sample_rate_hz"])
    assert "deg/s" not in str(error.value)  # a table turning from the start: no hint about the gyro's unit


def test_an_accelerometer_that_does_not_read_1_g_at_rest_is_warned_of(tmp_path, fmu_dir, player_and_estimator):
    """A recording whose accelerometer is in m/s^2 but read as g (the header says g) runs, since the
    filter's directions do not depend on the unit, but the rest detection and the weighting do: the
    bench warns, names the magnitude and the fix, and says it in summary.json; 1 g gives no warning,
    and 0.5 g a warning without the m/s^2 guess."""
    import dataclasses

    from orchestrator.bench import accelerometer_check

    rec = synthesize_recording(duration_s=4.0, still_s=3.0, acc_sigma_g=1e-3, seed=7)
    al, _ = align_recording(rec, BenchOptions())
    assert accelerometer_check(rec, al) == []
    ms2 = dataclasses.replace(rec, acc=rec.acc * G0)
    al, _ = align_recording(ms2, BenchOptions())
    (warning,) = accelerometer_check(ms2, al)
    assert warning.startswith("accelerometer: at rest it reads 9.80") and "declare '# acc_unit: m/s^2'" in warning
    (half,) = accelerometer_check(dataclasses.replace(rec, acc=rec.acc * 0.5), None)
    assert "over the recording it reads 0.5" in half and "m/s^2" not in half and "check acc_unit" in half
    out = run_bench(write_recording_csv(tmp_path / "ms2.csv", ms2), tmp_path / "o", BenchOptions(), fmu_dir=fmu_dir,
                    plots=False)
    assert any(w.startswith("accelerometer: at rest it reads 9.80") for w in out.summary["warnings"])


def test_a_gyro_in_the_wrong_unit_is_warned_of_from_the_directions_it_turns(tmp_path, fmu_dir, player_and_estimator):
    """gyro_scale_check: the accelerometer's and magnetometer's directions turn as the gyro says for a
    gyro in rad/s (slope near 1, no warning), 1/57 as much for one in deg/s read as rad/s, 57 times for
    the reverse (a warning naming the unit each); a still recording gives no verdict, even with a noisy
    gyro and quiet vectors. A deg/s gyro
    replayed without self-alignment (which would have stopped it) runs, and the summary warns."""
    import dataclasses

    from orchestrator.bench import gyro_scale_check

    rec = synthesize_recording(duration_s=20.0, still_s=5.0, seed=3)
    ok = gyro_scale_check(rec)
    assert ok["warnings"] == [] and abs(ok["scale"] - 1.0) < 0.1
    degrees = dataclasses.replace(rec, gyro=np.degrees(rec.gyro))
    check = gyro_scale_check(degrees)
    assert check["scale"] < 0.25 and "declare '# gyro_unit: deg/s'" in check["warnings"][0]
    reverse = gyro_scale_check(dataclasses.replace(rec, gyro=np.radians(rec.gyro)))
    assert reverse["scale"] > 40.0 and "check gyro_unit" in reverse["warnings"][0]
    still = gyro_scale_check(synthesize_recording(duration_s=6.0, still_s=6.0, seed=7))
    assert still["scale"] is None and still["warnings"] == []
    # a still table with the document's noisy gyro and quiet vectors: its gyro noise, which no direction
    # follows, must not read as a gyro in the wrong unit (the windows used turn beyond the gyro's noise)
    quiet = gyro_scale_check(_document_noise_recording((0.0, 0.0, 0.0), sample_rate=20.0))
    assert quiet["scale"] is None and quiet["warnings"] == []
    out = run_bench(write_recording_csv(tmp_path / "deg.csv", degrees), tmp_path / "o", BenchOptions(align=False),
                    fmu_dir=fmu_dir, plots=False)
    assert any(w.startswith("gyro: the accelerometer's and magnetometer's directions turn") for w in
               out.summary["warnings"])
    assert out.summary["gyro_scale_check"]["scale"] < 0.25


@pytest.mark.parametrize("axes", [(0,), (1,), (2,), (0, 1)])
def test_a_gyro_axis_of_the_wrong_sign_is_named(axes):
    """A gyro column of the wrong sign: the single scale of gyro_scale_check read as a gyro in deg/s (0.11,
    with the advice to declare deg/s: y flipped), as nothing wrong (0.33: x) or as "the other way round"
    (z). Fitted axis by axis, the flipped axes are named, with the fix; the other axes stay near 1."""
    import dataclasses

    from orchestrator.bench import gyro_scale_check

    rec = synthesize_recording(duration_s=20.0, still_s=5.0, seed=3)
    gyro = rec.gyro.copy()
    gyro[:, list(axes)] *= -1.0
    check = gyro_scale_check(dataclasses.replace(rec, gyro=gyro))
    names = " and ".join(f"gyro_{'xyz'[i]}" for i in axes)
    assert len(check["warnings"]) == 1
    assert check["warnings"][0].startswith(f"gyro: {names} turn"), check["warnings"]
    assert f"negate the {names} column" in check["warnings"][0]
    assert all((scale < -0.5) == (i in axes) and abs(abs(scale) - 1.0) < 0.15
               for i, scale in enumerate(check["axis_scales"]))
    assert gyro_scale_check(rec)["warnings"] == []


@pytest.mark.parametrize("sensor", ["mag", "acc"])
@pytest.mark.parametrize("axes", [
    ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),    # a column of the wrong sign (mirrored)
    ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)),   # a half turn about x
    ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0)),    # x and y swapped, z down (an MPU-9250's magnetometer)
])
def test_a_sensor_in_other_axes_than_the_gyro_is_named_not_the_gyro(sensor, axes):
    """The accelerometer or the magnetometer in other axes than the gyro: fitted sensor by sensor, axis by
    axis, the one whose directions do not turn as the gyro says while the other's do is named, with its
    columns to map; the gyro is not blamed (fitted on both directions at once it had read as "gyro_x of
    the wrong sign" for a mirrored magnetometer)."""
    import dataclasses

    from orchestrator.bench import gyro_scale_check

    rec = synthesize_recording(duration_s=20.0, still_s=5.0, seed=3)
    moved = dataclasses.replace(rec, **{sensor: getattr(rec, sensor) @ np.array(axes).T})
    warnings = gyro_scale_check(moved)["warnings"]
    name = {"mag": "magnetometer", "acc": "accelerometer"}[sensor]
    assert len(warnings) == 1 and warnings[0].startswith(f"{name}: about the gyro's axes"), warnings
    assert f"map the {sensor}_x, {sensor}_y, {sensor}_z columns onto the gyro's axes" in warnings[0]
    assert "gyro_x" not in warnings[0] and "gyro_y" not in warnings[0]


@pytest.mark.slow
@pytest.mark.skipif(not BROAD_01.is_file(), reason="BROAD data not present")
def test_the_axis_by_axis_gyro_check_is_quiet_on_broad_and_names_a_flipped_axis_there():
    """On BROAD trials of slow and fast rotation, translation, vibration and a magnet no axis is called of the
    wrong sign and no sensor in other axes (their axis scales 0.46-1.14: trial 27's vibration is the lowest);
    trial 01 with gyro_y negated is named, and with its magnetometer's x and y swapped and z down, the
    magnetometer."""
    import dataclasses

    from orchestrator.bench import gyro_scale_check

    for name in ("01_undisturbed_slow_rotation_A", "07_undisturbed_fast_rotation_B",
                 "15_undisturbed_fast_translation_A", "27_disturbed_phone_vibration_B",
                 "32_disturbed_attached_magnet_1"):
        path = next(BROAD.glob(name + "*.mat"), None)
        if path is None:
            continue
        check = gyro_scale_check(read_recording(path))
        assert check["warnings"] == [] and min(check["axis_scales"]) > 0.25, (name, check)
    rec = read_recording(BROAD_01)
    gyro = rec.gyro.copy()
    gyro[:, 1] *= -1.0
    assert gyro_scale_check(dataclasses.replace(rec, gyro=gyro))["warnings"][0].startswith("gyro: gyro_y turns")
    swapped = rec.mag @ np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]).T
    assert gyro_scale_check(dataclasses.replace(rec, mag=swapped))["warnings"][0].startswith("magnetometer: about")


def test_a_gyro_in_degrees_per_second_is_named_when_no_still_interval_is_found():
    """The commonest unit mistakes: a still start whose gyro is written in deg/s is 57 times noisier in
    rad/s than a still gyro can be (an accelerometer in m/s^2, 9.8 times in g); the error says that the
    start would be still so read, and how to convert; the bench adds the CSV header key."""
    rec = synthesize_recording(duration_s=5.0, still_s=3.0, gyro_sigma=2e-3, seed=7)
    import dataclasses

    rate = rec.timing()["sample_rate_hz"]
    assert detect_still_interval(rec.gyro, rec.acc, rate).duration_s >= 2.5
    with pytest.raises(AlignmentError, match=r"no still interval of at least 1 s.*; if the gyro is in deg/s, convert "
                                             r"it to rad/s \(multiply by pi/180\): so read, the start is still$"):
        detect_still_interval(np.degrees(rec.gyro), rec.acc, rate)
    # an accelerometer in m/s^2 whose noise (5e-3 g, 0.05 m/s^2) is above the still threshold read as g
    with pytest.raises(AlignmentError, match=r"; if the accelerometer is in m/s\^2, convert it to g \(divide by "
                                             r"9.80665\): so read, the start is still$"):
        detect_still_interval(rec.gyro, rec.acc * 9.80665, rate)
    with pytest.raises(AlignmentError, match=r"; if the gyro is in deg/s and the accelerometer in m/s\^2"):
        detect_still_interval(np.degrees(rec.gyro), rec.acc * 9.80665, rate)
    ms2 = dataclasses.replace(rec, acc=rec.acc * 9.80665)
    with pytest.raises(BenchError, match=r"so read, the start is still \(a CSV recording may declare it instead: "
                                         r"'# acc_unit: m/s\^2'\); run without self-alignment"):
        align_recording(ms2, BenchOptions())
    # a start that turns (in g and rad/s, as declared) is not still in any unit: no unit is suspected (the
    # accelerometer divided by 9.8 hid the turn, and the error said it was in m/s^2)
    moving = synthesize_recording(duration_s=5.0, still_s=0.0, gyro_sigma=2e-3, seed=7)
    with pytest.raises(AlignmentError, match=r"no still interval of at least 1 s") as info:
        detect_still_interval(moving.gyro, moving.acc, rate)
    assert "if the" not in str(info.value) and info.value.units == ()


# -- the filter on a synthetic recording ---------------------------------------------------------------
@pytest.mark.parametrize("variant, measurement, mode", [("FKEqb", "vectors", "full"), ("FKEqb", "vectors", "heading"),
                                                        ("FKEq", "accmag", "full")])
def test_synthetic_recording_comes_back_at_the_noise_level(tmp_path, variant, measurement, mode):
    """Our own model, written in the recording's convention (ENU, reference-to-body, m/s^2, uT, deg/s),
    read back, self-aligned and filtered: total RMSE below 0.2 deg (sensor noise 5 mg, 100 nT)."""
    rec = synthesize_recording(duration_s=20.0, still_s=5.0, seed=8)
    _write_own_units(tmp_path / "r.csv", rec)
    back = read_recording(tmp_path / "r.csv")
    options = BenchOptions(variant, measurement, "recorded", mag_mode=mode)
    al, _ = align_recording(back, options)
    q = run_core(back, options, al)
    r = error_rmse(ours_to_reference_quaternion(q, "ENU", "reference-to-body"),
                   ours_to_reference_quaternion(rec.q_ref, "ENU", "reference-to-body"), rec.movement)
    assert r["total_rmse_deg"] < 0.2


# -- the player FMU and the runner ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def player_and_estimator(fmu_dir):
    from fmus.build import ensure_built

    return ensure_built(fmu_dir, components=("player", "estimator"))


@pytest.mark.integration
def test_player_fmu_validates(player_and_estimator):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(player_and_estimator["player"])) == []


@pytest.mark.integration
@pytest.mark.parametrize("source, name", [("table", "recording"), ("fmu", "player")])
def test_bench_run_equals_the_core_and_writes_results(tmp_path, fmu_dir, player_and_estimator, source, name):
    """The estimator FMU through the master on the recording's own period, fed by the signal table or
    the player FMU: bit for bit the core; the source shows sample k at t_k; results.csv holds the
    estimate in the recording's convention; summary has the RMSEs."""
    rec = synthesize_recording(duration_s=8.0, still_s=3.0, seed=9)
    path = write_recording_csv(tmp_path / "rec.csv", rec)
    options = BenchOptions("FKEqb", "vectors", "recorded", source=source)
    out = run_bench(path, tmp_path / "out", options, fmu_dir=fmu_dir, plots=False)
    cols = out.columns
    back = read_recording(path)
    np.testing.assert_array_equal(np.column_stack([cols[f"{name}.gyro_{a}"] for a in "xyz"]), back.gyro)
    np.testing.assert_array_equal(np.column_stack([cols[f"{name}.mag_{a}"] for a in "xyz"]), back.mag)
    al, _ = align_recording(back, options)
    q_core = run_core(back, options, al)
    np.testing.assert_array_equal(np.column_stack([cols[f"estimator.q_hat_{i}"] for i in range(1, 5)]), q_core)
    np.testing.assert_array_equal(np.column_stack([cols[f"bench.q_{c}"] for c in "wxyz"]),
                                  ours_to_reference_quaternion(q_core, "ENU", "body-to-reference"))
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["accuracy"]["total_rmse_deg"] < 0.2
    assert summary["alignment"]["still_interval_s"] == pytest.approx(3.0, abs=0.5)
    header = (tmp_path / "out" / "results.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and {"bench.q_w", "bench.q_x", "bench.q_y", "bench.q_z"} <= set(header)


@pytest.mark.integration
@pytest.mark.parametrize("source", ["table", "fmu"])
def test_bench_counts_skipped_updates_from_the_estimator(tmp_path, fmu_dir, player_and_estimator, source):
    """Samples with a NaN magnetometer or a NaN gyro: the summary's counts are the estimator's own counters."""
    rec = synthesize_recording(duration_s=4.0, still_s=2.0, seed=12)
    rec.mag = rec.mag.copy()
    rec.gyro = rec.gyro.copy()
    rec.mag[[700, 701, 900], 1] = np.nan
    rec.gyro[800, 0] = np.nan
    path = write_recording_csv(tmp_path / "rec.csv", rec)
    out = run_bench(path, tmp_path / "out", BenchOptions(source=source), fmu_dir=fmu_dir, plots=False)
    assert out.summary["skipped_updates"] == 3 and out.summary["held_gyro_samples"] == 1
    assert np.isfinite(out.columns["estimator.q_hat_1"]).all()


def test_non_uniform_time_stamps_are_refused(tmp_path):
    """A clock that jumps by a whole step (a sample missing) is refused; one that jumps by 0.29 of a step (1 ms at
    285.7 Hz: 0.18 of a step off the fitted grid, every sample still in its place) is replayed on the grid."""
    rec = synthesize_recording(duration_s=3.0, still_s=2.0, seed=10)
    rec.time = rec.time.copy()
    rec.time[100:] += 0.0035
    path = write_recording_csv(tmp_path / "r.csv", rec)
    with pytest.raises(BenchError, match=r"time stamps are not uniform: the step from data row 100 "):
        run_bench(path, tmp_path / "out", BenchOptions(), plots=False)
    rec.time[100:] -= 0.0025
    path = write_recording_csv(tmp_path / "r.csv", rec)
    timing = run_bench(path, tmp_path / "out", BenchOptions(), plots=False).summary["timing"]
    assert timing["regridded"] and timing["jitter_s"] == pytest.approx(0.18 / 285.714, rel=0.05)


@pytest.mark.integration
def test_cli_bench(tmp_path, fmu_dir, player_and_estimator, capsys):
    from orchestrator.cli import main

    rec = synthesize_recording(duration_s=6.0, still_s=2.0, seed=11)
    path = write_recording_csv(tmp_path / "rec.csv", rec)
    code = main(["bench", str(path), "--variant", "FKEq", "--measurement", "accmag", "--out", str(tmp_path / "o"),
                 "--fmu-dir", str(fmu_dir)])
    assert code == 0
    text = capsys.readouterr().out
    assert "RMSE over movement samples [deg]: total" in text and "still interval" in text
    assert "estimator FKEq accmag tuning broad (all parameters: summary.json)" in text
    assert "plots:   " + str(tmp_path / "o" / "attitude_error.png") in text
    assert "reference field: declination 0.00 deg (alignment (magnetic north: 0))" in text
    assert "warning:" not in text
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["reference_field"]["source"] == {"declination": "alignment (magnetic north: 0)",
                                                     "dip": "alignment", "norm": "alignment"}
    assert summary["warnings"] == []
    assert (tmp_path / "o" / "attitude_error.png").is_file()
    assert main(["bench", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o2")]) == 1
    # the same at 40 Hz: the BROAD preset carried to the recording, said on screen and in summary.json
    slow = write_recording_csv(tmp_path / "slow.csv", synthesize_recording(duration_s=6.0, still_s=2.0,
                                                                          sample_rate=40.0, seed=11))
    assert main(["bench", str(slow), "--out", str(tmp_path / "o3"), "--fmu-dir", str(fmu_dir), "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "preset broad (tuned on BROAD) carried to this recording: measurement sigmas x 0.374" in text
    assert "estimator MEKF vectors heading tuning broad" in text and "plots:   none (--no-plots)" in text
    summary = json.loads((tmp_path / "o3" / "summary.json").read_text())
    adapted = summary["preset_adapted"]
    assert adapted["R_sigma_scaled"] and adapted["rate_scale_of_R"] == pytest.approx(math.sqrt(40.0 * 7.0 / 2000.0))
    assert adapted["sample_counts_from_seconds"]["acc_lp_samples"] == {"seconds": 2.0, "samples": 80.0}
    assert summary["estimator"]["acc_lp_samples"] == 80.0 and summary["estimator"]["R_sigma"][2] == pytest.approx(
        0.1 * adapted["rate_scale_of_R"])
    assert main(["bench", str(slow), "--out", str(tmp_path / "o4"), "--fmu-dir", str(fmu_dir), "--no-plots",
                 "--no-adapt-preset"]) == 0
    assert "carried" not in capsys.readouterr().out
    summary = json.loads((tmp_path / "o4" / "summary.json").read_text())
    assert summary["estimator"]["R_sigma"] == [0.003, 0.003, 0.1] and summary["preset_adapted"]["adapt_preset"] is False
    assert summary["status"] == "ok"
    # a run that fails in the same folder: nothing of the earlier run is left to be taken for its results
    assert main(["bench", str(slow), "--out", str(tmp_path / "o4"), "--fmu-dir", str(fmu_dir), "--no-plots",
                 "--tuning", "nope"]) == 2
    assert "error: --tuning 'nope' is not allowed: it must be one of document" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "o4").iterdir()) == ["summary.json"]
    failed = json.loads((tmp_path / "o4" / "summary.json").read_text())
    assert failed["status"] == "failed" and "tuning = 'nope'" in failed["error"]
    assert failed["estimator"]["tuning"] == "nope"



def test_a_replay_that_fails_midway_keeps_its_rows(tmp_path, fmu_dir, player_and_estimator, capsys):
    """A corrupt gyro reading (1e200 rad/s) at row 150 ends the replay there: the command says so in one
    line each (the error, where the rows are), exits 1, and results.csv holds the 151 rows replayed before
    it (the same numbers as a good run's over them, error columns included); summary.json says how many."""
    from orchestrator.cli import main

    rec = synthesize_recording(duration_s=4.0, still_s=2.0, sample_rate=50.0, seed=1)
    good = write_recording_csv(tmp_path / "good.csv", rec)
    gyro = rec.gyro.copy()
    gyro[150, 0] = 1e200
    bad = write_recording_csv(tmp_path / "bad.csv", dataclasses.replace(rec, gyro=gyro))
    assert main(["bench", str(good), "--out", str(tmp_path / "g"), "--fmu-dir", str(fmu_dir), "--no-plots"]) == 0
    capsys.readouterr()
    assert main(["bench", str(bad), "--out", str(tmp_path / "b"), "--fmu-dir", str(fmu_dir), "--no-plots"]) == 1
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in err and "Warning" not in err
    assert lines[0].startswith("airbearing: error: component 'estimator'") and "not finite" in lines[0]
    assert lines[1] == (f"airbearing: the 151 rows replayed before it are in {tmp_path / 'b' / 'results.csv'}; "
                        f"summary in {tmp_path / 'b' / 'summary.json'}")
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["rows"] == 151
    assert summary["last_time_s"] == pytest.approx(3.0)
    kept = np.genfromtxt(tmp_path / "b" / "results.csv", delimiter=",", names=True)
    full = np.genfromtxt(tmp_path / "g" / "results.csv", delimiter=",", names=True)
    assert kept.dtype.names == full.dtype.names and "bencherr_total_deg" in kept.dtype.names
    assert len(kept) == 151
    for name in kept.dtype.names:  # the rows before the corrupt sample are those of the good run
        np.testing.assert_array_equal(kept[name][:150], full[name][:150])


# -- which step a gyro sample drives (gyro_timing) -----------------------------------------------------
def test_gyro_timing_end_is_the_start_convention_one_sample_later():
    """A recording whose gyro sample stamped t_k is the rate over (t_k-1, t_k] (the synthetic gyro
    moved one sample later), replayed with gyro_timing = end, gives bit for bit the attitude of the
    original replayed with the estimator's own zero-order hold (start)."""
    import dataclasses

    rec = synthesize_recording(duration_s=6.0, still_s=2.0, seed=4)
    later = dataclasses.replace(rec, gyro=np.vstack((rec.gyro[:1], rec.gyro[:-1])))
    start = BenchOptions("MEKF", "vectors", "recorded")
    end = BenchOptions("MEKF", "vectors", "recorded", gyro_timing="end")
    al, _ = align_recording(rec, start)
    np.testing.assert_array_equal(run_core(later, end, al), run_core(rec, start, al))
    assert not np.array_equal(run_core(later, start, al), run_core(rec, start, al))


def test_gyro_timing_end_is_causal():
    """gyro_timing = end: changing every sensor sample from t_j on leaves the attitude before t_j as it
    was and changes the one at t_j (the gyro sample stamped t_j drives the step that ends there)."""
    import dataclasses

    rec = synthesize_recording(duration_s=6.0, still_s=2.0, seed=4)
    j = 1200
    changed = dataclasses.replace(rec, gyro=rec.gyro.copy(), acc=rec.acc.copy(), mag=rec.mag.copy())
    changed.gyro[j:] += 0.05
    changed.acc[j + 1:] *= 1.1
    changed.mag[j + 1:, 0] += 5000.0
    options = BenchOptions("MEKF", "vectors", "recorded", gyro_timing="end")
    al, _ = align_recording(rec, options)
    a, b = run_core(rec, options, al), run_core(changed, options, al)
    np.testing.assert_array_equal(a[:j], b[:j])
    assert not np.array_equal(a[j], b[j])


def test_gyro_timing_end_needs_the_signal_table():
    with pytest.raises(BenchError, match="gyro_timing 'end' .* use source 'table'"):
        BenchOptions(gyro_timing="end", source="fmu")
    with pytest.raises(BenchError, match="gyro_timing 'middle': choose one of auto, start, end"):
        BenchOptions(gyro_timing="middle")


def test_gyro_timing_auto_is_end_for_broad_and_start_otherwise():
    """auto: a BROAD recording is replayed with gyro timing end (the RecordingPlayer FMU then refused,
    naming the fix), any other with start."""
    from orchestrator.bench import gyro_timing

    import dataclasses

    rec = synthesize_recording(duration_s=2.0, still_s=1.0, seed=4)
    assert gyro_timing(rec, BenchOptions()) == "start"
    assert gyro_timing(rec, BenchOptions(source="fmu")) == "start"
    broad = dataclasses.replace(rec, meta={"format": "BROAD .mat"}, source="trial.mat")
    assert gyro_timing(broad, BenchOptions()) == "end"
    assert gyro_timing(broad, BenchOptions(gyro_timing="start", source="fmu")) == "start"
    with pytest.raises(BenchError, match=r"^trial.mat: gyro timing 'end' .* use source 'table' or gyro_timing 'start'$"):
        gyro_timing(broad, BenchOptions(source="fmu"))


# -- the reference field: where it comes from, and a magnetometer that disagrees -------------------------
def test_reference_field_is_the_alignments_and_a_clean_recording_gives_no_warning():
    """A clean synthetic recording (field 13 300 / 0 / 39 400 nT NED, dip 71.35 deg): the reference
    field is estimated during alignment, its dip and norm within 0.5 deg and 1 % of the simulated, no
    warning."""
    from orchestrator.bench import reference_field_report

    rec = synthesize_recording(duration_s=8.0, still_s=3.0, seed=2)
    al, _ = align_recording(rec, BenchOptions())
    report, warnings = reference_field_report(rec, al)
    assert report["source"] == {"declination": "alignment (magnetic north: 0)", "dip": "alignment", "norm": "alignment"}
    assert report["dip_deg"] == pytest.approx(math.degrees(math.atan2(39400.0, 13300.0)), abs=0.5)
    assert report["norm_nT"] == pytest.approx(math.hypot(13300.0, 39400.0), rel=0.01)
    assert warnings == []


def test_a_field_that_changes_after_the_still_interval_is_warned_about():
    """The field 30 % stronger after the still interval (a magnet brought near): one warning naming the
    magnitude over the recording and the reference's."""
    import dataclasses

    from orchestrator.bench import reference_field_report

    rec = synthesize_recording(duration_s=8.0, still_s=2.0, seed=2)
    mag = rec.mag.copy()
    mag[rec.movement] *= 1.3
    rec = dataclasses.replace(rec, mag=mag)
    al, _ = align_recording(rec, BenchOptions())
    _, warnings = reference_field_report(rec, al)
    assert len(warnings) == 1
    assert warnings[0].startswith("magnetometer: the field's magnitude over the recording") and "by +30%" in warnings[0]


def test_without_alignment_the_start_and_the_field_used_are_said():
    """--no-align: the initial attitude and the field come from the recording when it has them (no warning); a
    recording without a reference attitude starts at the identity, and one without mag_reference uses the
    estimator's default field: both said in summary.json's reference_field and warned (they were silent)."""
    import dataclasses

    from orchestrator.bench import unaligned_start_report

    rec = dataclasses.replace(synthesize_recording(duration_s=4.0, still_s=2.0, seed=2),
                              mag_reference_nT=(13300.0, 0.0, 39400.0))
    report, warnings = unaligned_start_report(rec)
    assert warnings == [] and report["source"]["dip"] == "recording (mag_reference)"
    assert report["initial_attitude"].startswith("the recording's reference attitude")
    assert report["dip_deg"] == pytest.approx(math.degrees(math.atan2(39400.0, 13300.0)), abs=1e-9)
    report, warnings = unaligned_start_report(dataclasses.replace(rec, q_ref=None, mag_reference_nT=None))
    assert report["initial_attitude"].startswith("identity") and report["source"]["norm"].startswith("the estimator's")
    assert [w.split(":")[0] for w in warnings] == ["initial attitude", "reference field"]
    assert "declare '# mag_reference: x, y, z'" in warnings[1]


def test_a_declared_field_the_magnetometer_disagrees_with_is_warned_about():
    """A recording declaring mag_reference (NED) with a dip of 60 deg where the sensor reads 71 deg:
    the declination is the recording's, dip and norm the alignment's, and one warning names both dips."""
    import dataclasses

    from orchestrator.bench import reference_field_report

    declared = (20000.0 * math.cos(math.radians(60.0)) * math.cos(0.1),
                20000.0 * math.cos(math.radians(60.0)) * math.sin(0.1), 20000.0 * math.sin(math.radians(60.0)))
    rec = dataclasses.replace(synthesize_recording(duration_s=8.0, still_s=3.0, seed=2), mag_reference_nT=declared)
    al, _ = align_recording(rec, BenchOptions())
    report, warnings = reference_field_report(rec, al)
    assert report["source"]["declination"] == "recording" and report["declination_deg"] == pytest.approx(
        math.degrees(0.1), abs=1e-9)
    assert report["declared_dip_deg"] == pytest.approx(60.0, abs=1e-9)
    assert len(warnings) == 1 and "dip 71." in warnings[0] and "declares dip 60.0 deg" in warnings[0]
    clean = dataclasses.replace(rec, mag_reference_nT=(13300.0 * math.cos(0.1), 13300.0 * math.sin(0.1), 39400.0))
    al, _ = align_recording(clean, BenchOptions())
    assert reference_field_report(clean, al)[1] == []


# -- defaults that do not overfit BROAD -----------------------------------------------------------------
def _document_noise_recording(rate, sample_rate: float = 2000.0 / 7.0) -> Recording:
    """60 s (10 s still, then ``rate``) from our own model with the document's sensor noise (gyro
    mu = 0.322 deg/s, accelerometer 8e-4 g, magnetometer 4 nT; SPEC.md section 3), the site's field declared."""
    import dataclasses

    from fmus.estimator.tunings import CHAPTER6_MU

    m_ref = (16880.0, -6820.0, -14220.0)
    rec = synthesize_recording(duration_s=60.0, still_s=10.0, rate=rate, sample_rate=sample_rate,
                               gyro_sigma=CHAPTER6_MU[0], acc_sigma_g=8e-4, mag_sigma_nT=4.0, m_ref_ned_nT=m_ref,
                               seed=5)
    return dataclasses.replace(rec, mag_reference_nT=m_ref)


def _total_rmse(rec: Recording, options: BenchOptions) -> float:
    """The core over ``rec`` with ``options`` (self-aligned): BROAD's total RMSE (deg) over the movement samples."""
    al, _ = align_recording(rec, options)
    q = run_core(rec, options, al)
    return error_rmse(ours_to_reference_quaternion(q, "ENU", "body-to-reference"),
                      ours_to_reference_quaternion(rec.q_ref, "ENU", "body-to-reference"),
                      rec.movement)["total_rmse_deg"]


@pytest.mark.parametrize("case, rate", [("still table", (0.0, 0.0, 0.0)), ("slow rotation", (0.01, -0.01, 0.05))])
def test_bench_default_stays_within_a_tenth_of_a_degree_of_the_document_filter(case, rate):
    """Not BROAD: a synthetic recording from our own model (60 s, 10 s still, 285.7 Hz) with the
    document's sensor noise (gyro mu = 0.322 deg/s, accelerometer 8e-4 g, magnetometer 4 nT; SPEC.md
    section 3), the site's field declared. The bench default's total RMSE is within 0.1 deg of the
    document's filter (FKEqb, vectors, heading, the document tuning, no field weighting)."""
    rec = _document_noise_recording(rate)
    default = _total_rmse(rec, BenchOptions())
    document = _total_rmse(rec, BenchOptions("FKEqb", "vectors", "document", mag_dev_weight=0.0, mag_dev_samples=1.0))
    print(f"\n{case}: total RMSE bench default {default:.3f} deg, document filter {document:.3f} deg")
    assert document < 0.1  # the comparison is made where the document's filter works
    assert abs(default - document) < 0.1


# -- the bench default on a recording at another rate, from a noisier gyro ------------------------------
def test_default_times_are_seconds_at_the_recordings_rate():
    """None (the default) of mag_dev_samples, rest_samples and acc_lp_samples is 1.75 s, 0.35 s and 2 s
    in whole samples of the recording: the counts chosen at BROAD's 285.7 Hz there, the same times at
    40 Hz; a count given is kept."""
    broad = synthesize_recording(duration_s=4.0, still_s=2.0, seed=4)
    slow = synthesize_recording(duration_s=4.0, still_s=2.0, sample_rate=40.0, seed=4)
    assert sample_counts(broad, BenchOptions()) == {"mag_dev_samples": 500.0, "rest_samples": 100.0,
                                                    "acc_lp_samples": 571.0}
    assert sample_counts(slow, BenchOptions()) == {"mag_dev_samples": 70.0, "rest_samples": 14.0,
                                                   "acc_lp_samples": 80.0}
    assert sample_counts(slow, BenchOptions(acc_lp_samples=571.0))["acc_lp_samples"] == 571.0


def test_a_broad_preset_is_carried_to_another_rate_and_a_noisier_gyro():
    """adapt_preset (default): a BROAD-tuned preset's R sigmas scaled by sqrt(f / 285.7 Hz) and its gyro
    noise raised to the still interval's white noise when that is larger, the magnetometer's sigma then
    divided by that ratio k; nothing at BROAD's rate with a gyro as quiet as BROAD's, nothing for the
    document's preset, nothing with adapt_preset off."""
    from fmus.estimator.tunings import BROAD_R_ACC, BROAD_R_MAG, RECORDED_ARW
    from orchestrator.bench import estimator_parameters

    rec = synthesize_recording(duration_s=6.0, still_s=3.0, sample_rate=40.0, gyro_sigma=5e-3, seed=4)
    al, _ = align_recording(rec, BenchOptions())
    a = adapted_sigmas(rec, BenchOptions(), al)
    scale = math.sqrt(40.0 / (2000.0 / 7.0))
    assert a["rate_scale"] == pytest.approx(scale, rel=1e-12)
    arw = max(al.still.gyro_std) * math.sqrt(1.0 / 40.0)
    k = arw / RECORDED_ARW
    assert k > 1.5 and a["mag_sigma_ratio"] == pytest.approx(k, rel=1e-12)
    assert a["R_sigma"] == pytest.approx((BROAD_R_ACC * scale, BROAD_R_ACC * scale, BROAD_R_MAG * scale / k),
                                         rel=1e-12)
    assert a["Q_sigma"] == pytest.approx((arw,) * 3, rel=1e-12)
    p = estimator_parameters(rec, BenchOptions(), al)
    assert [p[f"R_sigma_{i}"] for i in (1, 2, 3)] == list(a["R_sigma"])
    assert [p[f"Q_sigma_{i}"] for i in (1, 2, 3)] == list(a["Q_sigma"]) and "Q_sigma_4" not in p
    as_tuned = estimator_parameters(rec, BenchOptions(adapt_preset=False), al)
    assert not any(k.startswith(("R_sigma", "Q_sigma")) for k in as_tuned)
    document = adapted_sigmas(rec, BenchOptions("FKEqb", "vectors", "document"), al)
    assert document["R_sigma"] is None and document["Q_sigma"] is None
    broad = synthesize_recording(duration_s=6.0, still_s=3.0, seed=4)  # 285.7 Hz, gyro 1.7e-3 rad/s: 1e-4 rad/sqrt(s)
    al, _ = align_recording(broad, BenchOptions())
    same = adapted_sigmas(broad, BenchOptions(), al)
    assert same["R_sigma"] is None and same["Q_sigma"] is None and same["rate_scale"] == 1.0
    assert same["mag_sigma_ratio"] is None


@pytest.mark.parametrize("variant, measurement", [("MEKF", "vectors"), ("FKEqb", "vectors"), ("FKEq", "accmag")])
def test_a_noisier_gyro_at_broads_rate_has_its_heading_corrected_faster(variant, measurement):
    """At BROAD's rate (no rate scaling) a gyro k times noisier in density than the preset assumes: the
    preset's accelerometer sigmas are kept and its magnetometer sigma (the heading's; psi's for accmag) is
    divided by k, which with the gyro noise raised by k shortens the heading's time constant by k^2; the
    summary says by how much (FKEq: the ratio of its quaternion noise, half the density)."""
    from fmus.estimator.tunings import tuning_sigmas
    from orchestrator.bench import _adaptation_report

    options = BenchOptions(variant, measurement)
    rec = synthesize_recording(duration_s=6.0, still_s=3.0, gyro_sigma=8e-3, seed=4)  # 285.7 Hz, 4.7e-4 rad/sqrt(s)
    al, _ = align_recording(rec, options)
    a = adapted_sigmas(rec, options, al)
    sig = tuning_sigmas("broad", variant)
    arw = max(al.still.gyro_std) * math.sqrt(rec.timing()["period_s"])
    k = 0.5 * arw / max(sig.Q_sigma[:4]) if variant == "FKEq" else arw / max(sig.Q_sigma[:3])
    assert a["rate_scale"] == 1.0 and k > 1.4
    assert a["R_sigma"] == pytest.approx((sig.R_sigma[0], sig.R_sigma[1], sig.R_sigma[2] / k), rel=1e-12)
    report = _adaptation_report(rec, options, al)
    assert report["mag_sigma_divided_by"] == pytest.approx(k, rel=1e-12) and not report["R_sigma_scaled"]


@pytest.mark.parametrize("sample_rate", [50.0, 100.0])
@pytest.mark.parametrize("case, rate", [("still table", (0.0, 0.0, 0.0)), ("slow rotation", (0.01, -0.01, 0.05))])
def test_bench_default_between_the_rates_stays_within_a_tenth_of_a_degree_of_the_document_filter(case, rate,
                                                                                                sample_rate):
    """At 50 and 100 Hz, the document's sensor noise (a gyro 2.7 and 1.9 times noisier in density than the
    BROAD preset assumes): the default carried to the recording is within 0.1 deg of the document's filter
    (measured +0.038 / +0.046 deg at 50 Hz still / turning, +0.029 / +0.066 at 100 Hz). Before the
    magnetometer's sigma was divided by the gyro noise's ratio, turning was not: +0.101 and +0.115, the
    heading corrected too slowly for the bias error the still start leaves."""
    rec = _document_noise_recording(rate, sample_rate=sample_rate)
    carried = _total_rmse(rec, BenchOptions())
    document = _total_rmse(rec, BenchOptions("FKEqb", "vectors", "document", mag_dev_weight=0.0, mag_dev_samples=1.0))
    print(f"\n{case} at {sample_rate:g} Hz: total RMSE carried {carried:.3f} deg, document filter {document:.3f} deg")
    assert document < 0.1
    assert abs(carried - document) < 0.1


@pytest.mark.parametrize("case, rate", [("still table", (0.0, 0.0, 0.0)), ("slow rotation", (0.01, -0.01, 0.05))])
def test_bench_default_at_20_hz_stays_within_a_tenth_of_a_degree_of_the_document_filter(case, rate):
    """The table's own rate (20 Hz), the document's sensor noise (a gyro four times noisier in density
    than the BROAD preset assumes): the bench default carried to the recording (times in seconds, R
    scaled, the gyro noise from the still interval, the strapdown low-pass shortened and the zero-rate
    sigma raised for that gyro, the magnetometer's sigma divided by its ratio) is within 0.1 deg of the
    document's filter (measured 0.067 against 0.052 deg still, 0.073 against 0.053 turning; 0.092 and
    0.115 before the magnetometer's sigma was divided, 0.16 and 0.21 before the low-pass was shortened),
    and has less than half the
    error of the BROAD preset run as tuned (the counts of BROAD's rate, adapt_preset off: 0.76 and
    0.97 deg)."""
    rec = _document_noise_recording(rate, sample_rate=20.0)
    carried = _total_rmse(rec, BenchOptions())
    as_tuned = _total_rmse(rec, BenchOptions(acc_lp_samples=571.0, mag_dev_samples=500.0, rest_samples=100.0,
                                             adapt_preset=False))
    document = _total_rmse(rec, BenchOptions("FKEqb", "vectors", "document", mag_dev_weight=0.0, mag_dev_samples=1.0))
    print(f"\n{case} at 20 Hz: total RMSE carried {carried:.3f} deg, as tuned {as_tuned:.3f} deg, "
          f"document filter {document:.3f} deg")
    assert document < 0.1
    assert abs(carried - document) < 0.1
    assert carried < 0.5 * as_tuned


def test_the_strapdown_low_pass_is_shortened_for_a_noisier_gyro():
    """adapt_preset with a gyro noisier than the preset assumes: the MEKF's strapdown low-pass (its time
    not given) lasts 2 s (q_preset / q_still)^2 in whole samples, reaches the estimator's parameters and
    the summary; a time given, another low-pass, or a gyro as quiet as BROAD's leave it alone."""
    from fmus.estimator.tunings import RECORDED_ARW
    from orchestrator.bench import _adaptation_report, estimator_parameters

    rec = synthesize_recording(duration_s=6.0, still_s=3.0, sample_rate=40.0, gyro_sigma=5e-3, seed=4)
    al, _ = align_recording(rec, BenchOptions())
    arw = max(al.still.gyro_std) * math.sqrt(1.0 / 40.0)
    expected = float(max(round(2.0 * (RECORDED_ARW / arw) ** 2 * 40.0), 1))
    assert expected < 80.0  # 2 s at 40 Hz
    assert adapted_sigmas(rec, BenchOptions(), al)["acc_lp_samples"] == expected
    assert estimator_parameters(rec, BenchOptions(), al)["acc_lp_samples"] == expected
    report = _adaptation_report(rec, BenchOptions(), al)
    assert report["acc_lp_shortened"] and report["acc_lp_samples_used"] == expected
    assert estimator_parameters(rec, BenchOptions(acc_lp_samples=50.0), al)["acc_lp_samples"] == 50.0
    assert adapted_sigmas(rec, BenchOptions(acc_lp_filter="butterworth"), al)["acc_lp_samples"] is None
    assert estimator_parameters(rec, BenchOptions(adapt_preset=False), al)["acc_lp_samples"] == 80.0
    quiet = synthesize_recording(duration_s=6.0, still_s=3.0, sample_rate=40.0, seed=4)
    al, _ = align_recording(quiet, BenchOptions())
    assert adapted_sigmas(quiet, BenchOptions(), al)["acc_lp_samples"] is None
    assert not _adaptation_report(quiet, BenchOptions(), al)["acc_lp_shortened"]


def test_the_zero_rate_sigma_is_raised_for_a_noisier_gyro():
    """adapt_preset with a gyro noisier than the preset assumes: the MEKF's rest detection believes the
    zero-rate pseudo-measurement no more than the still interval's gyro noise a sample (its sigma not
    given), and the parameters and the summary say so; a sigma given, the rest detection off, another
    variant, adapt_preset off or a gyro as quiet as BROAD's leave the estimator's 1e-3 rad/s."""
    from orchestrator.bench import DEFAULT_REST_SIGMA, _adaptation_report, estimator_parameters

    rec = synthesize_recording(duration_s=6.0, still_s=3.0, sample_rate=40.0, gyro_sigma=5e-3, seed=4)
    al, _ = align_recording(rec, BenchOptions())
    white = max(al.still.gyro_std)
    assert white > 3.0 * DEFAULT_REST_SIGMA
    assert adapted_sigmas(rec, BenchOptions(), al)["rest_sigma"] == white
    assert estimator_parameters(rec, BenchOptions(), al)["rest_sigma"] == white
    report = _adaptation_report(rec, BenchOptions(), al)
    assert report["rest_sigma_raised"] and report["rest_sigma_used"] == white
    for left in (BenchOptions(rest_sigma=2e-3), BenchOptions(rest_rate=0.0), BenchOptions("FKEqb", "vectors", "gated"),
                 BenchOptions(adapt_preset=False)):
        assert left.adapt_preset is False or adapted_sigmas(rec, left, al)["rest_sigma"] is None
        expected = 2e-3 if left.rest_sigma is not None else DEFAULT_REST_SIGMA
        assert estimator_parameters(rec, left, al)["rest_sigma"] == expected
    quiet = synthesize_recording(duration_s=6.0, still_s=3.0, seed=4)  # BROAD's rate and a BROAD-like gyro
    al, _ = align_recording(quiet, BenchOptions())
    assert max(al.still.gyro_std) > DEFAULT_REST_SIGMA  # a sample noisier than 1e-3, but the density as BROAD's
    assert adapted_sigmas(quiet, BenchOptions(), al)["rest_sigma"] is None
    assert estimator_parameters(quiet, BenchOptions(), al)["rest_sigma"] == DEFAULT_REST_SIGMA
    assert not _adaptation_report(quiet, BenchOptions(), al)["rest_sigma_raised"]


def test_the_raised_zero_rate_sigma_lets_the_bias_be_learnt_in_a_turn_at_100_hz():
    """The slow rotation at 100 Hz with the document's noise (a gyro 3.3 times noisier a sample than
    the 1e-3 rad/s the rest detection assumes): with the zero-rate sigma raised to the gyro's noise
    the bias is not held after the still start as if it were exact, and the turn's total RMSE is
    lower (measured 0.151 against 0.192 deg; still not within 0.1 deg of the document's filter,
    0.036: docs/bench.md)."""
    from orchestrator.bench import DEFAULT_REST_SIGMA

    rec = _document_noise_recording((0.01, -0.01, 0.05), sample_rate=100.0)
    raised = _total_rmse(rec, BenchOptions())
    held = _total_rmse(rec, BenchOptions(rest_sigma=DEFAULT_REST_SIGMA))
    print(f"\nslow rotation at 100 Hz: total RMSE zero-rate sigma raised {raised:.3f} deg, 1e-3 rad/s {held:.3f} deg")
    assert raised < 0.85 * held


def test_bench_default_is_the_tuned_set_of_the_accuracy_benchmark():
    """BenchOptions() is benchmarks/broad_accuracy.py's MEKF_TUNED (the set chosen on all 21 BROAD trials)
    bit for bit, on a recording replayed with BROAD's gyro timing."""
    import dataclasses
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from broad_accuracy import MEKF_TUNED

    rec = dataclasses.replace(synthesize_recording(duration_s=6.0, still_s=2.0, seed=4), meta={"format": "BROAD .mat"})
    fields = dict(MEKF_TUNED)
    sigmas = {name: tuple(fields.pop(name)) for name in ("R_sigma", "Q_sigma", "P0_sigma") if name in fields}
    tuned = BenchOptions(**fields)
    al, _ = align_recording(rec, tuned)
    np.testing.assert_array_equal(run_core(rec, BenchOptions(), al), run_core(rec, tuned, al, **sigmas))


def test_the_disturbance_gate_options_reach_the_estimator():
    """BenchOptions' mag_gate_* become the FMU's parameters and the core's filter configuration
    (off by default, so the default run is the filter without the gate)."""
    from fmus.estimator.slave import estimator_from_parameters, parameter_starts
    from orchestrator.bench import estimator_parameters

    rec = synthesize_recording(duration_s=4.0, still_s=2.0, seed=4)
    options = BenchOptions(mag_dev_weight=0.0, mag_gate_norm=0.15, mag_gate_dip=0.1, mag_gate_samples=500.0)
    al, _ = align_recording(rec, options)
    config = estimator_from_parameters({**parameter_starts(), **estimator_parameters(rec, options, al)}).filter.config
    assert (config.mag_gate_norm, config.mag_gate_dip, config.mag_gate_samples) == (0.15, 0.1, 500.0)
    default = estimator_from_parameters({**parameter_starts(), **estimator_parameters(rec, BenchOptions(), al)})
    assert default.filter.config.mag_gate_norm == 0.0


def test_the_weighting_dead_zone_options_reach_the_estimator():
    """BenchOptions' mag_dev_deadband and mag_dev_deadband_dip become the FMU's parameters and the core's
    filter configuration (off by default, so the default run is the weighting without the zone)."""
    from fmus.estimator.slave import estimator_from_parameters, parameter_starts
    from orchestrator.bench import estimator_parameters

    rec = synthesize_recording(duration_s=4.0, still_s=2.0, seed=4)
    options = BenchOptions(mag_dev_deadband=0.06, mag_dev_deadband_dip=0.05)
    al, _ = align_recording(rec, options)
    config = estimator_from_parameters({**parameter_starts(), **estimator_parameters(rec, options, al)}).filter.config
    assert (config.mag_dev_deadband, config.mag_dev_deadband_dip) == (0.06, 0.05)
    default = estimator_from_parameters({**parameter_starts(), **estimator_parameters(rec, BenchOptions(), al)})
    assert (default.filter.config.mag_dev_deadband, default.filter.config.mag_dev_deadband_dip) == (0.0, 0.0)


@pytest.mark.integration
def test_unix_time_stamps_replay_the_same_samples(tmp_path, fmu_dir, player_and_estimator):
    """A logger's UNIX time (t = 1.7e9 s): each sample is replayed at its own stamp. The table took a
    time within 1e-9 |t| (1.7 s at that time) of a stamp as at it, so row 0 showed sample 84 and the
    still start was skipped (17 deg instead of 0.8, silently)."""
    import dataclasses

    from fmus.player.recording import write_recording_csv

    rec = synthesize_recording(duration_s=6.0, still_s=3.0, seed=3)
    plain = run_bench(write_recording_csv(tmp_path / "plain.csv", rec), tmp_path / "a", BenchOptions(),
                      fmu_dir=fmu_dir, plots=False)
    late = dataclasses.replace(rec, time=rec.time + 1.7e9)
    epoch = run_bench(write_recording_csv(tmp_path / "epoch.csv", late), tmp_path / "b", BenchOptions(),
                      fmu_dir=fmu_dir, plots=False)
    a, b = (np.loadtxt(p / "results.csv", delimiter=",", skiprows=1) for p in (tmp_path / "a", tmp_path / "b"))
    header = (tmp_path / "a" / "results.csv").read_text().splitlines()[0].split(",")
    gyro = header.index("recording.gyro_x")
    assert np.array_equal(a[:, gyro], b[:, gyro])  # the same sample on every row
    ra, rb = plain.summary["accuracy"]["total_rmse_deg"], epoch.summary["accuracy"]["total_rmse_deg"]
    assert abs(ra - rb) < 1e-3, (ra, rb)


@pytest.mark.integration
def test_unix_time_stamps_through_the_player_fmu(tmp_path, fmu_dir, player_and_estimator):
    """The RecordingPlayer FMU at t = 2^30 s (stamps k/64 s from there, exact in binary, so uniform and
    replayed by the FMU): the same samples, the same estimate as from t = 0."""
    import dataclasses

    from fmus.player.recording import write_recording_csv

    rec = synthesize_recording(duration_s=6.0, sample_rate=64.0, still_s=3.0, seed=4)
    rec = dataclasses.replace(rec, time=np.arange(len(rec.time)) / 64.0)
    late = dataclasses.replace(rec, time=rec.time + 2.0 ** 30)
    options = BenchOptions(source="fmu", gyro_timing="start")
    runs = [run_bench(write_recording_csv(tmp_path / f"{name}.csv", r), tmp_path / name, options, fmu_dir=fmu_dir,
                      plots=False) for name, r in (("plain", rec), ("late", late))]
    assert not runs[1].summary["timing"].get("regridded")
    a, b = (np.loadtxt(tmp_path / n / "results.csv", delimiter=",", skiprows=1) for n in ("plain", "late"))
    assert np.array_equal(a[:, 1:], b[:, 1:])
    # a 50-Hz logger's UNIX time (1.7e9 + k * 0.02 s, as a logger writes it: exact only to the 2.4e-7 s a double
    # resolves there) is uniform too: it was called "jittered by up to 0.000238 ms" and refused by the FMU
    rec50 = synthesize_recording(duration_s=4.0, still_s=2.0, sample_rate=50.0, seed=1)
    unix = dataclasses.replace(rec50, time=1.7e9 + np.arange(len(rec50.time)) * 0.02)
    timing = unix.timing()
    assert timing["uniform"] and 1e-7 < timing["max_step_deviation_s"] < 1e-6
    fed = run_bench(write_recording_csv(tmp_path / "unix.csv", unix), tmp_path / "unix", options, fmu_dir=fmu_dir,
                    plots=False)
    assert not fed.summary["timing"].get("regridded") and fed.summary["status"] == "ok"


@pytest.mark.integration
def test_what_the_reader_ignored_or_assumed_is_said(tmp_path, fmu_dir, player_and_estimator):
    """A misspelt header key is warned of (it was ignored silently: 'gyro_timming: end' ran as start), the
    units as read are in the summary, a recording where no sample counts says there are no error figures,
    and a gyro that turns the other way than the other sensors is named as an axis problem, not a unit."""
    import dataclasses

    from fmus.player.recording import write_recording_csv

    rec = synthesize_recording(duration_s=8.0, still_s=3.0, seed=5)
    path = write_recording_csv(tmp_path / "r.csv", rec)
    text = path.read_text()
    path.write_text(text.replace("# gyro_unit: rad/s", "# gyro_unit: rad/s\n# gyro_timming: end"))
    out = run_bench(path, tmp_path / "a", BenchOptions(), fmu_dir=fmu_dir, plots=False).summary
    assert "header key 'gyro_timming' is not one the reader knows (did you mean gyro_timing?): ignored" in \
        out["warnings"]
    assert out["units"] == {"time_unit": "s", "gyro_unit": "rad/s", "acc_unit": "g", "mag_unit": "nT"}
    still = write_recording_csv(tmp_path / "s.csv", dataclasses.replace(rec, movement=np.zeros(len(rec.time), bool)))
    out = run_bench(still, tmp_path / "b", BenchOptions(), fmu_dir=fmu_dir, plots=False).summary
    assert any(w.startswith("accuracy: no sample has both a reference attitude and movement = 1") for w in
               out["warnings"])
    from orchestrator.bench import gyro_scale_check

    flipped = dataclasses.replace(rec, gyro=-rec.gyro)
    check = gyro_scale_check(flipped)
    assert check["scale"] < -0.25 and "the other way round" in check["warnings"][0]
    assert "deg/s" not in check["warnings"][0]


@pytest.mark.integration
def test_an_option_the_measurement_does_not_use_is_not_reported_as_used(tmp_path, fmu_dir, player_and_estimator):
    """--mag-mode with --measurement accmag changed nothing, and summary.json said mag_mode full."""
    from fmus.player.recording import write_recording_csv

    path = write_recording_csv(tmp_path / "r.csv", synthesize_recording(duration_s=4.0, still_s=3.0, seed=1))
    runs = [run_bench(path, tmp_path / m, BenchOptions(measurement="accmag", mag_mode=m), fmu_dir=fmu_dir,
                      plots=False) for m in ("full", "heading")]
    assert (tmp_path / "full" / "results.csv").read_bytes() == (tmp_path / "heading" / "results.csv").read_bytes()
    assert runs[0].summary["estimator"]["mag_mode"] == "not used (accmag measurement; full given)"


@pytest.mark.parametrize("sig, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_stopped_bench_keeps_its_rows_and_says_so(tmp_path, fmu_dir, player_and_estimator, sig, code):
    """Ctrl-C or SIGTERM during a replay stops it between samples (not inside the estimator FMU, which
    would then be blamed), keeps the rows so far with their error columns, and says so; the summary
    says it was interrupted."""
    import signal
    import subprocess
    import sys
    import threading

    rec = write_recording_csv(tmp_path / "long.csv", synthesize_recording(duration_s=600.0, still_s=2.0,
                                                                          sample_rate=50.0, seed=2))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "bench", str(rec), "--out", str(out),
                             "--no-plots", "--fmu-dir", str(fmu_dir)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    err: list = []
    replaying = threading.Event()

    def read_stderr() -> None:  # the progress bar (shown after a second of the replay) says it is under way
        for chunk in iter(lambda: proc.stderr.read(1), ""):
            err.append(chunk)
            if chunk == "%":
                replaying.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        assert replaying.wait(120), "".join(err)
        proc.send_signal(getattr(signal, sig))
        proc.wait(120)
        reader.join(30)
    finally:
        proc.kill()
    stderr = "".join(err)
    assert proc.returncode == code, stderr
    lines = [line for line in stderr.replace("\r", "\n").splitlines() if line.startswith("airbearing:")]
    assert lines[0] == f"airbearing: error: stopped by {'Ctrl-C' if sig == 'SIGINT' else 'SIGTERM'}", stderr
    assert "fmi2" not in stderr and "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    kept = np.genfromtxt(out / "results.csv", delimiter=",", names=True)
    assert 0 < len(kept) < 30001 and summary["rows"] == len(kept)
    assert lines[1].startswith(f"airbearing: the {len(kept)} rows replayed before it are in")
    assert summary["last_time_s"] == pytest.approx(kept["time"][-1])
    assert "bencherr_total_deg" in kept.dtype.names


def test_the_error_split_does_not_depend_on_the_recordings_quaternion_convention(tmp_path, fmu_dir,
                                                                                 player_and_estimator):
    """The same recording written with its reference as body -> reference and as reference -> body quaternions
    gives the same total, heading and inclination errors (they are split about the reference's vertical; the
    reference -> body form was split in the body frame: 0.229 / 0.177 / 0.145 deg instead of 0.229 / 0.227 /
    0.025 on a user's recording), per sample and as RMSE; the bench.q columns stay in each file's convention."""
    rec = synthesize_recording(duration_s=6.0, still_s=2.0, sample_rate=50.0, seed=5)
    a = write_recording_csv(tmp_path / "b2r.csv", rec)
    b = write_recording_csv(tmp_path / "r2b.csv", dataclasses.replace(rec, quaternion="reference-to-body"))
    out_a = run_bench(a, tmp_path / "a", BenchOptions(), fmu_dir=fmu_dir, plots=False)
    out_b = run_bench(b, tmp_path / "b", BenchOptions(), fmu_dir=fmu_dir, plots=False)
    for key in ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg"):
        assert out_b.summary["accuracy"][key] == pytest.approx(out_a.summary["accuracy"][key], rel=1e-12, abs=1e-12)
    for key in ("bench.err_total_deg", "bench.err_heading_deg", "bench.err_inclination_deg"):
        np.testing.assert_allclose(out_b.columns[key], out_a.columns[key], rtol=1e-9, atol=1e-9)
    assert out_a.summary["accuracy"]["heading_rmse_deg"] != pytest.approx(
        out_a.summary["accuracy"]["inclination_rmse_deg"])
    # each file's own convention in its bench.q columns: the vector parts of one are those of the other negated
    np.testing.assert_allclose(out_b.columns["bench.q_x"], -out_a.columns["bench.q_x"], atol=1e-12)


def test_a_saturated_or_corrupt_gyro_is_warned_of():
    """A gyro clipped at its range (trial 07 at 500 deg/s: 85.7 deg of error instead of 1.74) or holding a corrupt
    sample (1e30 rad/s: 59 deg) gave no warning at all; each is now named with its axis and rows. A still table's
    coarsely quantised gyro (a few levels, repeated) and the synthetic recordings are not called saturated."""
    import dataclasses

    from orchestrator.bench import gyro_range_check

    rec = synthesize_recording(duration_s=20.0, still_s=2.0, sample_rate=100.0, seed=3)
    assert gyro_range_check(rec) == []
    top = 0.5 * float(np.max(np.abs(rec.gyro[:, 2])))
    clipped = dataclasses.replace(rec, gyro=np.clip(rec.gyro, -top, top))
    warned = gyro_range_check(clipped)
    assert any(w.startswith("gyro_z: ") and "samples sit at its largest magnitude" in w and "saturates" in w
               for w in warned), warned
    spiked = rec.gyro.copy()
    spiked[700, 1] = 1e30
    warned = gyro_range_check(dataclasses.replace(rec, gyro=spiked))
    assert warned == [f"gyro_y: 1e+30 rad/s in data row 701, beyond any MEMS gyro's range (70 rad/s): a corrupt "
                      "sample? The estimate turns with it; replace such samples with nan (a missing sample, held "
                      "over) or check the gyro_unit"]
    rng = np.random.default_rng(1)
    still = dataclasses.replace(rec, gyro=np.round(rng.normal(0.0, 0.002, rec.gyro.shape) / 0.001) * 0.001)
    assert gyro_range_check(still) == []


def test_what_the_variant_and_measurement_leave_unused_is_said_so_in_the_summary(tmp_path, fmu_dir,
                                                                                 player_and_estimator):
    """summary.json listed mag_dev_weight 5 under accmag (the same run as 0) and the MEKF's rest detection,
    low-pass and heading options for FKEqb as the estimator's parameters; each is now "not used (why; X given)",
    and what is used keeps its value."""
    from fmus.player.recording import write_recording_csv

    rec = write_recording_csv(tmp_path / "r.csv", synthesize_recording(duration_s=4.0, still_s=2.0, seed=2))
    est = run_bench(rec, tmp_path / "a", BenchOptions(variant="FKEqb", measurement="accmag", tuning="document",
                                                      mag_dev_weight=5.0), fmu_dir=fmu_dir, plots=False).summary["estimator"]
    assert est["mag_dev_weight"] == "not used (accmag measurement; 5.0 given)"
    assert est["rest_rate"].startswith("not used (FKEqb: an MEKF parameter;")
    assert est["heading_decoupled"].startswith("not used (accmag measurement;")
    assert est["variant"] == "FKEqb" and est["q_noise"] == "density"
    est = run_bench(rec, tmp_path / "b", BenchOptions(), fmu_dir=fmu_dir, plots=False).summary["estimator"]
    assert not any("not used" in str(v) for v in est.values()), est  # the default uses all it records


def test_an_alignment_that_disagrees_with_the_reference_is_warned_of():
    """An accelerometer that reads gravity instead of specific force aligned the table upside down: 180 deg of
    error and no warning. The alignment's tilt is now checked against the recording's reference over the still
    interval (within 0.4 deg on the 21 BROAD trials; 5 deg allowed)."""
    import dataclasses

    from orchestrator.bench import alignment_check

    rec = synthesize_recording(duration_s=6.0, still_s=3.0, sample_rate=50.0, seed=2)
    al, _ = align_recording(rec, BenchOptions())
    assert alignment_check(rec, al) == []
    flipped = dataclasses.replace(rec, acc=-rec.acc)
    al, _ = align_recording(flipped, BenchOptions())
    (warning,) = alignment_check(flipped, al)
    assert warning.startswith("self-alignment: the initial tilt is 1") and "+1 g up at rest, not gravity" in warning
    assert alignment_check(dataclasses.replace(rec, q_ref=None), al) == []  # nothing to compare with



def test_still_detection_options_and_a_broad_mat_are_checked_as_the_csv_is(tmp_path):
    """The API's still-detection options are named as given (still_window_s = 0 was reported as window_s, and
    min_still_s = -1 was taken); a .mat's movement of 0.5 and a zero reference quaternion are refused as the CSV
    reader refuses them (they were taken as movement and normalised to NaN, silently); a recording without a
    reference that cannot be aligned is not told that --no-align starts from its reference."""
    import scipy.io

    from orchestrator.bench import BenchError

    rec = synthesize_recording(duration_s=4.0, still_s=2.0, seed=1)
    for options, says in ((BenchOptions(still_window_s=0.0), "bench option still_window_s = 0.0 is not allowed"),
                          (BenchOptions(min_still_s=-1.0), "bench option min_still_s = -1.0 is not allowed: it must "
                                                           "be a finite number >= 0")):
        with pytest.raises(BenchError, match=says):
            align_recording(rec, options)
    n = 200
    fields = {"imu_gyr": np.zeros((n, 3)), "imu_acc": np.tile([0.0, 0.0, 9.81], (n, 1)),
              "imu_mag": np.tile([20.0, 0.0, -40.0], (n, 1)), "opt_quat": np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
              "movement": np.zeros(n), "sampling_rate": 100.0}
    moved = dict(fields, movement=np.where(np.arange(n) == 150, 0.5, 0.0))
    scipy.io.savemat(tmp_path / "moved.mat", moved)
    with pytest.raises(RecordingError, match=r"movement is 0.5 in sample 151"):
        read_recording(tmp_path / "moved.mat")
    zero = fields["opt_quat"].copy()
    zero[40] = 0.0
    scipy.io.savemat(tmp_path / "zero.mat", dict(fields, opt_quat=zero))
    with pytest.raises(RecordingError, match=r"opt_quat row 41 has norm 0: a reference quaternion is a unit"):
        read_recording(tmp_path / "zero.mat")
    moving = dataclasses.replace(synthesize_recording(duration_s=4.0, still_s=0.0, seed=1), q_ref=None)
    with pytest.raises(BenchError, match=r"--no-align\) to start from the identity attitude: this recording has no "
                                         r"reference"):
        align_recording(moving, BenchOptions())
