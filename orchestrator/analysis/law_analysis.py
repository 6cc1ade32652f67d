"""Analysis of each control law from its own parameters (issue #20 point 4; no FMI here).

The controller FMU's ``law`` parameter and that law's parameters (read from the FMU and the
run by :mod:`.law_report`) give, per axis:

- :func:`switching_curves`: the law's boundaries in the phase plane (angle error ``e``
  against rate ``w``), from its parameters:

  ==============  ===========================================================================
  ``bang_bang``   switching line ``w = -(k_p/k_d) e`` outside the dead band, the rate-limit
                  lines ``|w| = w_lim``, the dead band ``|e| = k_db``
  ``pwm_pd``      the PD lines where the duty cycle saturates, ``k_u (k_p e + k_d w) = +-1``,
                  the on/off lines of the minimum on-time, ``k_u |k_p e + k_d w| = t_on_min/h``,
                  the zero line and the dead band
  ``pwpf``        the modulator's static on/off lines: no pulse for ``K_m |r| <= U_on``, always
                  on for ``K_m (|r| - 1) >= U_off``, with ``r = -k_u (k_p e + k_d w)``; the
                  zero line and the dead band
  ``time_optimal`` ``e = -w|w|/(2 alpha)``, the sampled braking boundary of the anti-chatter
                  rule (:func:`early_braking_error`), the dead band and the rate dead band
                  ``|w| = w_db`` inside it
  ==============  ===========================================================================

- :func:`pwm_equivalent_loop` and :func:`saturation_verdict`: the PWM-PD law is linear inside
  its saturation (gain ``k_u (k_p, k_d)`` on the duty cycle); the saturation's and the dead
  zone's describing functions are real and in ``[0, 1]``, so a limit cycle needs the loop's
  Nyquist curve to cross the negative real axis left of ``-1``;
- :func:`relay_df`: the closed-form describing function of a relay with dead zone and
  hysteresis;
- :func:`pwpf_wall_map` and :func:`predict_pwpf_cycle`: the PWPF loop's dead-band cycle,
  predicted from the modulator's parameters and the plant (docs/analysis.md derives it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from fmus.controller.laws import BangBangLaw, ControlLaw, PwmPdLaw, PwpfLaw, TimeOptimalLaw
from fmus.controller.pwpf import PwpfParameters, pwpf_input, pwpf_step, static_duty_cycle

__all__ = ["Curve", "switching_curves", "early_braking_error", "relay_df", "saturation_df",
           "pwm_equivalent_loop", "saturation_verdict", "pwpf_static_characteristic", "pwpf_wall_map",
           "predict_pwpf_cycle", "double_integrator_step"]


@dataclass(frozen=True)
class Curve:
    """One boundary of a law in the phase plane.

    Attributes
    ----------
    label : str
        What it is (legend).
    e : ndarray
        Angle errors (rad).
    w : ndarray
        Rates (rad/s); NaN breaks the line.
    kind : str
        ``"switch"`` (the command changes sign), ``"saturation"``, ``"on_off"`` (a pulse
        starts or stops) or ``"dead_band"``.
    """

    label: str
    e: np.ndarray
    w: np.ndarray
    kind: str

    def as_dict(self) -> dict:
        """JSON-ready (NaN as None)."""
        return {"label": self.label, "kind": self.kind,
                "e_rad": [None if math.isnan(v) else float(v) for v in self.e],
                "w_rad_s": [None if math.isnan(v) else float(v) for v in self.w]}


def _both_signs(e: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The curve and its point reflection ``(-e, -w)``, separated by a NaN."""
    return np.concatenate([e, [np.nan], -e]), np.concatenate([w, [np.nan], -w])


def _pd_line(level: float, k_p: float, k_d: float, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of ``k_p e + k_d w = level`` (a vertical line when ``k_d = 0``)."""
    if k_d == 0.0:
        x = level / k_p
        return np.array([x, x]), np.array([-1e3, 1e3])
    return e, (level - k_p * e) / k_d


def _dead_band(k_db: float, w_max: float, label: str = "dead band |e| = k_db") -> Curve:
    e = np.array([k_db, k_db, np.nan, -k_db, -k_db])
    w = np.array([-w_max, w_max, np.nan, -w_max, w_max])
    return Curve(label, e, w, "dead_band")


def early_braking_error(rate: float, alpha: float, alpha_true: float, h: float) -> float:
    """``|e|`` at which the time-optimal law starts braking for an approach at ``|rate|``.

    Rule 2 of :mod:`fmus.controller.time_optimal`: approaching (``w e < 0``), the law brakes
    when one more accelerating step would put the state beyond the curve of the planned
    acceleration ``alpha``, i.e. when ``e_1 <= w_1^2 / (2 alpha)`` with
    ``e_1 = |e| - |w| h - alpha_true h^2 / 2`` and ``|w_1| = |w| + alpha_true h``::

        |e| <= (|w| + alpha_true h)^2 / (2 alpha) + |w| h + alpha_true h^2 / 2

    Parameters
    ----------
    rate : float
        rad/s (its sign is ignored).
    alpha, alpha_true : float
        Planned and true angular acceleration (rad/s^2).
    h : float
        Sample time (s).

    Returns
    -------
    float
        rad (> 0).
    """
    v = abs(rate)
    return (v + alpha_true * h) ** 2 / (2.0 * alpha) + v * h + 0.5 * alpha_true * h * h


def switching_curves(law: ControlLaw, axis: int, e_max: float, w_max: float) -> list[Curve]:
    """The law's boundaries on ``-e_max <= e <= e_max`` (module table), for one axis.

    Parameters
    ----------
    law : ControlLaw
        As built by :func:`fmus.controller.laws.make_law` from the analysed FMU's parameters.
    axis : int
        0, 1, 2 (only the time-optimal law's ``alpha`` depends on it).
    e_max : float
        rad.
    w_max : float
        rad/s (the height of vertical lines).

    Returns
    -------
    list of Curve

    Raises
    ------
    TypeError
        For a law this module does not know.
    """
    e = np.linspace(0.0, e_max, 400)
    if isinstance(law, BangBangLaw):
        g = law.gains
        out = []
        if g.k_d > 0.0:
            ee = e[e > g.k_db]
            w = np.clip(-(g.k_p / g.k_d) * ee, -g.w_lim, g.w_lim)
            out.append(Curve("switching line k_p e + k_d w = 0 (|w| <= w_lim)", *_both_signs(ee, w), "switch"))
        ee = np.concatenate([e, [np.nan], -e])
        out.append(Curve("rate limit |w| = w_lim: u = -sgn(w) beyond", *(np.concatenate([ee, [np.nan], ee]),
                         np.concatenate([np.full(e.size, g.w_lim), [np.nan], np.full(e.size, g.w_lim), [np.nan],
                                         np.full(e.size, -g.w_lim), [np.nan], np.full(e.size, -g.w_lim)])),
                         "switch"))
        out.append(_dead_band(g.k_db, w_max))
        return out
    if isinstance(law, (PwmPdLaw, PwpfLaw)):
        p = law.gains if isinstance(law, PwmPdLaw) else law.params
        full = np.concatenate([-e[::-1], e[1:]])
        out = [Curve("zero line k_p e + k_d w = 0", *_pd_line(0.0, p.k_p, p.k_d, full), "switch")]
        if isinstance(law, PwmPdLaw):
            levels = [(1.0 / p.k_u, "saturation |k_u (k_p e + k_d w)| = 1", "saturation"),
                      (p.duty_min / p.k_u, "minimum on-time |k_u (k_p e + k_d w)| = t_on_min / h", "on_off")]
        else:
            levels = [((1.0 + p.U_off / p.K_m) / p.k_u, "always on: K_m (|r| - 1) = U_off", "saturation"),
                      (p.U_on / (p.K_m * p.k_u), "pulses start: K_m |r| = U_on", "on_off")]
        for level, label, kind in levels:
            e1, w1 = _pd_line(level, p.k_p, p.k_d, full)
            e2, w2 = _pd_line(-level, p.k_p, p.k_d, full)
            out.append(Curve(label, np.concatenate([e1, [np.nan], e2]), np.concatenate([w1, [np.nan], w2]), kind))
        out.append(_dead_band(p.k_db, w_max))
        return out
    if isinstance(law, TimeOptimalLaw):
        p = law.params
        alpha, alpha_true = p.alpha[axis], p.alpha_true[axis]
        w = np.linspace(0.0, w_max, 400)
        out = [Curve("e = -w|w| / (2 alpha)", *_both_signs(w * w / (2.0 * alpha), -w), "switch"),
               Curve("braking starts (one step early, rule 2)",
                     *_both_signs(np.array([early_braking_error(v, alpha, alpha_true, p.sample_time) for v in w]), -w),
                     "on_off"),
               _dead_band(p.k_db, w_max)]
        ee = np.array([-p.k_db, p.k_db, np.nan, -p.k_db, p.k_db])
        out.append(Curve("rate dead band |w| = w_db inside the band", ee,
                         np.array([p.w_db, p.w_db, np.nan, -p.w_db, -p.w_db]), "on_off"))
        return out
    raise TypeError(f"no switching curves for law {getattr(law, 'name', law)!r}")


# --- describing functions, closed forms ---------------------------------------------------------

def relay_df(A: float, U: float = 1.0, delta_on: float = 0.0, delta_off: Optional[float] = None) -> complex:
    """Describing function of a relay with dead zone and hysteresis (closed form).

    The relay outputs ``U sgn(x)`` once ``|x|`` rises to ``delta_on`` and returns to 0 when
    ``|x|`` falls to ``delta_off <= delta_on`` (``delta_off = delta_on``: dead zone only; both
    0: ideal relay; ``delta_off = -delta_on``: pure hysteresis, switching at ``+-delta_on``)::

        N(A) = (2U / (pi A)) [sqrt(1 - (delta_off/A)^2) + sqrt(1 - (delta_on/A)^2)]
               - j (2U / (pi A^2)) (delta_on - delta_off)              A >= delta_on

    and 0 for ``A < delta_on``.

    Parameters
    ----------
    A : float
        Amplitude of the sinusoidal input (> 0).
    U : float
        Output level.
    delta_on, delta_off : float
        Thresholds, ``-delta_on <= delta_off <= delta_on``.

    Returns
    -------
    complex
    """
    if delta_off is None:
        delta_off = delta_on
    if not -delta_on <= delta_off <= delta_on:
        raise ValueError(f"need -delta_on <= delta_off <= delta_on, got {delta_on!r}, {delta_off!r}")
    if A < abs(delta_on) or A <= 0.0:
        return 0j
    re = 2.0 * U / (math.pi * A) * (math.sqrt(1.0 - (delta_off / A) ** 2) + math.sqrt(1.0 - (delta_on / A) ** 2))
    im = -2.0 * U / (math.pi * A * A) * (delta_on - delta_off)
    return complex(re, im)


def saturation_df(A: float, limit: float) -> float:
    """Describing function of a unit-slope saturation at ``+-limit`` (closed form, in (0, 1]).

    ``N = 1`` for ``A <= limit``, else ``(2/pi) (asin(1/a) + sqrt(1 - 1/a^2) / a)``, ``a = A/limit``.
    """
    a = A / limit
    if a <= 1.0:
        return 1.0
    return 2.0 / math.pi * (math.asin(1.0 / a) + math.sqrt(1.0 - 1.0 / (a * a)) / a)


def double_integrator_step(e: float, w: float, d: float, alpha: float, h: float) -> tuple[float, float]:
    """Exact step of ``e'' = alpha u`` with the valve open for ``|d| h`` from the start of the step."""
    t_on = abs(d) * h
    s = 0.0 if d == 0.0 else math.copysign(1.0, d)
    return e + w * h + s * alpha * t_on * (h - 0.5 * t_on), w + s * alpha * t_on


def pwm_equivalent_loop(law: PwmPdLaw, alpha: float, h: float, delay_steps: int = 0):
    """The PWM-PD loop inside its saturation: a linear sampled loop (python-control).

    Duty cycle ``d = -k_u (k_p e + k_d w)``; the valve is open for ``|d| h`` from the start of
    the step, so about ``d = 0`` the step of ``e'' = alpha d`` is
    ``e+ = e + h w + alpha h^2 d``, ``w+ = w + alpha h d`` (twice the zero-order hold's angle
    gain). ``delay_steps`` whole steps of delay from command to plant (the run's timing).

    Returns
    -------
    control.StateSpace
        ``L(z)``, unit negative feedback closes the loop.
    """
    import control as ct

    g = law.gains
    P = ct.ss([[1.0, h], [0.0, 1.0]], [[alpha * h * h], [alpha * h]], np.eye(2), np.zeros((2, 1)), h)
    K = ct.ss([], [], [], [[g.k_u * g.k_p, g.k_u * g.k_d]], h)
    L = ct.series(P, K)
    for _ in range(int(delay_steps)):
        L = ct.series(ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], h), L)
    return L


def saturation_verdict(L, n: int = 4000) -> dict:
    """Limit cycle predicted by the saturation's and dead zone's describing functions, or none.

    Both describing functions are real and in ``[0, 1]``: ``-1/N(A)`` covers ``(-inf, -1]``.
    A cycle needs ``L(e^{j w h})`` on that ray: the crossings of the negative real axis
    (including the Nyquist frequency) left of ``-1``.

    Returns
    -------
    dict
        ``real_axis_crossings`` (``[w rad/s, Re L]``), ``predicted`` (bool), ``verdict``.
    """
    h = L.dt
    omega = np.linspace(1e-4, math.pi / h, n)
    resp = np.asarray(L(np.exp(1j * omega * h))).reshape(-1)
    im = resp.imag
    crossings = []
    for k in np.flatnonzero(np.sign(im[:-1]) != np.sign(im[1:])):
        f = im[k] / (im[k] - im[k + 1])
        re = resp[k].real + f * (resp[k + 1].real - resp[k].real)
        if re < 0.0:
            crossings.append([float(omega[k] + f * (omega[k + 1] - omega[k])), float(re)])
    if abs(im[-1]) <= 1e-9 * abs(resp[-1]) and resp[-1].real < 0.0:
        crossings.append([float(omega[-1]), float(resp[-1].real)])
    left = [c for c in crossings if c[1] <= -1.0]
    if left:
        verdict = (f"limit cycle predicted at {left[0][0]:.4g} rad/s: the loop crosses the negative real axis at "
                   f"{left[0][1]:.4g}, on -1/N(A) of the saturation")
    else:
        verdict = ("no limit cycle predicted: the saturation's and dead zone's describing functions lie in [0, 1] "
                   "and the linear loop crosses the negative real axis only right of -1 "
                   f"({', '.join(f'{c[1]:.3g}' for c in crossings) or 'never'}); the dead band's zero gain leaves "
                   "the drift between its walls (-1/N -> -inf as the loop does at w -> 0), measured below")
    return {"real_axis_crossings": crossings, "predicted": bool(left), "verdict": verdict}


# --- the PWPF loop's dead-band cycle ----------------------------------------------------------

def pwpf_static_characteristic(p: PwpfParameters, n: int = 201) -> dict:
    """Duty cycle against a constant modulator input ``r`` in ``[0, 1.5]`` (closed form)."""
    r = np.linspace(0.0, 1.5, n)
    return {"r": r.tolist(), "duty": [static_duty_cycle(float(v), p.K_m, p.tau, p.U_on, p.U_off) for v in r],
            "dead_zone_r": p.U_on / p.K_m, "saturation_r": 1.0 + p.U_off / p.K_m}


def pwpf_wall_map(p: PwpfParameters, alpha: float, w_in: float, phase: float, max_steps: int = 4000) -> dict:
    """One encounter with the wall ``e = +k_db`` of the PWPF loop, exactly sampled.

    The body leaves the band at speed ``w_in > 0``, the first sample outside at
    ``e = k_db + phase w_in h`` (``0 < phase <= 1``), the modulator at rest (its filter
    decayed while the body crossed the band: a crossing lasts ``2 k_db / w`` >> ``tau``).
    Modulator (:func:`fmus.controller.pwpf.pwpf_step`) and rigid axis
    (:func:`double_integrator_step`) are stepped until the first sample back inside.

    Returns
    -------
    dict
        ``w_out`` (rad/s, inward speed at that sample), ``e_back`` (rad, its angle),
        ``t_out`` (s, from the first sample outside to it), ``e_max`` (rad), ``pulses``;
        ``w_out`` is NaN if the body has not come back within ``max_steps``.
    """
    h = p.sample_time
    e, w, s = p.k_db + phase * w_in * h, w_in, (0.0, 0.0)
    e_max, pulses, prev = e, 0, 0.0
    for k in range(1, max_steps + 1):
        d, s = pwpf_step(pwpf_input(e, w, p), s, h, p)
        pulses += int(d != 0.0 and prev == 0.0)
        prev = d
        e, w = double_integrator_step(e, w, d, alpha, h)
        e_max = max(e_max, e)
        if not abs(e) > p.k_db:
            return {"w_out": -w, "e_back": e, "t_out": k * h, "e_max": e_max, "pulses": pulses}
    return {"w_out": math.nan, "e_back": math.nan, "t_out": math.nan, "e_max": e_max, "pulses": pulses}


def _mean_map(p: PwpfParameters, alpha: float, w_in: float, phases: Sequence[float]) -> dict:
    runs = [pwpf_wall_map(p, alpha, w_in, ph) for ph in phases]
    return {"w_out": float(np.mean([r["w_out"] for r in runs])),
            "t_out": float(np.mean([r["t_out"] for r in runs])),
            "e_max": float(np.max([r["e_max"] for r in runs])),
            "pulses": sorted({r["pulses"] for r in runs})}


def _bisect(fun, a: float, b: float, fa: float, n: int = 40) -> float:
    """A sign change of ``fun`` in ``[a, b]`` (``fa = fun(a)``), to ``(b - a) / 2^n``."""
    for _ in range(n):
        m = 0.5 * (a + b)
        fm = fun(m)
        if np.sign(fm) == np.sign(fa):
            a, fa = m, fm
        else:
            b = m
    return 0.5 * (a + b)


#: |F'| within this of 1: a neutral cycle (orbits beside it neither approach nor leave it)
NEUTRAL_BAND = 0.05


def _stability(slope: float) -> str:
    """``"stable"`` (``|F'| < 1 - NEUTRAL_BAND``), ``"neutral"`` or ``"unstable"``."""
    a = abs(slope)
    return "stable" if a < 1.0 - NEUTRAL_BAND else ("neutral" if a <= 1.0 + NEUTRAL_BAND else "unstable")


def _period_two_cycles(p: PwpfParameters, alpha: float, speeds: np.ndarray, F: np.ndarray,
                       phases: Sequence[float]) -> list[dict]:
    """Asymmetric cycles: ``F(F(w1)) = w1`` with ``F(w1) = w2 != w1`` (each found once, ``w1 < w2``)."""

    def G(v: float) -> float:
        w2 = _mean_map(p, alpha, v, phases)["w_out"]
        return _mean_map(p, alpha, w2, phases)["w_out"] if math.isfinite(w2) and w2 > 0.0 else math.nan

    g = np.array([G(float(v)) for v in speeds]) - speeds
    out = []
    for k in np.flatnonzero(np.isfinite(g[:-1]) & np.isfinite(g[1:]) & (np.sign(g[:-1]) != np.sign(g[1:]))):
        w1 = _bisect(lambda v: G(v) - v, float(speeds[k]), float(speeds[k + 1]), g[k])
        m1 = _mean_map(p, alpha, w1, phases)
        w2 = m1["w_out"]
        m2 = _mean_map(p, alpha, w2, phases)
        if abs(m2["w_out"] - w1) > 0.02 * w1 or abs(w2 - w1) <= 0.02 * w1 or not w1 < w2:
            continue  # a jump of F(F), a symmetric cycle, or the same orbit seen from w2
        dw = 1e-3 * w1
        slope = (G(w1 + dw) - G(w1 - dw)) / (2.0 * dw)
        out.append({"speed_rad_s": w1, "speeds_rad_s": [w1, w2],
                    "period_s": m1["t_out"] + m2["t_out"] + 2.0 * p.k_db / w1 + 2.0 * p.k_db / w2,
                    "amplitude_rad": max(m1["e_max"], m2["e_max"]),
                    "pulses_per_wall": sorted(set(m1["pulses"]) | set(m2["pulses"])),
                    "time_outside_per_wall_s": 0.5 * (m1["t_out"] + m2["t_out"]), "slope": float(slope),
                    "stable": _stability(slope), "kind": "asymmetric (period 2 of the wall map)"})
    return out


def predict_pwpf_cycle(p: PwpfParameters, alpha: float, *, w_range: Optional[tuple[float, float]] = None,
                       n_speeds: int = 200, n_phases: int = 8) -> dict:
    """Symmetric dead-band cycles of the PWPF loop: fixed points of the wall map (docs/analysis.md).

    The crossing of the band at constant speed ``w`` lasts ``2 k_db / w``; each wall maps the
    entry speed to the exit speed ``F(w)`` (:func:`pwpf_wall_map`, averaged over the sample
    phase at the wall). A symmetric cycle has ``F(w*) = w*``; it is an attractor when
    ``|F'(w*)| < 1``; its period is ``2 (2 k_db / w* + t_out)`` and its amplitude the largest
    ``|e|`` at the wall. An asymmetric cycle is a fixed point of ``F o F`` with
    ``F(w1) = w2 != w1``.

    Parameters
    ----------
    p : PwpfParameters
    alpha : float
        ``T_q / J`` of the axis (rad/s^2), from the plant.
    w_range : (float, float), optional
        Entry speeds scanned (rad/s); default ``(0.05, 6)`` times ``alpha h`` (one full step's
        rate change).
    n_speeds, n_phases : int
        Grid of entry speeds; sample phases averaged.

    Returns
    -------
    dict
        ``cycles``: one entry per fixed point found (``speed_rad_s``, ``period_s``,
        ``amplitude_rad``, ``pulses_per_wall``, ``slope`` = ``F'(w*)`` (``(F o F)'`` for an
        asymmetric cycle), ``stable``: ``"stable"``, ``"neutral"`` (``|slope|`` within
        :data:`NEUTRAL_BAND` of 1: orbits beside it oscillate about it) or ``"unstable"``,
        ``kind``), and the scanned map.
    """
    h = p.sample_time
    lo, hi = w_range or (0.05 * alpha * h, 6.0 * alpha * h)
    phases = [(j + 0.5) / n_phases for j in range(n_phases)]
    speeds = np.geomspace(lo, hi, n_speeds)
    F = np.array([_mean_map(p, alpha, float(v), phases)["w_out"] for v in speeds])
    g = F - speeds
    cycles = []
    for k in np.flatnonzero(np.isfinite(g[:-1]) & np.isfinite(g[1:]) & (np.sign(g[:-1]) != np.sign(g[1:]))):
        # a sign change of F(w) - w may be a jump of F (one pulse more), checked below
        w_star = _bisect(lambda v: _mean_map(p, alpha, v, phases)["w_out"] - v, float(speeds[k]),
                         float(speeds[k + 1]), g[k])
        fixed = _mean_map(p, alpha, w_star, phases)
        dw = 1e-3 * w_star
        up, down = (_mean_map(p, alpha, w_star + sg * dw, phases)["w_out"] for sg in (1.0, -1.0))
        slope = (up - down) / (2.0 * dw)
        if abs(fixed["w_out"] - w_star) > 0.02 * w_star:
            continue  # a discontinuity of F, not a fixed point
        cycles.append({"speed_rad_s": w_star, "period_s": 2.0 * (2.0 * p.k_db / w_star + fixed["t_out"]),
                       "amplitude_rad": fixed["e_max"], "pulses_per_wall": fixed["pulses"],
                       "time_outside_per_wall_s": fixed["t_out"], "slope": float(slope),
                       "stable": _stability(slope), "kind": "symmetric"})
    cycles += _period_two_cycles(p, alpha, speeds, F, phases)
    return {"cycles": cycles, "map": {"w_in_rad_s": speeds.tolist(), "w_out_rad_s": F.tolist()},
            "assumptions": "rigid axis e'' = alpha u, no disturbance or noise; the modulator at rest when the body "
                           "leaves the band; symmetric cycle; sample phase at the wall averaged over "
                           f"{n_phases} values"}
