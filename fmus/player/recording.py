"""Recorded IMU data: the project's CSV format, the BROAD ``.mat`` files, and the conventions.

numpy only (scipy for ``.mat``), no FMI; copied into the ``RecordingPlayer`` FMU.

The CSV format (``orchestrator/recordings/README.md`` documents it for people)
------------------------------------------------------------------------------
Comment lines ``# key: value`` first, then one header line of column names, then one row
per sample, comma separated, ``nan`` for a missing value::

    # airbearing recording 1
    # frame: ENU
    # quaternion: body-to-reference
    # gyro_unit: rad/s
    # acc_unit: m/s^2
    # mag_unit: uT
    # source: free text
    time,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z,q_ref_w,q_ref_x,q_ref_y,q_ref_z,movement

- ``time`` first, increasing, in s (``time_unit`` s, ms, us or ns: a logger's clock in milliseconds
  or microseconds is read as such); the sample rate is ``1 / median(diff(time))``.
- ``gyro_*`` (``gyro_unit`` rad/s or deg/s), ``acc_*`` (``acc_unit`` g or m/s^2, the specific
  force: up at rest), ``mag_*`` (``mag_unit`` nT, uT, G or mG), all in the sensor's (body) axes.
- Optional reference attitude ``q_ref_w, q_ref_x, q_ref_y, q_ref_z`` (named by component, so
  "scalar first or last" is only a matter of column order), a Hamilton unit quaternion;
  ``quaternion: body-to-reference`` means it rotates body vectors into the reference frame
  (``v_ref = q v_body q*``), ``reference-to-body`` the inverse. ``frame`` (NED or ENU) is the
  reference frame. Both keys are required when the columns are present.
- Optional ``movement`` (0/1): the samples that count for error measures (all when absent).
- Optional ``mag_reference: x, y, z``: the reference field in ``frame`` and ``mag_unit``; when
  absent the bench takes the field from the still interval (magnetic north).

Conventions
-----------
Ours (SPEC.md section 2): NED reference, quaternion ``[e1, e2, e3, eta]`` scalar last with
``C(q) = (eta^2 - e.e) I3 + 2 e e^T - 2 eta [e x]`` mapping reference to body. Read as a
Hamilton quaternion ``(w, x, y, z) = (eta, e1, e2, e3)`` the same four numbers rotate body
vectors into NED (``C(q)^T`` is the Hamilton rotation matrix), so our quaternion *is* the
Hamilton body-to-NED quaternion with the scalar moved last. NED and ENU are related by
``v_ENU = T v_NED``, ``T = [[0,1,0],[1,0,0],[0,0,-1]]`` (swap x and y, negate z), a proper
rotation of 180 deg about ``(1, 1, 0)/sqrt(2)``, Hamilton quaternion
``q_T = (0, 1/sqrt2, 1/sqrt2, 0)``. Hence, with ``(x)`` the Hamilton product::

    q_body->ENU (w, x, y, z) = q_T (x) (eta, e1, e2, e3)

which is BROAD's ``opt_quat`` convention (scalar first, IMU-to-ENU).
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np

from ..errors import AirbearingError, is_path

__all__ = ["G0", "Recording", "RecordingError", "read_recording", "read_recording_csv", "write_recording_csv",
           "read_broad_mat", "hamilton_product", "ours_to_reference_quaternion", "reference_to_ours_quaternion",
           "Q_NED_TO_ENU", "FRAMES", "QUATERNION_CONVENTIONS"]

#: Standard gravity, m/s^2 (1 g)
G0 = 9.80665
FRAMES = ("NED", "ENU")
QUATERNION_CONVENTIONS = ("body-to-reference", "reference-to-body")
_S2 = 1.0 / math.sqrt(2.0)
#: Hamilton quaternion (w, x, y, z) of the NED -> ENU change of coordinates
Q_NED_TO_ENU = (0.0, _S2, _S2, 0.0)

#: the header keys the reader uses (docs: orchestrator/recordings/README.md); a key near one of them is warned of
HEADER_KEYS = ("frame", "quaternion", "time_unit", "gyro_unit", "acc_unit", "mag_unit", "mag_reference", "gyro_timing",
               "source")
#: how far from 1 the norm of a reference quaternion may be (rounding in the file), before it is refused
QUATERNION_NORM_TOLERANCE = 0.01
_TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "\u00b5s": 1e-6, "\u03bcs": 1e-6, "ns": 1e-9}
_GYRO_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0}
_ACC_UNITS = {"g": 1.0, "m/s^2": 1.0 / G0, "m/s2": 1.0 / G0, "mg": 1e-3}
_MAG_UNITS = {"nT": 1.0, "uT": 1000.0, "\u00b5T": 1000.0, "\u03bcT": 1000.0, "G": 1e5, "gauss": 1e5, "mG": 100.0}
_REQUIRED = ("time", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z", "mag_x", "mag_y", "mag_z")
_QCOLS = ("q_ref_w", "q_ref_x", "q_ref_y", "q_ref_z")


class RecordingError(AirbearingError, ValueError):
    """A recording that cannot be read: names the file and what is wrong."""


@dataclass
class Recording:
    """A recording in the filter's units, body axes.

    Attributes
    ----------
    time : ndarray (N,)
        s.
    gyro : ndarray (N, 3)
        rad/s.
    acc : ndarray (N, 3)
        Specific force, g.
    mag : ndarray (N, 3)
        nT.
    q_ref : ndarray (N, 4) or None
        Reference attitude in *our* convention (NED -> body, scalar last); NaN rows where
        the reference is missing.
    movement : ndarray (N,) of bool or None
        Samples that count for the error measures.
    frame, quaternion : str
        The recording's own convention (for writing the estimate back in it).
    mag_reference_nT : tuple or None
        Reference field declared by the recording, in *NED*, nT.
    meta : dict
        All header keys, as read.
    source : str
        The file it came from.
    """

    time: np.ndarray
    gyro: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    q_ref: Optional[np.ndarray] = None
    movement: Optional[np.ndarray] = None
    frame: str = "NED"
    quaternion: str = "body-to-reference"
    mag_reference_nT: Optional[tuple] = None
    meta: dict = field(default_factory=dict)
    source: str = ""

    def __len__(self) -> int:
        return len(self.time)

    def timing(self) -> dict:
        """Sample period and how uniform the time stamps are.

        Returns
        -------
        dict
            ``sample_rate_hz``, ``period_s`` (median step), ``max_step_deviation_s`` (largest
            ``|diff(time) - period|``), ``uniform`` (deviation below 1e-6 of the period, or
            1 ns, or four times the resolution of a double at the largest stamp: UNIX-time stamps
            such as 1.7e9 s are exact only to 2.4e-7 s), ``duration_s``.
        """
        d = np.diff(self.time)
        period = float(np.median(d)) if d.size else math.nan
        dev = float(np.max(np.abs(d - period))) if d.size else 0.0
        resolution = 4.0 * float(np.spacing(np.max(np.abs(self.time)))) if d.size else 0.0
        return {"sample_rate_hz": 1.0 / period, "period_s": period, "max_step_deviation_s": dev,
                "uniform": bool(dev <= max(1e-6 * period, 1e-9, resolution)),
                "duration_s": float(self.time[-1] - self.time[0]) if d.size else 0.0}


# -- quaternions ------------------------------------------------------------------------------

def hamilton_product(p, q) -> np.ndarray:
    """Hamilton product ``p (x) q`` of quaternions ``(w, x, y, z)`` (rows broadcast)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack((pw * qw - px * qx - py * qy - pz * qz,
                     pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw), axis=-1)


def _check_convention(frame: str, quaternion: str) -> None:
    if frame not in FRAMES:
        raise RecordingError(f"frame {frame!r} is not one of {', '.join(FRAMES)}")
    if quaternion not in QUATERNION_CONVENTIONS:
        raise RecordingError(f"quaternion convention {quaternion!r} is not one of {', '.join(QUATERNION_CONVENTIONS)}")


def ours_to_reference_quaternion(q_ours, frame: str = "ENU", quaternion: str = "body-to-reference") -> np.ndarray:
    """Our quaternions (NED -> body, scalar last) in a recording's convention, ``(w, x, y, z)``.

    Parameters
    ----------
    q_ours : array_like, shape (..., 4)
    frame : str
        ``NED`` or ``ENU``.
    quaternion : str
        ``body-to-reference`` or ``reference-to-body`` (Hamilton).

    Returns
    -------
    ndarray, shape (..., 4)
        Scalar first, with ``w >= 0``.
    """
    _check_convention(frame, quaternion)
    q = np.asarray(q_ours, dtype=float)
    out = np.stack((q[..., 3], q[..., 0], q[..., 1], q[..., 2]), axis=-1)  # Hamilton body -> NED
    if frame == "ENU":
        out = hamilton_product(np.array(Q_NED_TO_ENU), out)
    if quaternion == "reference-to-body":
        out = out * np.array([1.0, -1.0, -1.0, -1.0])
    return np.where(out[..., :1] < 0.0, -out, out)


def reference_to_ours_quaternion(q_rec, frame: str = "ENU", quaternion: str = "body-to-reference") -> np.ndarray:
    """The inverse of :func:`ours_to_reference_quaternion`: ``(w, x, y, z)`` -> ours, scalar last, ``eta >= 0``.

    NaN rows stay NaN; other rows are normalised.
    """
    _check_convention(frame, quaternion)
    q = np.asarray(q_rec, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    q = q / norm
    if quaternion == "reference-to-body":
        q = q * np.array([1.0, -1.0, -1.0, -1.0])
    if frame == "ENU":
        # q_T^-1 = conj(q_T) = -q_T, the same rotation as q_T
        q = hamilton_product(np.array(Q_NED_TO_ENU) * np.array([1.0, -1.0, -1.0, -1.0]), q)
    out = np.stack((q[..., 1], q[..., 2], q[..., 3], q[..., 0]), axis=-1)
    return np.where(out[..., 3:] < 0.0, -out, out)


def _ned_from(frame: str, v) -> tuple:
    x, y, z = (float(a) for a in v)
    return (y, x, -z) if frame == "ENU" else (x, y, z)


# -- CSV ----------------------------------------------------------------------------------------

def _existing_file(path: Union[str, Path]) -> Path:
    """``path`` if it is a file; else the error that says what it is."""
    if not is_path(path):
        raise RecordingError(f"a recording is named by its file's path (str or Path), not {type(path).__name__}")
    path = Path(path)
    if path.is_dir():
        raise RecordingError(f"recording {path} is a folder, not a file: name the recording file (.csv or .mat)")
    if not path.is_file():
        raise RecordingError(f"recording {path} does not exist")
    return path


def _header(path: Path) -> tuple[dict, list[str], int]:
    """The comment keys, the column names and the number of lines up to the header line.

    Read as other tools write it: a byte-order mark (a spreadsheet's "CSV UTF-8") is not part
    of the first line, and a name in double quotes (R's ``write.csv``) is the name. A header
    separated by semicolons or tabs, or a column without a name (a trailing comma, pandas'
    unnamed index column), is refused with the fix.
    """
    meta: dict[str, str] = {}
    with open(path, "rb") as f:
        head = f.read(4096)
    if head.startswith(b"PK\x03\x04"):
        suffix = path.suffix.lower()
        what = ("an FMU, not a recording: a recording is a CSV text file or a BROAD .mat file" if suffix == ".fmu" else
                "a zip archive, not a CSV text file: unzip it and name the recording in it" if suffix == ".zip" else
                "a zip archive (a spreadsheet workbook such as .xlsx?), not a CSV text file: export it as CSV")
        raise RecordingError(f"{path}: {what}")
    if head.startswith(b"\x1f\x8b"):
        raise RecordingError(f"{path}: gzip-compressed, not a CSV text file: decompress it first (gunzip)")
    if head.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise RecordingError(f"{path}: UTF-16 text: save the CSV as UTF-8")
    if b"\x00" in head:
        raise RecordingError(f"{path}: a binary file, not a CSV text file (a BROAD recording is read by its .mat "
                             "suffix)")
    try:
        return _header_lines(path, meta)
    except UnicodeDecodeError:
        raise RecordingError(f"{path}: not UTF-8 text before its header line ends: save the CSV as UTF-8") from None


def _header_lines(path: Path, meta: dict) -> tuple[dict, list[str], int]:
    with open(path, encoding="utf-8-sig") as f:
        for n, line in enumerate(f):
            s = line.strip()
            if not s:
                continue
            if s.startswith("#"):
                key, sep, value = s[1:].partition(":")
                key, value = key.strip(), value.strip()
                if sep:
                    if key in meta and meta[key] != value and key in HEADER_KEYS:
                        raise RecordingError(f"{path}: the header gives {key} twice, as {meta[key]!r} and {value!r}: "
                                             "keep the one that is true")
                    close = difflib.get_close_matches(key.lower(), HEADER_KEYS, n=1, cutoff=0.75)
                    if key not in HEADER_KEYS and close and " " not in key:
                        meta.setdefault("_header_warnings", []).append(
                            f"header key {key!r} is not one the reader knows (did you mean {close[0]}?): ignored")
                    meta[key] = value
                continue
            columns = [_unquoted(c.strip()) for c in s.split(",")]
            if len(columns) == 1:
                for mark, what in ((";", "semicolons"), ("\t", "tabs")):
                    if mark in s:
                        raise RecordingError(f"{path}: the header line is separated by {what}: the format is "
                                             "comma-separated, with a decimal point (write the file with ',' "
                                             "between values and '.' in numbers)")
            for j, c in enumerate(columns):
                if not c:
                    raise RecordingError(f"{path}: column {j + 1} of the header line has no name (a trailing comma, "
                                         "or an index column written by pandas' to_csv without index=False): "
                                         "every column needs a name")
                if c in columns[:j]:
                    raise RecordingError(f"{path}: column {c!r} appears twice in the header line (columns "
                                         f"{columns.index(c) + 1} and {j + 1}): every name once")
            return meta, columns, n + 1
    raise RecordingError(f"{path}: no header line of column names")


def _unquoted(name: str) -> str:
    """``"name"`` -> ``name`` (a quoted column name); other names as they are."""
    return name[1:-1].strip() if len(name) >= 2 and name[0] == name[-1] == '"' else name


def _first_bad_row(path: Path, skip: int, columns: list) -> Optional[str]:
    """Where a data row the numeric reader refused is wrong: its line number in the file and why (or None)."""
    with open(path, encoding="utf-8", errors="replace") as f:
        for number, line in enumerate(f, start=1):
            if number <= skip or not line.strip() or line.lstrip().startswith("#"):
                continue
            values = line.split("#", 1)[0].strip().split(",")
            if len(values) != len(columns):
                return (f"line {number} has {len(values)} values where the header names {len(columns)} columns; "
                        "every row needs one value per column (nan for a missing one)")
            for name, value in zip(columns, values):
                try:
                    float(value)
                except ValueError:
                    return f"line {number}, column {name}: {value.strip()!r} is not a number (nan for a missing value)"
    return None


def _first_bad_time(t: np.ndarray) -> str:
    """Where a time column first stops being finite and increasing (data row numbers from 1)."""
    bad = np.flatnonzero(~np.isfinite(t))
    back = np.flatnonzero(~(np.diff(t) > 0)) + 1
    if bad.size and (not back.size or bad[0] <= back[0]):
        return f"data row {bad[0] + 1} has time {float(t[bad[0]])!r}"
    k = int(back[0])
    what = "the same time as" if t[k] == t[k - 1] else "an earlier time than"
    return f"data row {k + 1} (t = {float(t[k])!r} s) has {what} the row before it (t = {float(t[k - 1])!r} s)"


def read_recording_csv(path: Union[str, Path]) -> Recording:
    """Read a recording in the project's CSV format (module docstring).

    Raises
    ------
    RecordingError
        Naming the file and the missing column, unknown unit or convention, or bad time.
    """
    path = _existing_file(path)
    meta, columns, skip = _header(path)
    missing = [c for c in _REQUIRED if c not in columns]
    if missing:
        def fold(name: str) -> str:
            return name.lower().replace(" ", "_").replace("-", "_")

        folded = {fold(c): c for c in columns}
        near = [f"{folded[m]} -> {m}" for m in missing if m in folded]
        hint = f" (the names are lower case with '_': {', '.join(near[:3])}{', ...' if len(near) > 3 else ''})" \
            if near else ""
        # "gyro_x [deg/s]", "acc_x (g)": a unit written into the name
        bare = {fold(re.sub(r"\s*[\[(].*[\])]\s*$", "", c).strip()): c for c in columns}
        with_unit = [f"{bare[m]} -> {m}" for m in missing if m in bare and bare[m] != m and m not in folded]
        if with_unit:
            hint += (f" (a unit is not part of a column's name: {', '.join(with_unit[:3])}"
                     f"{', ...' if len(with_unit) > 3 else ''}; units go in the header keys, e.g. "
                     "'# gyro_unit: deg/s', '# acc_unit: m/s^2', '# mag_unit: uT')")
        raise RecordingError(f"{path}: missing column(s) {', '.join(missing)}; the columns are "
                             f"{', '.join(columns)}{hint}")
    if columns[0] != "time":
        raise RecordingError(f"{path}: the first column must be time, not {columns[0]!r}")
    units = {}
    for key, table, default in (("time_unit", _TIME_UNITS, "s"), ("gyro_unit", _GYRO_UNITS, "rad/s"),
                                ("acc_unit", _ACC_UNITS, "g"),
                                ("mag_unit", _MAG_UNITS, "nT")):
        unit = meta.get(key, default)
        if unit not in table:
            raise RecordingError(f"{path}: {key} {unit!r} is not one of {', '.join(table)}")
        units[key] = table[unit]
        meta.setdefault("_units", {})[key] = unit  # as read (declared or the default), for the run's summary
    with open(path, encoding="utf-8-sig", newline="") as handle:
        # the data lines: a line of spaces (a spreadsheet's last row) is as blank as an empty one
        lines = [line for line in handle.read().splitlines()[skip:] if line.strip()]
    if not lines:
        raise RecordingError(f"{path}: no data rows after the header (the column names are there, no sample)")
    try:
        data = np.loadtxt(lines, delimiter=",", comments="#", ndmin=2)
    except ValueError as exc:
        raise RecordingError(f"{path}: {_first_bad_row(path, skip, columns) or exc}") from None
    if data.shape[1] != len(columns):
        raise RecordingError(f"{path}: {data.shape[1]} values per row for {len(columns)} column names")
    col = {c: data[:, j] for j, c in enumerate(columns)}
    if len(data) < 2:
        raise RecordingError(f"{path}: fewer than two samples")
    empty = [c for c in _REQUIRED if not np.any(np.isfinite(col[c]))]
    if empty:
        raise RecordingError(f"{path}: column(s) {', '.join(empty)} hold no number (nan in every row): "
                             "a recording needs all three sensors")
    t = col["time"] * units["time_unit"] if units["time_unit"] != 1.0 else col["time"]
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise RecordingError(f"{path}: time must be finite and strictly increasing: {_first_bad_time(t)}")
    frame = meta.get("frame", "NED")
    quaternion = meta.get("quaternion", "body-to-reference")
    q_ref = None
    present = [c in columns for c in _QCOLS]
    if any(present):
        if not all(present):
            raise RecordingError(f"{path}: the reference quaternion needs all of {', '.join(_QCOLS)}")
        if "frame" not in meta or "quaternion" not in meta:
            raise RecordingError(f"{path}: a reference quaternion needs the header keys 'frame' (NED or ENU) and "
                                 "'quaternion' (body-to-reference or reference-to-body)")
        q_raw = np.column_stack([col[c] for c in _QCOLS])
        norms = np.linalg.norm(q_raw, axis=1)
        off = np.flatnonzero(np.isfinite(norms) & ~(np.abs(norms - 1.0) <= QUATERNION_NORM_TOLERANCE))
        if off.size:
            j = int(off[0])
            raise RecordingError(f"{path}: the reference quaternion of data row {j + 1} has norm {norms[j]:.6g} "
                                 f"({off.size} of {len(norms)} rows are not unit quaternions within "
                                 f"{QUATERNION_NORM_TOLERANCE:.0%}): check the columns q_ref_w .. q_ref_z (order, "
                                 "scale); a row without a reference is nan")
        try:
            q_ref = reference_to_ours_quaternion(q_raw, frame, quaternion)
        except RecordingError as exc:
            raise RecordingError(f"{path}: {exc}") from None
    else:
        try:
            _check_convention(frame, quaternion)
        except RecordingError as exc:
            raise RecordingError(f"{path}: {exc}") from None
    timing = meta.get("gyro_timing")
    if timing is not None and str(timing).strip() not in ("start", "end"):
        raise RecordingError(f"{path}: gyro_timing is {timing!r}: it is start (the sample stamped t is the rate "
                             "over [t, t + h)) or end (over (t - h, t]), in lower case")
    mag_ref = None
    if "mag_reference" in meta:
        try:
            v = [float(x) for x in meta["mag_reference"].split(",")]
        except ValueError:
            v = []
        if len(v) != 3 or not all(np.isfinite(v)) or not any(v):
            raise RecordingError(f"{path}: mag_reference is {meta['mag_reference']!r}: it must be three finite "
                                 "numbers 'x, y, z', not all zero (the reference field in the frame and mag_unit)")
        mag_ref = tuple(units["mag_unit"] * a for a in _ned_from(frame, v))
    movement = None
    if "movement" in columns:
        m = col["movement"]
        bad = np.flatnonzero(np.isfinite(m) & (m != 0.0) & (m != 1.0))
        if bad.size:
            raise RecordingError(f"{path}: movement is {m[bad[0]]:g} in data row {bad[0] + 1}: it is 1 for a sample "
                                 "the error measures count, 0 (or nan) for one they leave out")
        movement = m == 1.0
    return Recording(time=t, gyro=np.column_stack([col[f"gyro_{a}"] for a in "xyz"]) * units["gyro_unit"],
                     acc=np.column_stack([col[f"acc_{a}"] for a in "xyz"]) * units["acc_unit"],
                     mag=np.column_stack([col[f"mag_{a}"] for a in "xyz"]) * units["mag_unit"],
                     q_ref=q_ref, movement=movement, frame=frame, quaternion=quaternion,
                     mag_reference_nT=mag_ref, meta=meta, source=str(path))


def write_recording_csv(path: Union[str, Path], rec: Recording, source: Optional[str] = None) -> Path:
    """Write a :class:`Recording` in the CSV format: rad/s, g, nT, and the reference quaternion
    (if any) in the recording's own ``frame`` and ``quaternion`` convention (scalar first)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    columns = list(_REQUIRED)
    parts = [rec.time[:, None], rec.gyro, rec.acc, rec.mag]
    if rec.q_ref is not None:
        columns += list(_QCOLS)
        parts.append(ours_to_reference_quaternion(rec.q_ref, rec.frame, rec.quaternion))
    if rec.movement is not None:
        columns.append("movement")
        parts.append(rec.movement.astype(float)[:, None])
    data = np.column_stack(parts)
    lines = ["# airbearing recording 1", f"# frame: {rec.frame}", f"# quaternion: {rec.quaternion}",
             "# gyro_unit: rad/s", "# acc_unit: g", "# mag_unit: nT"]
    if rec.mag_reference_nT is not None:
        m = rec.mag_reference_nT  # NED
        v = (m[1], m[0], -m[2]) if rec.frame == "ENU" else m
        lines.append("# mag_reference: " + ", ".join(repr(float(a)) for a in v))
    timing = (rec.meta or {}).get("gyro_timing") or ("end" if "BROAD" in str((rec.meta or {}).get("format", ""))
                                                     else None)
    if timing in ("start", "end"):  # what a sample means goes with it (a BROAD trial's is end)
        lines.append(f"# gyro_timing: {timing}")
    lines.append(f"# source: {source if source is not None else rec.source}")
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write("\n".join(lines) + "\n" + ",".join(columns) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.17g")
    return path


# -- BROAD ----------------------------------------------------------------------------------------

def read_broad_mat(path: Union[str, Path]) -> Recording:
    """A BROAD trial (Laidig et al. 2021, CC BY 4.0) as a :class:`Recording`.

    The file has ``imu_gyr`` (rad/s), ``imu_acc`` (m/s^2), ``imu_mag`` (uT), ``opt_quat``
    (scalar first, IMU-to-ENU; NaN where the cameras lost the markers), ``movement`` and
    ``sampling_rate``; there are no time stamps: ``time = k / sampling_rate``.

    Raises
    ------
    RecordingError
        If the file is missing or lacks a field.
    """
    import scipy.io

    path = _existing_file(path)
    try:
        d = scipy.io.loadmat(str(path), squeeze_me=True)
    except Exception as exc:  # scipy raises several types for a bad file
        raise RecordingError(f"{path}: not a MATLAB file scipy can read: {exc}") from None
    missing = [k for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement", "sampling_rate") if k not in d]
    if missing:
        raise RecordingError(f"{path}: not a BROAD trial, missing {', '.join(missing)}")
    try:
        fs = float(d["sampling_rate"])
    except (TypeError, ValueError):
        fs = math.nan
    if not (math.isfinite(fs) and fs > 0.0):
        raise RecordingError(f"{path}: sampling_rate {d['sampling_rate']!r} is not a rate in Hz (a number > 0)")
    gyr = np.shape(d["imu_gyr"])
    if len(gyr) != 2 or gyr[1] != 3 or gyr[0] < 2:  # the samples are the rows: n x 3
        hint = " (transposed? a BROAD trial has one row per sample)" if len(gyr) == 2 and gyr[0] == 3 else ""
        raise RecordingError(f"{path}: imu_gyr is {' x '.join(map(str, gyr)) or 'a scalar'} where a BROAD trial "
                             f"has n x 3, n >= 2 samples{hint}")
    n = gyr[0]
    for key, width in (("imu_gyr", 3), ("imu_acc", 3), ("imu_mag", 3), ("opt_quat", 4), ("movement", None)):
        shape = np.shape(d[key])
        if shape != ((n, width) if width else (n,)):
            want = f"{n} x {width}" if width else f"{n} values"
            raise RecordingError(f"{path}: {key} is {' x '.join(map(str, shape)) or 'a scalar'} where a BROAD trial "
                                 f"has {want} (one row per sample of imu_gyr)")
    q = np.asarray(d["opt_quat"], dtype=float)
    # the checks of the CSV reader: a reference quaternion is unit (a row of NaN where the cameras lost the
    # markers), and movement is 0 or 1 (it was taken as bool: 0.5 counted, silently)
    norm = np.linalg.norm(q, axis=1)
    off = np.flatnonzero(np.isfinite(norm) & (np.abs(norm - 1.0) > 0.01))
    if off.size:
        raise RecordingError(f"{path}: opt_quat row {off[0] + 1} has norm {norm[off[0]]:.4g}: a reference quaternion "
                             "is a unit quaternion (NaN where the reference was lost)")
    move = np.asarray(d["movement"], dtype=float).ravel()
    bad = np.flatnonzero(np.isfinite(move) & (move != 0.0) & (move != 1.0))
    if bad.size:
        raise RecordingError(f"{path}: movement is {move[bad[0]]:g} in sample {bad[0] + 1}: it is 1 for a sample the "
                             "error measures count, 0 for one they leave out")
    return Recording(time=np.arange(n) / fs, gyro=np.asarray(d["imu_gyr"], dtype=float),
                     acc=np.asarray(d["imu_acc"], dtype=float) / G0, mag=np.asarray(d["imu_mag"], dtype=float) * 1000.0,
                     q_ref=reference_to_ours_quaternion(q, "ENU", "body-to-reference"),
                     movement=move == 1.0, frame="ENU", quaternion="body-to-reference",
                     meta={"format": "BROAD .mat", "sampling_rate": repr(fs), "info": str(d.get("info", "")),
                           "_units": {"time_unit": "s (k / sampling_rate)", "gyro_unit": "rad/s",
                                      "acc_unit": "m/s^2", "mag_unit": "uT"}},
                     source=str(path))


def read_recording(path: Union[str, Path]) -> Recording:
    """A recording by file type: ``.mat`` (BROAD) or the CSV format (anything else)."""
    path = _existing_file(path)
    if path.suffix.lower() == ".mat":
        return read_broad_mat(path)
    return read_recording_csv(path)
