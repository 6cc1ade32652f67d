"""One run of a campaign, as a worker executes it.

A :class:`Job` is what every run of a campaign shares: the system as a :class:`Blueprint`
(components by the sha256 of their FMU, parameters, connections; no path of the client),
the simulation options, what to record and how to score it. A worker rebuilds the
:class:`~orchestrator.master.System` from the blueprint with the paths of its own cached
FMUs once (:func:`system_for`), then :func:`execute_run` runs one :class:`RunSpec` on a
copy, with the worker thread's :class:`FmuPool`, and returns the run's row (never raises
for a failed run: the row says ``failed`` and why).
"""

from __future__ import annotations

import atexit
import copy
import math
import os
import socket
import threading
import time
from dataclasses import dataclass
from typing import Mapping, Optional

import numpy as np

from ..experiment import parameter_value
from ..master import InstancePool, SimulationOptions, System, simulate
from .design import RunSpec

__all__ = ["Blueprint", "Job", "FmuPool", "execute_run", "run_spec", "system_for", "METRIC_COLUMNS",
           "RECORDED"]


# -- the system without paths ----------------------------------------------------------------------

@dataclass(frozen=True)
class Blueprint:
    """A system of FMUs, each named by the sha256 of its archive instead of a path.

    Attributes
    ----------
    components : tuple
        ``(name, sha256, parameters, nonfinite_ok, isolate)`` per component, in the system's order;
        ``parameters`` as a tuple of ``(variable, value)``.
    connections : tuple
        ``(start, end, convert, feedback)`` per connection, in order.
    """

    components: tuple
    connections: tuple

    @classmethod
    def of(cls, system: System, hashes: Mapping[str, str]) -> "Blueprint":
        """The blueprint of ``system``; ``hashes``: ``str(path) -> sha256`` of every FMU file.

        Raises
        ------
        ValueError
            For a signal table (campaigns ship FMUs only).
        """
        comps = []
        for name, comp in system.components.items():
            if comp.path is None:
                raise CampaignError(f"component {name!r} is a signal table; campaigns run systems of FMUs only")
            comps.append((name, hashes[str(comp.path)], tuple(comp.parameters.items()), bool(comp.nonfinite_ok),
                          bool(getattr(comp, "isolate", False))))
        conns = tuple((c.start, c.end, c.convert, c.feedback) for c in system.connections)
        return cls(tuple(comps), conns)

    def build(self, paths: Mapping[str, str]) -> System:
        """The system, with the FMU of hash ``h`` at ``paths[h]``."""
        system = System()
        for name, sha, parameters, nonfinite_ok, isolate in self.components:
            system.add_component(name, paths[sha], parameters=dict(parameters), nonfinite_ok=nonfinite_ok,
                                 isolate=isolate)
        for start, end, convert, feedback in self.connections:
            system.connect(start, end, convert=convert, feedback=feedback)
        return system


@dataclass(frozen=True)
class Job:
    """What every run of a campaign shares (small: sent with each run).

    Attributes
    ----------
    blueprint : Blueprint
    options : SimulationOptions
    seed_parameters : tuple of str
        Given each run's seed.
    outputs : tuple of str
        Recorded columns (what the metrics need).
    reference : tuple of float
        Reference attitude (rad), for the metrics.
    steady_from : float
        Start of the steady state (s), for the metrics.
    reuse : bool
        Keep FMU instances between runs (``fmi2Reset``).
    plugin : str or None
        Name of the :class:`~orchestrator.campaign.shipping.ShipFmus` plugin that cached the
        FMUs on the workers (None: run in this process from ``local_paths``).
    local_paths : tuple
        ``(sha256, path)`` for runs in this process.
    trajectories : str or None
        Folder (path or fsspec URL the workers can reach) where each run writes
        ``run_<k>.parquet`` with its recorded columns.
    own_seeds : tuple of str
        Seed parameters with a value of their own (the scenario's parameters, ``--set``): a run's
        seed does not overwrite them, as in a single run (:func:`orchestrator.experiment.resolve_system`).
    names : tuple
        ``(interface name, the replacement's name)`` pairs of the scenario's name mappings: a run's
        varied parameters are set, and ``controller.k_db`` read, under the replacement's names, and
        the recorded columns are handed to the metrics under the interface's (``outputs`` are the
        replacement's names; a trajectory keeps them, as a single run's results file does).
    """

    blueprint: Blueprint
    options: SimulationOptions
    seed_parameters: tuple
    outputs: tuple
    reference: tuple
    steady_from: float
    reuse: bool
    plugin: Optional[str] = None
    local_paths: tuple = ()
    trajectories: Optional[str] = None
    own_seeds: tuple = ()
    names: tuple = ()


# -- per worker process and thread -----------------------------------------------------------------

class FmuPool(InstancePool):
    """One worker thread's FMU instances, reused between runs (see :class:`~orchestrator.master.InstancePool`)."""

    def run(self, system, options, outputs):
        """:func:`orchestrator.master.simulate` with this pool's instances."""
        return simulate(system, options, outputs=outputs, pool=self)


_LOCAL = threading.local()
_POOLS: list = []
_SYSTEMS: dict = {}
_SYSTEMS_LOCK = threading.Lock()


def _pool() -> FmuPool:
    pool = getattr(_LOCAL, "pool", None)
    if pool is None:
        pool = _LOCAL.pool = FmuPool()
        _POOLS.append(pool)
    return pool


@atexit.register
def _close_pools() -> None:
    """Free the idle instances before the interpreter shuts down (pythonfmu's embedded
    Python state must not outlive its own finalisation)."""
    for pool in _POOLS:
        try:
            pool.close()
        except Exception:
            pass


def system_for(blueprint: Blueprint, paths: Mapping[str, str]) -> System:
    """The system of ``blueprint`` on this process's FMU files, built once and kept (do not modify it)."""
    key = (blueprint, tuple(sorted(paths.items())))
    with _SYSTEMS_LOCK:
        system = _SYSTEMS.get(key)
        if system is None:
            system = _SYSTEMS[key] = blueprint.build(paths)
        return system


# -- metrics ---------------------------------------------------------------------------------------

_ANGLES = ("phi", "theta", "psi")
_AXES = ("x", "y", "z")
#: the columns a campaign run records (what the metrics need)
RECORDED = ([f"plant.{a}" for a in _ANGLES] + [f"plant.w_{x}" for x in _AXES]
             + [f"plant.valve_time_{x}" for x in _AXES] + [f"estimator.{a}_hat" for a in _ANGLES]
             + [f"estimator.res_{a}" for a in _ANGLES] + [f"estimator.sigma_{a}" for a in _ANGLES]
             + [f"controller.u_{x}" for x in _AXES])

#: metric columns of the table, in order
METRIC_COLUMNS: tuple[str, ...] = tuple(
    ["settling_time_s", "dead_band_entry_s"] + [f"settling_time_{x}_s" for x in _AXES]
    + ["valve_open_time_s"] + [f"valve_open_time_{x}_s" for x in _AXES]
    + ["valve_firings"] + [f"valve_firings_{x}" for x in _AXES]
    + ["est_error_rms_deg"] + [f"est_error_rms_{a}_deg" for a in _ANGLES]
    + ["est_error_rms_after_deg"]
    + [f"max_abs_error_after_{a}_deg" for a in _ANGLES] + [f"final_error_{a}_deg" for a in _ANGLES]
    + [f"residual_sigma_after_{a}_deg" for a in _ANGLES] + [f"final_sigma_{a}_deg" for a in _ANGLES]
    + [f"peak_rate_{x}_deg_s" for x in _AXES])


def _flat_metrics(m: dict, columns: dict) -> dict:
    """The table's metric columns from :func:`summarize_loop`'s nested dict (None where absent)."""
    out = {k: None for k in METRIC_COLUMNS}

    def put(key, value):
        out[key] = None if value is None or not math.isfinite(float(value)) else float(value)

    put("settling_time_s", m.get("settling_time_s"))
    put("dead_band_entry_s", m.get("dead_band_entry_s"))
    for i, x in enumerate(_AXES):
        per = m.get("settling_time_per_axis_s")
        put(f"settling_time_{x}_s", per[i] if per else None)
    vt = m.get("valve_open_time_s")
    if vt:
        put("valve_open_time_s", sum(vt))
        for i, x in enumerate(_AXES):
            put(f"valve_open_time_{x}_s", vt[i])
    vf = m.get("valve_firings")
    if vf:
        out["valve_firings"] = int(sum(vf))
        for i, x in enumerate(_AXES):
            out[f"valve_firings_{x}"] = int(vf[i])
    e = m.get("estimation_error") or {}
    if e.get("rms_all_deg"):
        put("est_error_rms_deg", math.sqrt(sum(v * v for v in e["rms_all_deg"]) / 3.0))
        for i, a in enumerate(_ANGLES):
            put(f"est_error_rms_{a}_deg", e["rms_all_deg"][i])
    if e.get("rms_after_deg"):
        put("est_error_rms_after_deg", math.sqrt(sum(v * v for v in e["rms_after_deg"]) / 3.0))
    for key, src in (("max_abs_error_after_{}_deg", "max_abs_error_after_deg"),
                     ("final_error_{}_deg", "final_error_deg"), ("final_sigma_{}_deg", "final_sigma_deg")):
        vals = m.get(src)
        if vals:
            for i, a in enumerate(_ANGLES):
                put(key.format(a), vals[i])
    res = (m.get("residuals_after") or {}).get("sigma_deg")
    if res:
        for i, a in enumerate(_ANGLES):
            put(f"residual_sigma_after_{a}_deg", res[i])
    for x in _AXES:
        w = columns.get(f"plant.w_{x}")
        if w is not None:
            put(f"peak_rate_{x}_deg_s", math.degrees(float(np.max(np.abs(w)))))
    return out






# -- one run ---------------------------------------------------------------------------------------

def trajectory_location(folder: str, index: int) -> str:
    """Where run ``index`` writes its trajectory in ``folder`` (a path or an fsspec URL)."""
    return f"{folder.rstrip('/')}/run_{index:06d}.parquet"


def _write_trajectory(folder: str, index: int, result) -> str:
    import pandas as pd

    where = trajectory_location(folder, index)
    if "://" not in folder:
        os.makedirs(folder, exist_ok=True)
    pd.DataFrame(result.as_dict()).to_parquet(where, index=False)
    return where


def execute_run(job: Job, spec: RunSpec, paths: Mapping[str, str]) -> dict:
    """Run one campaign run; never raises for a failed run (the row says ``failed``).

    Parameters
    ----------
    job : Job
    spec : RunSpec
    paths : mapping
        sha256 -> path of each FMU of ``job.blueprint`` on this machine.

    Returns
    -------
    dict
        ``run``, ``seed``, ``status`` (``ok`` or ``failed``), ``error`` (None or one line),
        the metrics (:data:`METRIC_COLUMNS`), ``trajectory`` (where it was written, or None),
        and ``_wall_time_s``, ``_worker`` (which depend on the execution).
    """
    from ..seeds import assign_seeds
    from ..summary import summarize_loop

    start = time.perf_counter()
    row: dict = {"run": spec.index, "seed": spec.seed, "status": "ok", "error": None}
    trajectory = None
    try:
        system = copy.deepcopy(system_for(job.blueprint, paths))
        theirs = dict(job.names)
        parameters = {theirs.get(name, name): value for name, value in spec.parameters.items()}
        system.set_parameters(parameters)
        if spec.seed is not None:  # plant.seed as given, every other seed parameter derived (orchestrator/seeds.py)
            for name, value in assign_seeds(system, int(spec.seed), job.seed_parameters).items():
                # a seed parameter varied or given a value of its own keeps it, as in a single run
                if name not in parameters and name not in job.own_seeds:
                    system.set_parameter(name, value)
        k_db = parameter_value(system, theirs.get("controller.k_db", "controller.k_db"), math.radians(1.0))
        if job.reuse:
            result = _pool().run(system, job.options, list(job.outputs))
        else:
            result = simulate(system, job.options, outputs=list(job.outputs))
        columns = result.as_dict()
        if theirs:  # the metrics read the interface's names
            ours = {t: i for i, t in theirs.items()}
            columns = {ours.get(name, name): values for name, values in columns.items()}
        metrics = summarize_loop(columns, dead_band=k_db, reference=job.reference, after=job.steady_from)
        row.update(_flat_metrics(metrics, columns))
        if job.trajectories is not None:
            trajectory = _write_trajectory(job.trajectories, spec.index, result)
    except Exception as exc:  # recorded, never lost: the campaign goes on
        row = {"run": spec.index, "seed": spec.seed, "status": "failed",
               "error": f"{type(exc).__name__}: {exc}".replace("\n", " ")}
    row["trajectory"] = trajectory
    row["_wall_time_s"] = time.perf_counter() - start
    row["_worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def run_spec(job: Job, spec: tuple, paths: Mapping[str, str]) -> dict:
    """:func:`execute_run` of a spec given as ``(index, seed, parameters)`` (how a worker gets it)."""
    return execute_run(job, RunSpec(*spec), paths)
