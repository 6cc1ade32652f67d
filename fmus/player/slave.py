"""FMU slave ``RecordingPlayer``: replays a recording's samples as outputs, one per step.

Step semantics (docs/timing.md): the outputs at ``t`` are the latest sample whose time is
at most ``t`` (the sample at ``t`` on the recording's own grid): after initialisation the
sample at the start time, after ``doStep(t, h)`` the sample at ``t + h``. The outputs
depend on no input. So a master on the recording's grid feeds the estimator sample ``k``
at ``t_k``. Before the first sample the first is shown, after the last the last is held
(a warning is logged once).

The recording is read at initialisation from ``path`` (the CSV format of
:mod:`.recording`, or a BROAD ``.mat``), converted to rad/s, g and nT and the reference
quaternion to NED -> body, scalar last (INTERFACE.md). Missing reference samples (NaN) hold
the last valid one with ``ref_valid = 0``.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from pythonfmu.enums import Fmi2Status

from ..errors import ParameterError
from ..fmi_base import ComponentSlave
from .recording import RecordingError, read_recording

_AXES = ("x", "y", "z")


class RecordingPlayer(ComponentSlave):
    """Replays recorded gyro, accelerometer and magnetometer samples (and a reference attitude)."""

    author = "airbearing project"
    description = (
        "Recording player: reads a recording (the project's CSV format or a BROAD .mat) named by the String "
        "parameter path at initialisation and outputs at t the latest sample at or before t "
        "(after initialisation the sample at the start time, after doStep(t, h) the one at t + h): gyro in rad/s, specific force in g, "
        "magnetic field in nT (body axes), the reference attitude as a quaternion NED -> body, scalar last "
        "(held at the last valid sample with ref_valid = 0 where the recording has none), the movement flag "
        "and the sample index. Step the master on the recording's own period (its summary says it)."
    )

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        for axis in _AXES:
            self.add_output(f"gyro_{axis}", "rad/s", f"recorded gyro reading about body {axis}")
        for axis in _AXES:
            self.add_output(f"acc_{axis}", "g", f"recorded specific force along body {axis}")
        for axis in _AXES:
            self.add_output(f"mag_{axis}", "nT", f"recorded magnetic field along body {axis}")
        for i in range(1, 5):
            self.add_output(f"q_ref_{i}", "1", f"reference attitude quaternion component {i} (NED -> body, "
                            "scalar last: 4 is eta)", start=1.0 if i == 4 else 0.0)
        self.add_output("ref_valid", None, "1 if the recording has a reference attitude at this sample, else 0",
                        kind="Integer")
        self.add_output("movement", None, "the recording's movement flag (1 when absent)", kind="Integer")
        self.add_output("sample", None, "index of the sample shown (0-based)", kind="Integer")
        self.add_output("samples", None, "number of samples in the recording", kind="Integer")
        self.add_parameter("path", "", None, "recording file: the project's CSV format or a BROAD .mat", kind="String")
        self._time: list[float] = []
        self._rows: list[tuple] = []  # per sample: the 9 sensor values, the 4 q_ref, ref_valid, movement, index
        self._k = -1  # index of the sample shown by the last doStep (a guess for the next one)
        self._warned = False
        self._t0 = 0.0

    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None) -> None:
        self._t0 = float(start_time)

    def initialize_component(self) -> None:
        if not self.path:
            raise ParameterError("path", self.path, "the name of a recording file")
        try:
            rec = read_recording(self.path)
        except RecordingError as exc:
            raise ParameterError("path", self.path, f"a readable recording ({exc})") from None
        self._time = rec.time.tolist()
        steps = np.diff(rec.time)
        # a time within 1e-9 |t| of a stamp is at it, but never more than a quarter of a step past it: at
        # UNIX time stamps (t = 1e9 s) 1e-9 |t| alone would be a second, fifty samples of a 50-Hz recording
        self._tol_cap = 0.25 * float(steps.min()) if steps.size else math.inf
        mov = [1] * len(rec) if rec.movement is None else [int(v) for v in rec.movement]
        rows = []
        last = (0.0, 0.0, 0.0, 1.0)
        valid = 0
        q = rec.q_ref.tolist() if rec.q_ref is not None else None
        sensors = np.column_stack((rec.gyro, rec.acc, rec.mag)).tolist()
        for k in range(len(rec)):
            if q is not None and all(math.isfinite(v) for v in q[k]):
                last = tuple(q[k])
                valid = 1
            else:
                valid = 0
            rows.append(tuple(sensors[k]) + last + (valid, mov[k], k))
        self._rows = rows
        self._k = -1
        self.samples = len(rec)
        self._show_at(self._t0)

    def _show(self, k: int) -> None:
        (self.gyro_x, self.gyro_y, self.gyro_z, self.acc_x, self.acc_y, self.acc_z,
         self.mag_x, self.mag_y, self.mag_z, self.q_ref_1, self.q_ref_2, self.q_ref_3, self.q_ref_4,
         self.ref_valid, self.movement, self.sample) = self._rows[k]

    def step_component(self, current_time: float, step_size: float) -> None:
        self._show_at(current_time + step_size)

    def _show_at(self, current_time: float) -> None:
        """Show the latest sample at or before ``current_time`` (the next one is tried first)."""
        time = self._time
        tol = min(1e-9 * max(1.0, abs(current_time)), self._tol_cap)
        limit = current_time + tol
        # the master steps on the recording's grid: the sample is usually the one after the last shown
        k = self._k + 1
        if not (0 < k < len(time) and time[k] <= limit and (k + 1 == len(time) or time[k + 1] > limit)):
            k = bisect.bisect_right(time, limit) - 1
            if k < 0:
                k = 0
        self._k = k
        if k == len(time) - 1 and current_time > time[-1] + tol and not self._warned:
            self._warned = True
            self.log(f"{self.instance_name}: t = {current_time:.6g} s is after the last sample "
                     f"({time[-1]:.6g} s): holding it", Fmi2Status.warning)
        self._show(k)
