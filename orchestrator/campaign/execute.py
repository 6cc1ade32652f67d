"""Running a campaign: in this process, on a local Dask cluster or on an existing one.

:func:`run_campaign` prepares the :class:`~orchestrator.campaign.runner.Job` (the system as
a blueprint of FMU hashes), ships the FMUs to the workers
(:mod:`orchestrator.campaign.shipping`), submits the runs a window at a time, appends each
row to the journal as it arrives, and at the end writes the table in run order, the
summary and the plots. It prints nothing: it returns a :class:`CampaignResult` and calls
``progress`` after every finished run.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import time
import uuid
from dataclasses import asdict, dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from fmus.errors import is_flag, is_number, is_path, is_whole

from ..experiment import json_ready, parameter_value
from ..scenario import Scenario, ScenarioError
from . import shipping
from .design import CampaignError, RunSpec, Variation, check_variations
from .journal import Journal, iter_journal
from .report import plots as make_plots
from .report import statistics, write_tables
from .runner import METRIC_COLUMNS, RECORDED, Blueprint, Job, execute_run

__all__ = ["run_campaign", "CampaignResult", "Progress", "prepare_job"]

#: ``progress(done, total, row)`` after every finished run (``done`` counts runs kept from a
#: resumed journal too; ``row`` as returned by :func:`~orchestrator.campaign.runner.execute_run`)
Progress = Callable[[int, int, dict], None]

_ANGLES = ("phi", "theta", "psi")
#: modules a worker must import to run campaigns
#: runs in flight per worker thread (bounds the memory of the client and the work lost with it)
_WINDOW_PER_THREAD = 2
_WORKER_MODULES = ("orchestrator.campaign.runner", "fmus")


@dataclass
class CampaignResult:
    """What :func:`run_campaign` produced.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per run, in run order (the content of ``runs.csv``).
    summary : dict
        The content of ``campaign.json``.
    out_dir : Path
    files : list of Path
        Everything written (``runs.csv``, ``runs.parquet``, ``timing.csv``, ``campaign.json``,
        the journal, the plots).
    runs, ok, failed : int
        Counts over the whole design.
    executed : int
        Runs executed by this call (the others were kept from the journal with ``resume``).
    failures : list of dict
        ``run``, ``seed``, ``parameters``, ``error`` of every failed run.
    """

    table: Any
    summary: dict
    out_dir: Path
    files: list
    runs: int
    ok: int
    failed: int
    executed: int
    failures: list = field(default_factory=list)

    @property
    def table_csv(self) -> Path:
        return self.out_dir / "runs.csv"

    @property
    def table_parquet(self) -> Path:
        return self.out_dir / "runs.parquet"


def prepare_job(scenario: Scenario, fmu_dir: Optional[Path], stop_time: Optional[float], reuse: bool,
                design: Sequence[RunSpec], trajectories: Optional[str] = None) -> tuple[Job, dict]:
    """The job of a campaign and the FMU archives it needs.

    Parameters
    ----------
    scenario : Scenario
    fmu_dir : Path, optional
        Build folder of our FMUs (built first if needed).
    stop_time : float, optional
        Override of the scenario's stop time.
    reuse : bool
    design : sequence of RunSpec
        Its varied names are checked here, once (values are checked per run).
    trajectories : str, optional
        Folder or URL for the runs' trajectories.

    Returns
    -------
    job : Job
        With ``plugin`` None and ``local_paths`` set (runs in this process).
    archives : dict
        ``str(path) -> Archive`` of every FMU of the system.

    Raises
    ------
    CampaignError, ScenarioError, CosimError
    """
    from ..experiment import build_system, name_mappings
    from ..regress import resolve_builtins

    if stop_time is not None:
        scenario = scenario.with_overrides(stop_time=float(stop_time))
        scenario.validate()
    scenario = resolve_builtins(scenario, fmu_dir)
    theirs = name_mappings(scenario)  # interface -> the replacement's names (a [mapping]; empty without)

    def mapped(name: str) -> str:
        return theirs.get(name, name)

    system, options = build_system(scenario, fmu_dir)
    varied = dict.fromkeys(n for s in design for n in s.parameters)
    for name in list(varied) + list(scenario.seed_parameters):
        system.variable(mapped(name))
    _check_values(system, design, mapped)
    from ..seeds import SeedError, seed_targets

    targets = tuple(seed_targets(system, [mapped(n) for n in scenario.seed_parameters]))
    if any(s.seed is not None for s in design) and not targets:
        raise SeedError("--vary seed has nothing to receive it: no component of the system has an Integer parameter "
                        "called 'seed'; name the seed parameter(s) in the scenario's seed_parameters")
    varied_seed = len({s.seed for s in design}) > 1
    given = {mapped(n) for n in list(scenario.parameters) + list(scenario.cli_parameters)}
    varied_here = {mapped(n) for n in varied}
    fixed = [n for n in targets if n in given or n in varied_here]
    if varied_seed and targets and len(fixed) == len(targets):  # every one keeps its own value: the runs alike
        raise CampaignError(f"--vary seed varies the run's seed, but every seed parameter ({', '.join(fixed)}) has a "
                            "value of its own, which a seed does not overwrite; drop one so that the runs differ")
    outputs = tuple(mapped(c) for c in RECORDED if c.split(".")[0] in system.components
                    and mapped(c).split(".")[1] in system.info(c.split(".")[0]).variables)
    reference = tuple(parameter_value(system, mapped(f"controller.{a}_ref"), 0.0) for a in _ANGLES)
    steady = scenario.steady_after  # the window of docs/metrics.md, as simulate and regress use it
    archives = shipping.read_archives(dict.fromkeys(str(c.path) for c in system.components.values()
                                                    if c.path is not None))
    try:
        blueprint = Blueprint.of(system, {p: a.sha256 for p, a in archives.items()})
    except ValueError as exc:
        raise CampaignError(str(exc)) from None
    local = tuple(sorted({a.sha256: p for p, a in archives.items()}.items()))
    own = tuple(n for n in targets if n in given)
    job = Job(blueprint, options, targets, outputs, reference, steady, reuse,
              None, local, trajectories, own, tuple(sorted(theirs.items())))
    return job, archives


def _check_values(system, design: Sequence[RunSpec], mapped=lambda name: name) -> None:
    """Every varied value fits its parameter (type, unit) before any run starts: a value that does not is
    the same mistake in every run that draws it (CampaignError naming the parameter and the value); the
    parameter under ``mapped(name)`` (a replacement's name)."""
    from ..errors import CosimError

    trial = copy.deepcopy(system)
    seen: set = set()
    for spec in design:
        for name, value in spec.parameters.items():
            key = (name, repr(value))
            if key in seen:
                continue
            seen.add(key)
            try:
                trial.set_parameter(mapped(name), value)
            except (CosimError, ScenarioError, ValueError) as exc:
                raise CampaignError(f"--vary {name}: the value {value!r} does not fit: {exc}") from None


def _digests(scenario: Scenario, job: Job, design: Sequence[RunSpec]) -> dict:
    """What makes the table, hashed by part (the FMUs by their sha256) and as a whole (``campaign``)."""
    parts = {"design": [[s.index, s.seed, sorted(s.parameters.items())] for s in design],
             "FMUs": [[name, sha] for name, sha, *_ in job.blueprint.components],
             "system": [[[name, list(params), ok] for name, _, params, ok, *_ in job.blueprint.components],
                        [list(c) for c in job.blueprint.connections]],
             "options": [scenario.name, asdict(job.options), list(job.seed_parameters), list(job.outputs),
                         list(job.reference), job.steady_from]}
    if job.names:  # (only then: the digests of a campaign without a mapping are as before)
        parts["options"].append([list(pair) for pair in job.names])

    def h(obj) -> str:
        return hashlib.sha256(json.dumps(obj, sort_keys=True, default=repr).encode()).hexdigest()

    out = {k: h(v) for k, v in parts.items()}
    out["campaign"] = h(out)
    return out


def _requirements() -> dict:
    """Distribution -> specifier a worker must satisfy: airbearing at this version, its dependencies."""
    from packaging.requirements import Requirement

    req = {"airbearing": f"=={metadata.version('airbearing')}"}
    for text in metadata.requires("airbearing") or ():
        r = Requirement(text)
        if r.marker is None:
            req[r.name] = str(r.specifier)
    return req


def _failure(spec: RunSpec, exc: BaseException) -> dict:
    """The row of a run whose task did not return (its worker died, the task was lost)."""
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    if type(exc).__name__ == "KilledWorker":
        text = ("the worker process running it died every time it was tried (a crash in an FMU such as a "
                f"segfault, or out of memory): {text}")
    return {"run": spec.index, "seed": spec.seed, "status": "failed", "error": text, "trajectory": None,
            "_wall_time_s": None, "_worker": None}


#: how long to wait for an existing Dask scheduler to answer
SCHEDULER_TIMEOUT = "30s"


def _client(workers: int, scheduler: Optional[str]):
    """A Dask client (and the local cluster to close)."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=SCHEDULER_TIMEOUT), None
        except OSError as exc:  # refused, unreachable or timed out: distributed raises OSError for each
            raise CampaignError(f"--scheduler {scheduler}: no Dask scheduler answered within {SCHEDULER_TIMEOUT} "
                                f"({exc.__class__.__name__}); start one (`dask scheduler`) or give its address") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


def register_shipping(client, archives: dict) -> str:
    """Register the :class:`~orchestrator.campaign.shipping.ShipFmus` plugin of ``archives``; its name.

    Every worker, now and joining later, checks its Python and caches the archives once
    (a file already cached under its hash is not written again).
    """
    import cloudpickle

    cloudpickle.register_pickle_by_value(shipping)
    requirements = _requirements()
    unique = sorted({a.sha256: a for a in archives.values()}.values())
    # one plugin per campaign (another campaign on the same cluster unregisters only its own);
    # the files on the workers are shared by content
    name = "airbearing-fmus-" + hashlib.sha256(json.dumps([[a.sha256 for a in unique], requirements],
                                                          sort_keys=True).encode()).hexdigest()[:12] \
        + "-" + uuid.uuid4().hex[:8]
    client.register_plugin(shipping.ShipFmus(name, unique, requirements, _WORKER_MODULES), name=name)
    return name


def _run_on_cluster(client, job: Job, archives: dict, todo: list, emit) -> tuple[int, float]:
    """Ship the FMUs, run ``todo``, call ``emit(row)`` per finished run.

    Returns
    -------
    threads : int
        Worker threads of the cluster at the start.
    streaming_s : float
        Wall time from the first submission to the last row.
    """
    import cloudpickle
    from distributed import as_completed

    name = register_shipping(client, archives)
    try:
        problems = client.run(shipping.worker_problem, name=name)
        if not problems:
            raise CampaignError(f"the Dask cluster at {client.scheduler.address} has no workers; start some "
                                "(dask worker ADDRESS) or wait for them")
        bad = {w: p for w, p in problems.items() if p is not None}
        if bad:
            worker, problem = next(iter(sorted(bad.items())))
            raise CampaignError(f"{len(bad)} of {len(problems)} Dask workers cannot run the campaign; {worker}: "
                                f"{problem}; or stop that worker")
        threads = sum(client.nthreads().values())
        blob = cloudpickle.dumps(replace(job, plugin=name, local_paths=()))
        window = max(4, _WINDOW_PER_THREAD * threads)
        tag = uuid.uuid4().hex[:8]
        pending = iter(todo)
        running: dict = {}

        def submit(n: int, queue) -> None:
            for spec in pending:
                fut = client.submit(shipping.run_task, blob, (spec.index, spec.seed, spec.parameters), name,
                                    key=f"airbearing-run-{spec.index}-{tag}", pure=False)
                running[fut] = spec
                queue.add(fut)
                n -= 1
                if n <= 0:
                    return

        queue = as_completed(with_results=True, raise_errors=False)  # results fetched as they finish
        first = time.perf_counter()
        submit(window, queue)
        for fut, value in queue:
            spec = running.pop(fut)
            if fut.status == "finished":
                row = value
            else:
                try:
                    row = fut.result()
                except Exception as exc:  # a worker that died every time, a lost task: recorded, not lost
                    row = _failure(spec, exc)
            fut.release()
            emit(row)
            submit(1, queue)
        return threads, time.perf_counter() - first
    finally:
        try:
            client.unregister_worker_plugin(name)
        except Exception:
            pass


def _check_arguments(scenario, design, out_dir, workers, stop_time, trajectories, variations, **flags) -> None:
    """run_campaign's arguments of the wrong type, named (a string for a flag would be true)."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"run_campaign needs a Scenario (orchestrator.scenario.load_scenario), not "
                        f"{type(scenario).__name__}")
    if design is not None and (not isinstance(design, (list, tuple)) or
                               not all(isinstance(s, RunSpec) for s in design)):
        raise CampaignError(f"design must be a list of RunSpec (orchestrator.campaign.make_design), not "
                            f"{type(design).__name__}")
    if not is_path(out_dir):
        raise CampaignError(f"out_dir must be a folder's path (str or Path), not {type(out_dir).__name__}")
    if not is_whole(workers):
        raise CampaignError(f"workers = {workers!r} must be a whole number >= 0")
    if stop_time is not None and not is_number(stop_time):
        raise CampaignError(f"stop_time = {stop_time!r} must be a number of seconds (or None)")
    if trajectories is not None and not is_path(trajectories):
        raise CampaignError(f"trajectories = {trajectories!r} must be a folder's path or URL (or None)")
    check_variations(variations)
    for name, value in flags.items():
        if not is_flag(value):
            raise CampaignError(f"{name} = {value!r} is not allowed: it must be True or False")


def run_campaign(scenario: Scenario, design: Sequence[RunSpec], out_dir: Path, *, workers: int = 2,
                 scheduler: Optional[str] = None, fmu_dir: Optional[Path] = None,
                 stop_time: Optional[float] = None, reuse: bool = True, plots: bool = True,
                 progress: Optional[Progress] = None, variations: Sequence[Variation] = (),
                 resume: bool = False, trajectories: Optional[str] = None) -> CampaignResult:
    """Run a campaign and write its table, summary and plots.

    Parameters
    ----------
    scenario : Scenario
    design : sequence of RunSpec
        From :func:`~orchestrator.campaign.make_design`.
    out_dir : Path
    workers : int
        Local Dask worker processes; 0 runs in this process.
    scheduler : str, optional
        Address of an existing Dask scheduler (then ``workers`` is ignored). Its workers
        need the project and its dependencies installed, nothing else: the FMUs are sent.
    fmu_dir : Path, optional
        Build folder of our FMUs (built here first if needed).
    stop_time : float, optional
        Override the scenario's stop time.
    reuse : bool
        Keep FMU instances alive between runs (``fmi2Reset``); False loads them every run.
    plots : bool
        Write the dispersion PNGs.
    progress : callable, optional
        ``progress(done, total, row)`` after every finished run (see :data:`Progress`).
    variations : sequence of Variation
        Recorded in ``campaign.json``.
    resume : bool
        Run only the runs that the journal in ``out_dir`` lacks or records as failed.
    trajectories : str, optional
        Folder (a path or fsspec URL the workers can write to) for each run's recorded
        columns, ``run_<k>.parquet``, written by the worker.

    Returns
    -------
    CampaignResult

    Raises
    ------
    CampaignError, ScenarioError, CosimError
        When the campaign cannot start (e.g. a varied name the system does not have, a
        worker whose Python lacks the project or a dependency, a journal of another
        campaign to resume).
    """
    _check_arguments(scenario, design, out_dir, workers, stop_time, trajectories, variations,
                     reuse=reuse, plots=plots, resume=resume)
    if not design:
        raise CampaignError("the campaign has no runs")
    if workers < 0:
        raise CampaignError(f"--workers {workers} must be >= 0")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if trajectories is not None and "://" not in str(trajectories):
        trajectories = str(Path(trajectories).resolve())
    job, archives = prepare_job(scenario, fmu_dir, stop_time, reuse, design, trajectories)
    digests = _digests(scenario, job, design)
    journal = Journal.open(out_dir, digests, len(design), resume)
    kept = {i for i, status in journal.previous.items() if status == "ok"}
    todo = [s for s in design if s.index not in kept]
    done = [len(kept)]

    def emit(row: dict) -> None:
        journal.append(row)
        done[0] += 1
        if progress is not None:
            progress(done[0], len(design), row)

    started = time.perf_counter()
    threads, streaming = 0, None
    try:
        if todo and scheduler is None and workers == 0:
            paths = dict(job.local_paths)
            for spec in todo:
                emit(execute_run(job, spec, paths))
            streaming = time.perf_counter() - started
        elif todo:
            client, cluster = _client(workers, scheduler)
            try:
                threads, streaming = _run_on_cluster(client, job, archives, todo, emit)
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
    finally:
        journal.close()
    wall = time.perf_counter() - started
    table, varied, files = write_tables(design, iter_journal(journal.path), out_dir, trajectories is not None)
    failures = [{"run": int(r["run"]), "seed": r["seed"], "parameters": {n: r[n] for n in varied},
                 "error": r["error"]} for r in table[table["status"] != "ok"].to_dict("records")]
    n_ok = len(design) - len(failures)
    summary = {
        "scenario": scenario.name,
        "stop_time_s": job.options.stop_time,
        "step_s": job.options.step,
        "runs": len(design),
        "ok": n_ok,
        "failed": len(failures),
        "variations": [v.spec for v in variations],
        "varied_parameters": varied,
        "seed_parameters": list(job.seed_parameters),
        "reference_deg": [math.degrees(r) for r in job.reference],
        "steady_state_from_s": job.steady_from,
        "fmus": {name: sha for name, sha, *_ in job.blueprint.components},
        "campaign_digest": digests["campaign"],
        "execution": {"scheduler": scheduler or ("local Dask cluster" if workers else "in process"),
                      "workers": threads, "reuse_instances": reuse,
                      "executed": len(todo), "kept_from_journal": len(kept),
                      "wall_time_s": wall, "runs_per_second": len(todo) / wall if wall > 0 and todo else None,
                      "streaming_s": streaming,
                      "runs_per_second_streaming": len(todo) / streaming if streaming and todo else None},
        "trajectories": trajectories,
        "statistics": statistics(table, METRIC_COLUMNS),
        "settled_fraction": float(table.loc[table["status"] == "ok", "settling_time_s"].notna().mean())
        if n_ok else None,
        "failures": failures,
    }
    files.append(out_dir / "campaign.json")
    files[-1].write_text(json.dumps(json_ready(summary), indent=2) + "\n")
    files.append(journal.path)
    if plots and n_ok:
        files += make_plots(table, varied, out_dir)
    return CampaignResult(table, summary, out_dir, files, len(design), n_ok, len(failures), len(todo), failures)
