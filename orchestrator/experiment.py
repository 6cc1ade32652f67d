"""Run a scenario: build its system, simulate, write results, summary and plots.

This is the layer between the command line and the master: it turns a
:class:`~orchestrator.scenario.Scenario` into a :class:`~orchestrator.master.System`
(the reference loop from our FMUs, or an SSP file), applies replacements, name
mappings, parameter overrides and the seed, runs it, and writes ``results.csv``,
``summary.json`` and the PNG plots into an output folder. A failed run still writes a
``summary.json`` (with the error) next to the rows done so far.
"""

from __future__ import annotations

import contextlib
import json
import os
import math
import platform
import time
from dataclasses import dataclass, field, replace as _replace
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Optional, Sequence, Union

from .errors import CosimError, suggest
from .master import SimulationOptions, SimulationResult, System, simulate
from .reference_loop import REFERENCE_COMPONENTS, REFERENCE_CONNECTIONS, REFERENCE_ORDER
from .scenario import Scenario, ScenarioError, read_toml

__all__ = ["build_system", "resolve_system", "ResolvedSystem", "run_scenario", "RunOutcome", "reference_system", "versions", "parameter_value",
           "json_ready", "scenario_from_ssp", "is_reference_loop"]

#: the components that make a system our loop (any FMU may stand in for each)
LOOP_COMPONENTS = ("estimator", "controller", "plant")


@dataclass
class RunOutcome:
    """What :func:`run_scenario` produced.

    Attributes
    ----------
    result : SimulationResult or None
        None when the run failed.
    summary : dict
        The content of ``summary.json``.
    out_dir : Path
    plots : list of Path
    error : CosimError or None
    wall_time_s : float
    """

    result: Optional[SimulationResult]
    summary: dict
    out_dir: Path
    plots: list
    error: Optional[Exception]
    wall_time_s: float


def versions() -> dict[str, str]:
    """Versions of Python and the packages a result depends on."""
    out = {"python": platform.python_version()}
    for pkg in ("airbearing", "numpy", "scipy", "fmpy", "pythonfmu", "control"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def reference_system(fmu_dir: Optional[Path] = None) -> System:
    """The reference loop of figure 4.1 from our own FMUs (built first if needed)."""
    from fmus.build import ensure_built

    paths = ensure_built(fmu_dir, components=tuple(dict.fromkeys(REFERENCE_COMPONENTS.values())))
    system = System()
    for name, component in REFERENCE_COMPONENTS.items():
        system.add_component(name, paths[component])
    for start, end in REFERENCE_CONNECTIONS:
        system.connect(start, end)
    return system


def _read_mapping(path: Path) -> dict[str, str]:
    """A name-mapping file: ``[variables]`` interface name -> the replacement's name."""
    data = read_toml(path, "name-mapping file")
    unknown = sorted(set(data) - {"variables"})
    if unknown:
        raise ScenarioError(f"name-mapping file {path}: unknown key or table {', '.join(unknown)}; it holds one "
                            "[variables] table of interface_name = \"their_name\"")
    variables = data.get("variables")
    if not isinstance(variables, dict) or not all(isinstance(v, str) for v in variables.values()):
        raise ScenarioError(f"name-mapping file {path} needs a [variables] table of "
                            "interface_name = \"their_name\" strings")
    return variables


def scenario_outputs(scenario: Scenario, mappings: Optional[dict] = None) -> Optional[list[str]]:
    """The recorded outputs of a scenario under its name mappings (None: every output, ``"*"``); ``mappings``
    (component -> its mapping file's table) when read already."""
    if mappings is None:
        mappings = _mapping_tables(scenario)
    outputs = [_map_name(o, mappings) if not o.endswith(".*") and o != "*" else o for o in scenario.outputs]
    return None if outputs == ["*"] else outputs


def _mapping_tables(scenario: Scenario) -> dict[str, dict[str, str]]:
    """Component -> its name-mapping file's table (interface name -> the replacement's), as read."""
    return {name: _read_mapping(scenario.resolve(p)) for name, p in scenario.mapping.items()}


def name_mappings(scenario: Scenario, tables: Optional[dict] = None) -> dict[str, str]:
    """The scenario's name mappings as ``"component.interface_name" -> "component.their_name"`` (only the names
    that differ; empty without a ``[mapping]``); ``tables`` (:func:`_mapping_tables`) when read already."""
    tables = _mapping_tables(scenario) if tables is None else tables
    return {f"{c}.{ours}": f"{c}.{theirs}" for c, table in tables.items() for ours, theirs in table.items()
            if ours != theirs}


def _map_name(name: str, mappings: dict[str, dict[str, str]]) -> str:
    comp, dot, var = name.partition(".")
    if not dot:
        return name  # not component.variable: left as written, for the error that names it
    return f"{comp}.{mappings.get(comp, {}).get(var, var)}"


@dataclass
class ResolvedSystem:
    """A scenario's system as it will run, with where every value came from.

    Attributes
    ----------
    system : System
    options : SimulationOptions
    seeds : dict
        ``component.variable`` -> seed given to it (docs of :mod:`orchestrator.seeds`).
    origins : dict
        ``component.variable`` -> where its start value was set: ``"SSP"``, ``"scenario"``,
        ``"--set"``, ``"seed"``, ``"seed (derived)"``, ``"estimator_initial = plant"``;
        parameters not in it keep the FMU's own start value.
    estimator_initial : dict or None
        ``{"source": "given" | "plant", "euler_rad": [phi, theta, psi]}`` for our loop.
    """

    system: System
    options: SimulationOptions
    seeds: dict
    origins: dict
    estimator_initial: Optional[dict]
    folders: list = field(default_factory=list)

    def cleanup(self) -> None:
        """Remove the folders an SSP was extracted into (the system's FMUs lived there)."""
        from .archives import remove_folder

        for folder in self.folders:
            remove_folder(folder)
        self.folders.clear()


_ANGLES0 = ("phi0", "theta0", "psi0")


def resolve_system(scenario: Scenario, fmu_dir: Optional[Path] = None) -> ResolvedSystem:
    """The scenario's system with replacements, mappings, parameters, the estimator's initial
    attitude and the seeds applied, and where each value came from.

    Raises
    ------
    ScenarioError, CosimError
    """
    from .seeds import assign_seeds, primary_seed

    mappings = _mapping_tables(scenario)
    order = scenario.order
    folders: list = []
    if scenario.system == "reference":
        base = reference_system(fmu_dir)
        order = order or list(REFERENCE_ORDER)
        base_origin = "reference loop"
    else:
        from .ssp import read_ssp

        ssp_path = scenario.resolve(scenario.system)
        content = read_ssp(ssp_path)
        base = content.system
        if not ssp_path.is_dir():
            folders.append(content.folder)
        if order is None and content.options is not None and content.options.order:
            order = list(content.options.order)
        base_origin = "SSP"
    # rebuild with replacements and mappings applied to every name that touches them
    system = System()
    origins: dict = {}
    for name, comp in base.components.items():
        path = scenario.resolve(scenario.replace[name]) if name in scenario.replace else comp.path
        system.add_component(name, path)
        if name not in scenario.replace:
            for var, value in comp.parameters.items():
                system.set_parameter(f"{name}.{var}", value)
                origins[f"{name}.{var}"] = base_origin
    for what, names in (("replace", scenario.replace), ("mapping", scenario.mapping)):
        unknown = set(names) - set(base.components)
        if unknown:
            raise ScenarioError(f"{what} names component(s) {', '.join(sorted(unknown))} that the system does not "
                                f"have; it has {', '.join(base.components)}")
    for name, table in mappings.items():
        interface = base.info(name).variables
        onto: dict = {}
        for ours, theirs in table.items():
            if theirs in onto:
                raise ScenarioError(f"name-mapping file {scenario.mapping[name]} maps both {onto[theirs]} and {ours} "
                                    f"onto {theirs!r}: one variable of the replacement cannot stand for two of the "
                                    "interface")
            onto[theirs] = ours
        wrong = [k for k in table if k not in interface]
        if wrong:
            raise ScenarioError(f"name-mapping file {scenario.mapping[name]} maps {', '.join(wrong)}, which "
                                f"component {name!r}'s interface does not have{suggest(wrong[0], interface)}; "
                                "the keys are the interface's names (docs/interface.md), the values the "
                                "replacement's")
    for name in scenario.replace:  # a replacement that lacks the interface's names: all of them, and the fix
        used = dict.fromkeys(_map_name(end, mappings).split(".", 1)[1] for conn in base.connections
                             for end in (conn.start, conn.end) if end.split(".", 1)[0] == name)
        theirs = system.info(name).variables
        missing = [v for v in used if v not in theirs]
        if missing:
            hint = ("check the name-mapping file's names" if name in mappings else
                    f"if it names them otherwise, give a name-mapping file (--mapping {name}=names.toml, or the "
                    "scenario's [mapping]; docs/scenarios.md)")
            what = "has none of the connected variables" if len(missing) == len(used) else "lacks the connected variable(s)"
            raise ScenarioError(f"component {name!r} ({system.info(name).model_name}), the replacement, {what} "
                                f"{', '.join(missing)}; {hint}")
    ends = {_map_name(conn.end, mappings) for conn in base.connections}
    unknown = [n for n in scenario.convert if _map_name(n, mappings) not in ends]
    if unknown:
        raise ScenarioError(f"convert names {', '.join(unknown)}, which no connection of the system feeds; it lists "
                            f"connected inputs (the system's: {', '.join(sorted(ends)[:6])}, ...)")
    converted = {_map_name(n, mappings) for n in scenario.convert}
    for conn in base.connections:
        end = _map_name(conn.end, mappings)
        system.connect(_map_name(conn.start, mappings), end, convert=conn.convert or end in converted,
                       feedback=conn.feedback)
    fed = {c.end: c.start for c in system.connections}  # inputs that take their value from a connection
    for source, values in (("scenario", scenario.parameters), ("--set", scenario.cli_parameters)):
        for name, value in values.items():
            mapped = _map_name(name, mappings)
            if mapped in fed:  # it was accepted, recorded in summary.json, and overwritten before the first step
                who = "--set" if source == "--set" else "the scenario's [parameters]"
                raise ScenarioError(f"{who}: {name} = {value!r}, but {name} is an input connected to {fed[mapped]}: "
                                    "it takes its value from there at every step, so a value of its own does "
                                    f"nothing; set a parameter of {fed[mapped].split('.')[0]} instead")
            system.set_parameter(mapped, value)
            origins[mapped] = source
    initial = _estimator_initial(system, scenario, origins)
    seeds = assign_seeds(system, scenario.seed, [_map_name(n, mappings) for n in scenario.seed_parameters])
    # a seed parameter given its own value (scenario parameters, --set, a campaign's --vary) keeps it
    seeds = {name: value for name, value in seeds.items() if origins.get(name) not in ("scenario", "--set")}
    for name, value in seeds.items():
        system.set_parameter(name, value)
        origins[name] = "seed" if name == primary_seed(seeds) else "seed (derived)"
    options = SimulationOptions(stop_time=scenario.stop_time, start_time=scenario.start_time, step=scenario.step,
                                algorithm=scenario.algorithm,
                                order=tuple(order) if (order and scenario.algorithm == "gauss-seidel") else None,
                                record_every=scenario.record_every, max_rows=scenario.max_rows)
    return ResolvedSystem(system, options, seeds, origins, initial, folders)


def _estimator_initial(system: System, scenario: Scenario, origins: dict) -> Optional[dict]:
    """Apply ``estimator_initial`` to our loop's estimator; what was used (None outside our loop)."""
    if not is_reference_loop(system):
        return None
    est_vars = system.info("estimator").variables
    plant_vars = system.info("plant").variables
    if not all(a in est_vars for a in _ANGLES0):
        return None  # a swapped estimator without these parameters
    given = any(origins.get(f"estimator.{a}") in ("scenario", "--set") for a in _ANGLES0)
    source = scenario.estimator_initial
    if source == "auto":
        source = "given" if given else "plant"
    if source == "plant":
        if not all(a in plant_vars for a in _ANGLES0):
            raise ScenarioError("estimator_initial = \"plant\" but the plant has no phi0, theta0, psi0 parameters; "
                                "set estimator_initial = \"given\" and the estimator's phi0 theta0 psi0")
        for a in _ANGLES0:
            system.set_parameter(f"estimator.{a}", parameter_value(system, f"plant.{a}", 0.0))
            origins[f"estimator.{a}"] = "estimator_initial = plant"
    return {"source": source, "euler_rad": [parameter_value(system, f"estimator.{a}", 0.0) for a in _ANGLES0]}


def build_system(scenario: Scenario, fmu_dir: Optional[Path] = None) -> tuple[System, SimulationOptions]:
    """The scenario's system and options (see :func:`resolve_system`, which also says where values came from)."""
    resolved = resolve_system(scenario, fmu_dir)
    return resolved.system, resolved.options


def scenario_from_ssp(path: Path) -> Scenario:
    """A scenario that runs an SSP file as it is: its default experiment, step, algorithm and order.

    Raises
    ------
    ScenarioError
        If the SSP states no stop time or step (give them with ``--stop-time``/``--step``
        after loading, or write a scenario file).
    """
    from .ssp import read_ssp

    from .archives import remove_folder

    path = Path(path).resolve()
    content = read_ssp(path)
    if not path.is_dir():
        remove_folder(content.folder)  # only the experiment is needed here; the run reads the SSP again
    opts = content.options
    fields: dict = {"name": path.stem, "description": f"the system of {path.name}", "system": str(path),
                    "base_dir": path.parent, "outputs": ["*"]}
    if opts is not None:
        fields.update(start_time=opts.start_time, stop_time=opts.stop_time, step=opts.step,
                      algorithm=opts.algorithm, order=list(opts.order) if opts.order else None)
    else:
        de = content.system.default_experiment
        for key, name in (("start_time", "start_time"), ("stop_time", "stop_time"), ("step", "step")):
            if key in de:
                fields[name] = de[key]
    return Scenario(**fields)


def _controller_record(system: System, k_p: float, k_d: float, k_db: float, w_lim: float) -> dict:
    """The loop's controller figures for summary.json, and where they come from: the controller FMU's own
    parameters, or (a controller of another kind, without them) the built-in law's defaults, which are then
    only the dead band the metrics are counted against."""
    info = system.info("controller")
    missing = [n for n in ("k_p", "k_d", "k_db") if n not in info.variables]
    record = {"k_p": k_p, "k_d": k_d, "k_db": k_db, "w_lim": w_lim, "k_db_deg": math.degrees(k_db),
              "w_lim_deg_s": math.degrees(w_lim), "model": info.model_name}
    record["values_from"] = ("the controller FMU's parameters" if not missing else
                             f"the built-in law's defaults: {info.model_name} has no {', '.join(missing)} (these "
                             "values are only the dead band the metrics count against, not the controller's)")
    return record


def is_reference_loop(system: System) -> bool:
    """Whether the system is our loop (estimator, controller, plant: ours or swapped), so its
    loop figures of merit apply; any other system gets the generic summary."""
    return all(name in system.components for name in LOOP_COMPONENTS)


def parameter_value(system: System, name: str, default: float) -> float:
    """A Real parameter's effective value: the override set on the system, else the FMU's start value.

    ``default`` when the component or the variable is missing (a replacement may lack it)."""
    comp, _, var = name.partition(".")
    if comp not in system.components:
        return default
    params = system.components[comp].parameters
    if var in params:
        return float(params[var])
    try:
        start = system.variable(name).start
    except CosimError:
        return default
    return float(start) if start is not None else default


def _start_value(system: System, name: str) -> Any:
    """A parameter's effective start value as set or declared (None if the FMU lacks it)."""
    comp, _, var = name.partition(".")
    params = system.components[comp].parameters
    if var in params:
        return params[var]
    try:
        return system.variable(name).start
    except CosimError:
        return None


def json_ready(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None, for strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    return obj


def run_scenario(scenario: Union[Scenario, str, os.PathLike], out_dir: Path, fmu_dir: Optional[Path] = None,
                 progress: Optional[Callable[[int, int, float], None]] = None, plots: bool = True,
                 isolate: Union[str, Sequence[str], None] = None, step_timeout: Optional[float] = None,
                 on_hang: Optional[Callable[[CosimError], None]] = None, results_format: str = "csv",
                 keep_rows: bool = True, writer_process: bool = False) -> RunOutcome:
    """Run a scenario and write ``results.csv`` (or ``.parquet``), ``summary.json`` and plots into ``out_dir``.

    The summary's figures and the plots are computed from the rows as the run goes
    (:class:`~orchestrator.summary.LoopSummary`, :class:`~orchestrator.plots.PlotData`), so
    with ``keep_rows`` false memory does not grow with the length of the run.

    Parameters
    ----------
    scenario : Scenario or path
        A scenario, or a scenario file (read with :func:`~orchestrator.scenario.load_scenario`).
    out_dir : Path
    fmu_dir : Path, optional
        Build folder of our FMUs (default :func:`fmus.build.default_build_dir`).
    progress : callable, optional
        ``progress(k, n_steps, t_k)`` after every recorded row.
    plots : bool
        Write the PNG plots.
    isolate : str or sequence of str, optional
        Components whose FMU runs in a worker process of its own: names, ``"all"`` or
        ``"default"`` (:func:`orchestrator.isolation.apply_isolation`; docs/isolation.md).
    step_timeout : float, optional
        Seconds a call of an FMU may take (:class:`~orchestrator.execution.SimulationOptions`).
    on_hang : callable, optional
        Called with the :class:`~orchestrator.errors.StepTimeoutError` when an in-process
        FMU's step has not returned within ``step_timeout``, after the rows so far and a
        ``summary.json`` saying so are written (from a watchdog thread: the command line
        ends the process there).
    results_format : str
        ``"csv"`` (``results.csv``) or ``"parquet"`` (``results.parquet``); the other
        format's file left by an earlier run in ``out_dir`` is removed.
    keep_rows : bool
        Keep the rows in ``outcome.result.data`` (False: they are only in the results file).
    writer_process : bool
        Format the CSV in a process of its own (:func:`~orchestrator.execution.simulate`).

    Returns
    -------
    RunOutcome
        Its ``error`` is set (and nothing raised) when the simulation itself failed;
        errors building the system are raised.
    """
    from .results import result_file_name

    if isinstance(scenario, (str, os.PathLike)):  # a scenario file's path: read it
        from .scenario import load_scenario

        scenario = load_scenario(Path(scenario))
    elif not isinstance(scenario, Scenario):
        raise TypeError(f"run_scenario needs a Scenario (orchestrator.scenario.load_scenario) or a scenario file's "
                        f"path, not {type(scenario).__name__}")
    else:
        scenario.validate()  # one made in Python: its types and ranges, as a file's are checked when read
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ScenarioError(f"the output folder {out_dir} is a file; name a folder")
    result_file_name(results_format)  # refused before anything is written
    out_dir.mkdir(parents=True, exist_ok=True)
    with folder_lock(out_dir):
        resolved = resolve_system(scenario, fmu_dir)
        try:
            return _run_resolved(scenario, resolved, out_dir, progress, plots, isolate, step_timeout, on_hang,
                                 results_format, keep_rows, writer_process)
        finally:
            resolved.cleanup()


class FolderInUseError(ScenarioError):
    """An output folder that another run is writing."""


@contextlib.contextmanager
def folder_lock(out_dir: Path):
    """Hold ``out_dir/.airbearing.lock`` for the run: a second run into the same folder is refused
    (the lock is the operating system's, released however the holder ends, SIGKILL included)."""
    from .locks import LockHeld, exclusive

    try:
        with exclusive(Path(out_dir) / ".airbearing.lock"):
            yield
    except LockHeld as exc:
        raise FolderInUseError(f"output folder {out_dir} is in use by another run ({exc.holder}); wait for it or "
                               "choose another --out") from None


class _Extent:
    """A sink that counts the rows and keeps the last time: how far a run that stopped got."""

    def __init__(self) -> None:
        self.rows, self.last_time = 0, None

    def add(self, columns) -> None:
        t = columns["time"]
        if len(t):
            self.rows += len(t)
            self.last_time = float(t[-1])


class _Renamed:
    """A sink that hands its sinks the columns under our interface's names (undoing name mappings)."""

    def __init__(self, inverse: dict, sinks: list) -> None:
        self.inverse, self.sinks = inverse, sinks

    def add(self, columns) -> None:
        if self.inverse:
            columns = {self.inverse.get(k, k): v for k, v in columns.items()}
        for sink in self.sinks:
            sink.add(columns)


def _run_resolved(scenario, resolved, out_dir, progress, plots, isolate, step_timeout, on_hang,
                  results_format, keep_rows, writer_process) -> RunOutcome:
    from .isolation import apply_isolation
    from .plots import PlotData, plot_generic, plot_loop
    from .results import RESULT_FORMATS, result_file_name
    from .summary import GenericSummary, LoopSummary

    system, options = resolved.system, resolved.options
    isolated = apply_isolation(system, isolate)
    if step_timeout is not None:
        options = _replace(options, step_timeout=float(step_timeout))
    mappings = _mapping_tables(scenario)
    outputs = scenario_outputs(scenario, mappings)
    csv_path = out_dir / result_file_name(results_format)
    for other in RESULT_FORMATS:  # the folder holds one run: no results file of an earlier run beside ours
        if (out_dir / result_file_name(other)).is_file():  # (ours too: a run that fails early writes none)
            (out_dir / result_file_name(other)).unlink()
    loop = is_reference_loop(system)
    from fmus.controller.law import (DEFAULT_J_MAX, DEFAULT_K_D, DEFAULT_K_DB, DEFAULT_K_P, DEFAULT_T_Q,
                                     automatic_rate_limit)

    k_db = parameter_value(system, "controller.k_db", DEFAULT_K_DB)
    k_p = parameter_value(system, "controller.k_p", DEFAULT_K_P)
    k_d = parameter_value(system, "controller.k_d", DEFAULT_K_D)
    w_lim = parameter_value(system, "controller.w_lim", 0.0)
    if w_lim == 0.0:
        w_lim = automatic_rate_limit(parameter_value(system, "controller.T_q", DEFAULT_T_Q),
                                     parameter_value(system, "controller.J_max", DEFAULT_J_MAX))
    summary: dict = {
        "scenario": scenario.name,
        "description": scenario.description,
        "system": scenario.system,
        # an SSP's FMUs run from a temporary folder: the file itself is what a later analysis can open again
        "system_file": (str(Path(scenario.resolve(scenario.system)).resolve())
                        if scenario.system != "reference" else None),
        "components": {n: {"fmu": str(c.path), "model": system.info(n).model_name, "guid": system.info(n).guid}
                       for n, c in system.components.items()},
        "replaced": dict(scenario.replace),
        "converted": list(scenario.convert),  # connections that convert their source's type (scenario convert)
        "mapping": {name: {"file": str(scenario.resolve(path)), "variables": mappings[name]}
                    for name, path in scenario.mapping.items()},
        "algorithm": options.algorithm,
        "order": list(options.order) if options.order else None,
        "step_s": options.step,
        "stop_time_s": options.stop_time,
        "seed": scenario.seed,
        "seeds": dict(resolved.seeds),
        "estimator_initial_attitude": (None if resolved.estimator_initial is None else
                                       {"source": resolved.estimator_initial["source"],
                                        "euler_deg": [math.degrees(v) for v in resolved.estimator_initial["euler_rad"]]}),
        "steady_after_s": scenario.steady_after,
        "kind": "reference loop" if loop else "generic system",
        "estimator": {k: _start_value(system, f"estimator.{k}")
                      for k in ("variant", "measurement", "tuning", "q_noise")} if loop else None,
        "controller": _controller_record(system, k_p, k_d, k_db, w_lim) if loop else None,
        "parameters": {f"{n}.{var}": value for n, c in system.components.items()
                       for var, value in c.parameters.items()},
        "isolated": isolated,
        "step_timeout_s": options.step_timeout,
        "versions": versions(),
        "results_file": csv_path.name,
        "results_format": results_format,
    }
    results_csv = str(csv_path) if results_format == "csv" else None
    inverse = {theirs: ours for ours, theirs in name_mappings(scenario, mappings).items()}
    figures = LoopSummary(k_db, after=scenario.steady_after) if loop else GenericSummary()
    plot_data = PlotData(options.start_time, options.stop_time, loop=loop) if plots else None
    extent = _Extent()
    sinks = [extent, _Renamed(inverse, [figures] + ([plot_data] if plot_data is not None else []))]
    start = time.perf_counter()

    def hung(exc: CosimError) -> None:
        # from the watchdog thread, while the loop is stuck in C: the summary now, then the caller
        summary.update(status="failed", error=str(exc), error_component=exc.component, error_variable=None,
                       error_time_s=exc.time, wall_time_s=time.perf_counter() - start,
                       results_csv=results_csv, plots=[])
        (out_dir / "summary.json").write_text(json.dumps(json_ready(summary), indent=2) + "\n")
        if on_hang is not None:
            on_hang(exc)

    result = None
    error = None
    try:
        result = simulate(system, options, outputs=outputs, observer=progress, csv_path=csv_path, on_hang=hung,
                          sinks=sinks, keep_rows=keep_rows, writer_process=writer_process)
    except CosimError as exc:
        error = exc
    except KeyboardInterrupt as exc:  # Ctrl-C or a stop request: the rows so far are on disk; say so
        figures.close()
        summary.update(status="interrupted", error=str(exc) or "interrupted", results_csv=results_csv,
                       rows=extent.rows, last_time_s=extent.last_time, wall_time_s=time.perf_counter() - start,
                       plots=[])
        (out_dir / "summary.json").write_text(json.dumps(json_ready(summary), indent=2) + "\n")
        raise
    wall = time.perf_counter() - start
    summary["wall_time_s"] = wall
    made: list = []
    if result is not None:
        summary["status"] = "ok"
        summary["order"] = list(result.order)
        summary["rows"] = result.rows
        summary["end_time_s"] = result.end_time
        summary["terminated_by"] = result.terminated_by
        summary["real_time_factor"] = (result.end_time - options.start_time) / wall if wall > 0 else None
        title = f"{scenario.name} ({options.algorithm}, " + (f"seed {scenario.seed})" if scenario.seed is not None
                                                              else "no seed)")
        summary["metrics"] = figures.result()
        if plot_data is not None:
            made = (plot_loop(plot_data, out_dir, k_p=k_p, k_d=k_d, dead_band=k_db, w_lim=w_lim, title=title) if loop
                    else plot_generic(plot_data, out_dir, title=title, units=result.units))
    else:
        figures.close()
        summary["status"] = "failed"
        summary["error"] = str(error)
        summary["error_component"] = getattr(error, "component", None)
        summary["error_variable"] = getattr(error, "variable", None)
        summary["error_time_s"] = getattr(error, "time", None)
        summary["rows"] = extent.rows
        summary["last_time_s"] = extent.last_time
    summary["results_csv"] = results_csv
    summary["plots"] = [p.name for p in made]
    (out_dir / "summary.json").write_text(json.dumps(json_ready(summary), indent=2) + "\n")
    return RunOutcome(result, summary, out_dir, made, error, wall)
