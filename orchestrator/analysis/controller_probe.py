"""The controller as it behaves: its FMU probed through FMI, its law identified per axis.

Nothing here reads the built-in law's code or parameters: the controller FMU of the run
(built-in, ``--replace``\\ d or from an SSP) is instantiated with the run's parameters and
driven through FMI. A probe of axis ``i`` at ``(e, w)`` restores the state saved after
initialisation (all inputs zero, references zero), sets the angle input of axis ``i`` to
``e`` and its rate input to ``w`` and reads ``u_i``:

- right after the set when the command really follows the inputs set at ``t`` (direct
  feedthrough, docs/timing.md: our controller);
- after one ``fmi2DoStep`` otherwise (a sample-and-hold controller that computes in its step).

Which of the two holds is measured (:func:`detect_timing`), and compared with what the
model description declares, because the host's timing depends on both: only a command that
is declared *and* really computed from the inputs set at ``t`` reaches the plant in the same
step under Gauss-Seidel.

Identification per axis (:func:`identify_axis`), every boundary located by bisection to
``angle_tol`` / ``rate_tol`` (0.01 deg, 0.01 deg/s by default):

1. **Dead band**: along ``w = 0`` the first angle error on each side with a non-zero command.
2. **Kind**: a relay if the command takes at most two non-zero values (``+U``, ``-U``),
   continuous otherwise.
3. **Relay**: along vertical lines ``e = e_j`` (12 per side, from just outside the dead band
   to 170 deg) the rate where the command changes sign. The switching boundary
   ``v(|e|) = -sgn(e) w*(e)`` is fitted by ``min(s |e|, w_lim)``: the slope ``s`` of the
   switching line and a plateau, the rate limit (None if the line stays below it). A boundary
   the fit misses by more than the resolution is a curve: kind ``"other"``.
4. **Continuous**: the gains near the origin by central differences, ``u = -(K_e e + K_w w)``,
   the saturation level, the zero-command line.
5. **Internal state**: at points beside the boundary the probe is repeated after 20 steps at
   the opposite corner of the plane; a different command means memory (or time dependence):
   kind ``"other"``. For ``"other"`` the switching boundary is kept as sampled and the
   describing function is measured by driving the FMU with ``e = A sin(w t)``,
   ``w = A w cos(w t)`` (:func:`measure_describing_function`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import numpy as np

from .fmi_probe import FmuSession, ProbeError, declared_dependencies
from .results import ANGLES, AXES

__all__ = ["ProbeOptions", "ControllerProbe", "detect_timing", "identify_axis", "identify_controller",
           "measure_describing_function", "CONTROLLER_INPUTS", "CONTROLLER_OUTPUTS"]

#: the controller's interface (INTERFACE.md)
CONTROLLER_INPUTS = tuple(ANGLES) + tuple(f"w_{x}" for x in AXES) + tuple(f"{a}_ref" for a in ANGLES)
CONTROLLER_OUTPUTS = tuple(f"u_{x}" for x in AXES)

_DEG = math.pi / 180.0
_ZERO = 1e-12  # |u| below this is no command


@dataclass(frozen=True)
class ProbeOptions:
    """Ranges and resolution of the controller probe (SI units).

    Attributes
    ----------
    angle_max : float
        Largest angle error probed (rad); 170 deg shows a rate limit reached only far out.
    rate_max : float
        Largest rate probed (rad/s).
    angle_tol, rate_tol : float
        Bisection resolution in angle (rad) and rate (rad/s).
    boundary_points : int
        Vertical lines per side on which the switching rate is located.
    map_points : int
        Points per side of the command map drawn on the phase plane.
    """

    angle_max: float = 170.0 * _DEG
    rate_max: float = 60.0 * _DEG
    angle_tol: float = 0.01 * _DEG
    rate_tol: float = 0.01 * _DEG
    boundary_points: int = 12
    map_points: int = 25


class ControllerProbe:
    """A controller FMU set up for probing one axis at a time.

    Parameters
    ----------
    session : FmuSession
        Initialised with the run's parameters.
    step : float
        Communication step of the run (s).

    Raises
    ------
    ProbeError
        The FMU lacks an interface variable, or its command does not respond to the inputs.
    """

    def __init__(self, session: FmuSession, step: float) -> None:
        # the references are optional: a controller without them regulates to zero, as the probe holds them
        needed = [n for n in CONTROLLER_INPUTS if not n.endswith("_ref")]
        session.require(tuple(needed) + CONTROLLER_OUTPUTS, "probing the controller")
        self.session = session
        self.h = float(step)
        self.evaluations = 0
        session.set({n: 0.0 for n in CONTROLLER_INPUTS if n in session.variables})
        session.save()
        self.declared = {}
        for i, x in enumerate(AXES):
            deps = declared_dependencies(session.md, f"u_{x}")
            self.declared[x] = deps is None or ANGLES[i] in deps or f"w_{x}" in deps
        self.timing = detect_timing(self)
        self.stepped = self.timing["probe"] == "set inputs, doStep, read"

    def raw(self, axis: int, e: float, w: float, stepped: bool) -> float:
        """Command of ``axis`` at ``(e, w)`` from the saved state, read after the set or after one step."""
        s = self.session
        self.evaluations += 1
        s.restore()
        s.set({ANGLES[axis]: e, f"w_{AXES[axis]}": w})
        if stepped:
            s.step(s.start_time, self.h)
        return s.get([f"u_{AXES[axis]}"])[0]

    def command(self, axis: int, e: float, w: float) -> float:
        """Command of ``axis`` at angle error ``e`` (rad) and rate ``w`` (rad/s), as the plant gets it."""
        return self.raw(axis, e, w, self.stepped)

    def after_history(self, axis: int, e: float, w: float, e0: float, w0: float, n: int = 20) -> float:
        """Command at ``(e, w)`` after ``n`` steps held at ``(e0, w0)``."""
        s = self.session
        self.evaluations += 1
        s.restore()
        names = [ANGLES[axis], f"w_{AXES[axis]}"]
        t = s.start_time
        for k in range(n):
            s.set(dict(zip(names, (e0, w0))))
            s.step(t + k * self.h, self.h)
        s.set(dict(zip(names, (e, w))))
        if self.stepped:
            s.step(t + n * self.h, self.h)
        return s.get([f"u_{AXES[axis]}"])[0]


def detect_timing(probe: ControllerProbe) -> dict:
    """Whether the command follows the inputs set at ``t`` or only the step, against the declaration.

    Probes every axis at angle errors of +/-30 deg and rates of +/-20 deg/s, read after the
    set and after one step.

    Returns
    -------
    dict
        ``probe`` (how commands are read), ``feedthrough_measured``, ``feedthrough_declared``
        (per axis, from ``ModelStructure``) and ``same_step`` (True when a host that honours
        the declaration can give the plant the command of ``t`` at ``t``).

    Raises
    ------
    ProbeError
        If no command changes in either reading.
    """
    pts = [(30 * _DEG, 0.0), (-30 * _DEG, 0.0), (0.0, 20 * _DEG), (0.0, -20 * _DEG),
           (30 * _DEG, 10 * _DEG), (-30 * _DEG, -10 * _DEG)]
    respond_set, respond_step = {}, {}
    for i, x in enumerate(AXES):
        base_set = probe.raw(i, 0.0, 0.0, False)
        base_step = probe.raw(i, 0.0, 0.0, True)
        respond_set[x] = any(abs(probe.raw(i, e, w, False) - base_set) > _ZERO for e, w in pts)
        respond_step[x] = any(abs(probe.raw(i, e, w, True) - base_step) > _ZERO for e, w in pts)
    if not any(respond_set.values()) and not any(respond_step.values()):
        raise ProbeError(probe.session.component,
                         f"{probe.session.model_name}: no command changes for angle errors of +/-30 deg or rates "
                         "of +/-20 deg/s, read after setting the inputs or after one step: nothing to identify")
    measured = all(respond_set[x] or not respond_step[x] for x in AXES) and any(respond_set.values())
    declared = all(probe.declared.values())
    if measured and declared:
        note = ("declared and measured direct feedthrough: the command at t is computed from the inputs set at t "
                "(probed by setting inputs and reading, no step)")
    elif measured:
        note = ("the command follows the inputs set at t but the model description declares no dependency: a host "
                "that honours it reads the command before the inputs of t are set, one step late")
    elif declared:
        note = ("declared direct feedthrough, but the command changes only in doStep (probed by setting inputs, "
                "stepping once and reading): a host reads the command computed from the previous inputs, one step late")
    else:
        note = ("no direct feedthrough (declared and measured): the command changes in doStep from the inputs set "
                "before it, so it reaches the plant one step late (probed by setting inputs, stepping once, reading)")
    return {"probe": "set inputs, read" if measured else "set inputs, doStep, read",
            "feedthrough_measured": bool(measured), "feedthrough_declared": dict(probe.declared),
            "same_step": bool(measured and declared), "note": note}


def _bisect(pred: Callable[[float], bool], lo: float, hi: float, tol: float) -> float:
    """The switch point of ``pred`` between ``lo`` (pred False) and ``hi`` (pred True), to ``tol``."""
    while abs(hi - lo) > tol:
        mid = 0.5 * (lo + hi)
        if pred(mid):
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def _fit_boundary(e_abs: np.ndarray, v: np.ndarray, rate_tol: float) -> dict:
    """Fit ``v = min(s |e|, L)`` (a line through the origin capped by a plateau) to boundary points.

    Returns the best split: ``slope``, ``plateau`` (None if none), ``max_residual``.
    """
    order = np.argsort(e_abs)
    e_abs, v = e_abs[order], v[order]
    n = e_abs.size
    best: Optional[dict] = None
    for m in range(n, 1, -1):  # first m points on the line, the rest on the plateau
        el, vl = e_abs[:m], v[:m]
        s = float(np.dot(el, vl) / np.dot(el, el))
        model = s * e_abs
        plateau = None
        if m < n:
            if n - m < 2:
                continue
            plateau = float(np.mean(v[m:]))
            if not plateau < s * e_abs[m]:
                continue
            model = np.minimum(s * e_abs, plateau) if s > 0 else np.maximum(s * e_abs, plateau)
        res = float(np.max(np.abs(model - v)))
        if best is None or res < best["max_residual"] - 0.5 * rate_tol:
            best = {"slope": s, "plateau": plateau, "max_residual": res, "line_points": int(m)}
    return best or {"slope": math.nan, "plateau": None, "max_residual": math.inf, "line_points": 0}


def identify_axis(probe: ControllerProbe, axis: int, options: ProbeOptions = ProbeOptions()) -> dict:
    """Identify one axis' law from probes (module docstring, steps 1-5).

    Returns
    -------
    dict
        ``kind`` ("relay", "continuous" or "other"), ``dead_band_rad`` (and per side),
        ``switching_slope_per_s``, ``rate_limit_rad_s`` (None where none), ``amplitude``
        (the relay's command magnitude or the saturation), the gains of a continuous law,
        ``switching_curve`` (sampled boundary: angle rad, rate rad/s), ``internal_state``,
        ``probes`` (commands evaluated), ``fmi_calls`` and ``notes``.
    """
    o = options
    cmd = lambda e, w: probe.command(axis, e, w)  # noqa: E731
    calls0, evals0 = probe.session.calls, probe.evaluations
    out: dict = {"notes": []}
    # 1. dead band on each side, along w = 0
    sides = {}
    for sign in (1.0, -1.0):
        if abs(cmd(sign * o.angle_max, 0.0)) <= _ZERO:
            sides[sign] = None
            continue
        if abs(cmd(sign * o.angle_tol, 0.0)) > _ZERO:
            sides[sign] = 0.0
            continue
        sides[sign] = _bisect(lambda a: abs(cmd(sign * a, 0.0)) > _ZERO, 0.0, o.angle_max, o.angle_tol)
    if sides[1.0] is None or sides[-1.0] is None:
        out["notes"].append("no command along w = 0 on one side up to the largest probed error")
    db_vals = [v for v in sides.values() if v is not None]
    db = float(np.mean(db_vals)) if db_vals else 0.0
    if db <= o.angle_tol:
        db = 0.0
    out["dead_band_rad"] = db
    out["dead_band_sides_rad"] = [sides[1.0], sides[-1.0]]
    # 2. kind: values the command takes along w = 0 and on a coarse grid outside the band
    e_s = np.geomspace(max(db, o.angle_tol) * 1.05 + o.angle_tol, o.angle_max, 9)
    values = [cmd(s * e, w) for e in e_s for s in (1.0, -1.0) for w in (0.0, 0.3 * o.rate_max, -0.3 * o.rate_max)]
    levels = sorted({round(abs(v), 9) for v in values if abs(v) > _ZERO})
    amplitude = max(levels) if levels else 0.0
    out["amplitude"] = amplitude
    relay = len(levels) == 1
    # 3. boundary: the rate where the command changes sign on vertical lines outside the band
    start = max(db, o.angle_tol) + max(0.25 * db, 4 * o.angle_tol)
    e_lines = np.unique(np.concatenate([np.geomspace(start, o.angle_max, o.boundary_points - 4),
                                        np.linspace(0.55 * o.angle_max, o.angle_max, 5)]))
    curve = []
    for sign in (1.0, -1.0):
        for e in sign * e_lines:
            lo_v, hi_v = cmd(e, -o.rate_max), cmd(e, o.rate_max)
            if not (lo_v * hi_v < 0.0):
                continue
            w_star = _bisect(lambda w: np.sign(cmd(e, w)) == np.sign(hi_v), -o.rate_max, o.rate_max, o.rate_tol)
            curve.append((float(e), float(w_star)))
    out["switching_curve"] = [[e, w] for e, w in sorted(curve)]
    out["switching_curve_units"] = "angle error rad, rate rad/s"
    # 4. fit or gains
    kind = "relay" if relay else "continuous"
    if relay:
        if len(curve) < 3:
            kind = "other"
            out["notes"].append("fewer than three sign changes located: no switching line")
        else:
            c = np.array(curve)
            fit = _fit_boundary(np.abs(c[:, 0]), -np.sign(c[:, 0]) * c[:, 1], o.rate_tol)
            tol = 3.0 * o.rate_tol + 0.002 * float(np.max(np.abs(c[:, 1])))
            out["fit"] = {"max_residual_rad_s": fit["max_residual"], "tolerance_rad_s": tol,
                          "points_on_line": fit["line_points"], "points": len(curve)}
            if fit["max_residual"] > tol:
                kind = "other"
                out["notes"].append("the switching boundary is not a line with a rate-limit plateau "
                                    f"(residual {math.degrees(fit['max_residual']):.3g} deg/s): a curved switching curve")
            else:
                out["switching_slope_per_s"] = -fit["slope"]
                out["rate_limit_rad_s"] = fit["plateau"]
                if fit["plateau"] is None:
                    out["notes"].append(f"no rate limit below {math.degrees(min(o.rate_max, fit['slope'] * o.angle_max)):.3g} "
                                        "deg/s (the switching line's rate at the largest probed error)")
            hi_cmd = cmd(2.0 * start, o.rate_max)
            out["command_above_line"] = float(hi_cmd)
            if kind == "relay":
                out["gains"] = {"tau_s": 1.0 / fit["slope"] if fit["slope"] else None, "amplitude": amplitude,
                                "law": "u = -U sgn(e + tau w) outside the dead band; only tau and U are "
                                       "identifiable (not k_p and k_d apart)"}
    else:
        d_e, d_w = 4 * o.angle_tol, 4 * o.rate_tol
        k_e = -(cmd(d_e, 0.0) - cmd(-d_e, 0.0)) / (2 * d_e)
        k_w = -(cmd(0.0, d_w) - cmd(0.0, -d_w)) / (2 * d_w)
        k_e2 = -(cmd(2 * d_e, 0.0) - cmd(-2 * d_e, 0.0)) / (4 * d_e)
        k_w2 = -(cmd(0.0, 2 * d_w) - cmd(0.0, -2 * d_w)) / (4 * d_w)
        out["gains"] = {"k_angle_per_rad": k_e, "k_rate_per_rad_s": k_w,
                        "law": "u = -(k_angle e + k_rate w) near the origin"}
        lin = max(abs(k_e2 - k_e) / max(abs(k_e), 1e-300), abs(k_w2 - k_w) / max(abs(k_w), 1e-300))
        out["gains"]["nonlinearity_near_origin"] = lin
        out["saturation"] = amplitude
        out["switching_slope_per_s"] = (-k_e / k_w) if k_w != 0.0 else None
        out["rate_limit_rad_s"] = None
        if lin > 0.01 or db > 0.0:
            kind = "other"
            out["notes"].append("the command is not linear near the origin (gains at two step sizes differ by "
                                f"{100 * lin:.2g} %, dead band {math.degrees(db):.3g} deg)")
    # 5. memory: the same point after a history at the opposite corner
    stateful = False
    checks = [(1.5 * start, 0.0), (-1.5 * start, 0.0)]
    checks += [(e, w + s * 3 * o.rate_tol) for e, w in curve[:: max(1, len(curve) // 2)] for s in (1.0, -1.0)]
    for e, w in checks:
        fresh = cmd(e, w)
        for e0, w0 in ((-np.sign(e or 1.0) * 0.5 * o.angle_max, -np.sign(w or 1.0) * 0.5 * o.rate_max),
                       (np.sign(e or 1.0) * 0.5 * o.angle_max, np.sign(w or 1.0) * 0.5 * o.rate_max)):
            if abs(probe.after_history(axis, e, w, e0, w0) - fresh) > 1e-9 * max(1.0, abs(fresh)):
                stateful = True
    out["internal_state"] = stateful
    if stateful:
        kind = "other"
        out["notes"].append("the command at a point depends on the inputs before it: internal state (or time)")
    out["kind"] = kind
    if kind != "relay":
        out.setdefault("switching_slope_per_s", None)
        out.setdefault("rate_limit_rad_s", None)
        if kind == "other":
            out["switching_slope_per_s"] = None
            out["rate_limit_rad_s"] = None
    out["probes"] = probe.evaluations - evals0
    out["fmi_calls"] = probe.session.calls - calls0
    return out


def command_map(probe: ControllerProbe, axis: int, limits: tuple[float, float, float, float], n: int) -> dict:
    """The command on an ``n x n`` grid of ``(e, w)`` (rad, rad/s) within ``limits``."""
    e = np.linspace(limits[0], limits[1], n)
    w = np.linspace(limits[2], limits[3], n)
    u = np.array([[probe.command(axis, ei, wj) for ei in e] for wj in w])
    return {"angle_rad": e, "rate_rad_s": w, "command": u}


def measure_describing_function(probe: ControllerProbe, axis: int, amplitudes, omegas, *,
                                periods: int = 2) -> dict:
    """Describing function ``N(A, w)`` of the probed law, from sinusoidal drives through FMI.

    The angle input is ``A sin(w t_k)`` and the rate input ``A w cos(w t_k)`` (a consistent
    motion), from the saved state, for ``periods`` periods; ``N = (a + j b) / A`` from the
    least-squares fit ``-u_k = a sin + b cos + c`` over the last period.

    Returns
    -------
    dict
        ``amplitudes_rad``, ``omegas_rad_s``, ``N`` as ``[re, im]`` per (omega, amplitude).
    """
    s = probe.session
    h = probe.h
    names = [ANGLES[axis], f"w_{AXES[axis]}"]
    out_name = [f"u_{AXES[axis]}"]
    table = []
    for om in omegas:
        n_per = max(8, int(round(2.0 * math.pi / om / h)))
        row = []
        for A in amplitudes:
            s.restore()
            t = s.start_time + h * np.arange(periods * n_per)
            u = np.empty(t.size)
            for k, tk in enumerate(t):
                s.set(dict(zip(names, (A * math.sin(om * tk), A * om * math.cos(om * tk)))))
                if probe.stepped:
                    s.step(tk, h)
                    u[k] = s.get(out_name)[0]
                else:
                    u[k] = s.get(out_name)[0]
                    s.step(tk, h)
            sel = slice(t.size - n_per, t.size)
            X = np.column_stack([np.sin(om * t[sel]), np.cos(om * t[sel]), np.ones(n_per)])
            a, b, _ = np.linalg.lstsq(X, -u[sel], rcond=None)[0]
            row.append([float(a / A), float(b / A)])
        table.append(row)
    return {"amplitudes_rad": list(map(float, amplitudes)), "omegas_rad_s": list(map(float, omegas)),
            "N": table, "convention": "-u = Re{N A e^{j w t}} for e = A sin(w t); N per rad of angle error"}


def identify_controller(path: Path, parameters: Mapping[str, Any], step: float, *, component: str = "controller",
                        options: ProbeOptions = ProbeOptions(), df_omegas=(0.1, 0.3, 1.0),
                        aliases: Optional[Mapping[str, str]] = None) -> tuple[dict, "ControllerProbe"]:
    """Probe a controller FMU and identify its law on every axis.

    Parameters
    ----------
    path : Path
        The controller FMU of the run.
    parameters : mapping
        Its parameters as the run set them (name -> value).
    step : float
        The run's communication step (s).
    component : str
        Its name in the system (messages).
    options : ProbeOptions
    df_omegas : sequence of float
        Frequencies (rad/s) of the describing-function drives, for laws of kind "other".

    Returns
    -------
    (dict, ControllerProbe)
        The ``controller`` section of ``analysis.json`` and the open probe (for the maps;
        close its session when done).

    Raises
    ------
    ProbeError
        The FMU cannot be loaded, lacks the interface, or does not respond.
    """
    session = FmuSession(path, component, parameters, aliases=aliases)
    try:
        probe = ControllerProbe(session, step)
        identified = {}
        for i, x in enumerate(AXES):
            entry = identify_axis(probe, i, options)
            if entry["kind"] == "other":
                lo = max(entry["dead_band_rad"], options.angle_tol) * 1.2
                amps = np.geomspace(lo, 0.5 * options.angle_max, 8)
                entry["describing_function"] = measure_describing_function(probe, i, amps, df_omegas)
            identified[x] = entry
    except Exception:
        session.close()
        raise
    section = {
        "source": "probed FMU",
        "fmu": str(Path(path).resolve()),
        "model_name": session.model_name,
        "parameters_set": dict(parameters),
        "parameters_skipped": session.skipped_parameters,
        "restore": session.restore_method,
        "timing": probe.timing,
        "resolution": {"angle_deg": math.degrees(options.angle_tol), "rate_deg_s": math.degrees(options.rate_tol),
                       "angle_max_deg": math.degrees(options.angle_max), "rate_max_deg_s": math.degrees(options.rate_max)},
        "identified": identified,
    }
    return section, probe
