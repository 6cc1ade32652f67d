"""The ``airbearing`` command: build and check FMUs, run co-simulations, analyse, regress, campaign.

Each subcommand is one small function returning an exit code. Errors a person can act
on (a missing FMU, a misspelt variable, a bad parameter, a failed step) are printed as
one line ``airbearing: error: ...`` with exit code 1; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from pathlib import Path
from typing import Callable, Optional, Sequence

from fmus.errors import AirbearingError

__all__ = ["main", "run"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class UsageError(AirbearingError, ValueError):
    """The command line itself is wrong (a malformed option, or an option's value that is not allowed on its
    own: a negative timeout, an unknown preset): exit status 2, as argparse's for a bad choice. A file the
    command line names that cannot be used, or input whose content is wrong, is an :class:`InputError` (1)."""


class InputError(AirbearingError, ValueError):
    """An input that cannot be used: a missing or unreadable file, a bad value (exit status 1)."""


def _progress_bar(total: int, label: str, unit: str = "step") -> tuple[Callable[[int, int, float], None],
                                                                         Callable[[], None]]:
    """A progress callback that shows a bar only for runs longer than a second."""
    from tqdm import tqdm

    bar = tqdm(total=total, delay=1.0, unit=unit, desc=label, file=sys.stderr, leave=False)

    def update(k: int, n: int, t: float) -> None:  # noqa: ARG001
        bar.update(k + 1 - bar.n)

    return update, bar.close


def _parse_pairs(items: Optional[Sequence[str]], what: str) -> dict[str, str]:
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise UsageError(f"{what} {item!r} must be written NAME=VALUE")
        out[name.strip()] = value.strip()
    return out


def _load(args) -> "Scenario":  # noqa: F821
    from .scenario import default_scenario_path, load_scenario, parse_quantity

    path = Path(args.scenario) if args.scenario else default_scenario_path("FKEq")
    if path.suffix.lower() == ".ssp":
        from .experiment import scenario_from_ssp

        if not path.exists():
            raise InputError(f"SSP file {path} does not exist")
        scenario = scenario_from_ssp(path)
    else:
        scenario = load_scenario(path)
    replace = dict(scenario.replace)
    replace.update({k: str(Path(v).resolve()) for k, v in _parse_pairs(args.replace, "--replace").items()})
    mapping = dict(scenario.mapping)
    mapping.update({k: str(Path(v).resolve()) for k, v in _parse_pairs(args.mapping, "--mapping").items()})
    parameters = dict(scenario.cli_parameters)
    for name, value in _parse_pairs(args.set, "--set").items():
        comp, dot, var = name.partition(".")
        if not (dot and comp and var):
            raise UsageError(f"--set {name}={value}: the name must be component.variable (e.g. plant.{name or 'psi0'})")
        parsed = parse_quantity(value)
        if isinstance(parsed, str):
            try:
                parsed = float(parsed) if any(c in parsed for c in ".eE") or not parsed.lstrip("+-").isdigit() \
                    else int(parsed)
            except ValueError:
                pass  # a String parameter
        parameters[name] = parsed
    algorithm = args.algorithm
    if algorithm is not None:
        algorithm = {"gs": "gauss-seidel", "gauss_seidel": "gauss-seidel"}.get(algorithm, algorithm)
    scenario = scenario.with_overrides(stop_time=args.stop_time, step=args.step, seed=args.seed,
                                       record_every=getattr(args, "record_every", None),
                                       max_rows=getattr(args, "max_rows", None),
                                       algorithm=algorithm, replace=replace, mapping=mapping,
                                       cli_parameters=parameters,
                                       order=args.order.split(",") if args.order else None)
    scenario.validate()
    return scenario


def cmd_build(args) -> int:
    from fmus.build import ensure_built

    paths = ensure_built(_out_folder(args.out) if args.out is not None else None, force=args.force)
    for name, path in paths.items():
        print(f"{name}: {path}")
    return EXIT_OK


def cmd_validate(args) -> int:
    from fmpy.validation import validate_fmu

    from .model_description import load_fmu_info

    path = Path(args.fmu)
    _require_fmu_file(path)
    load_fmu_info(path, component=path.name)  # a file that is no FMU is one line, not fmpy's traceback
    problems = validate_fmu(str(path))
    if problems:
        for p in problems:
            print(f"{path}: {p}")
        print(f"airbearing: error: {path}: fmpy validate found {len(problems)} problem{'s' if len(problems) > 1 else ''}"
              " (above)", file=sys.stderr)
        return EXIT_FAILED
    print(f"{path}: no problems found")
    return EXIT_OK


class _StopRequests:
    """SIGINT and SIGTERM ask the run to stop at the next communication step (never inside an FMU,
    where a KeyboardInterrupt would surface as that FMU failing); a second Ctrl-C stops at once."""

    def __init__(self) -> None:
        self.signal: Optional[int] = None
        self._old: dict = {}

    def __enter__(self) -> "_StopRequests":
        import signal

        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave the handlers alone
                pass
        return self

    def _handle(self, signum, frame) -> None:  # noqa: ARG002
        import signal

        if self.signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt("interrupted (Ctrl-C twice)")
        self.signal = signum

    def check(self) -> None:
        import signal

        if self.signal is not None:
            name = "Ctrl-C" if self.signal == signal.SIGINT else signal.Signals(self.signal).name
            raise KeyboardInterrupt(f"stopped by {name}")

    def __exit__(self, *exc) -> None:
        import signal

        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def cmd_simulate(args) -> int:
    from .experiment import run_scenario

    scenario = _load(args)
    out = _out_folder(args.out or Path(f"out/{scenario.name}"))
    if args.step_timeout is not None and not (args.step_timeout > 0 and math.isfinite(args.step_timeout)):
        raise UsageError(f"--step-timeout {args.step_timeout!r} must be a positive number of seconds")
    steps = (scenario.stop_time - scenario.start_time) / scenario.step
    n_steps = int(round(steps)) if math.isfinite(steps) and steps < 2**53 else 0  # (refused when the run is built)
    update, close = _progress_bar(n_steps + 1, scenario.name)
    results = out / f"results.{args.format}"

    def hung(error) -> None:
        # an in-process FMU stuck in its step cannot be interrupted: the rows so far and the
        # summary are written (by run_scenario); say so and end the process here
        print(f"\nairbearing: error: {error}", file=sys.stderr)
        kept = (f"the rows done so far are in {results}" if args.format == "csv" else
                f"{results} cannot be read (not closed; --format csv keeps the rows of a run that may hang)")
        print(f"airbearing: {kept}; summary in {out / 'summary.json'}", file=sys.stderr, flush=True)
        from .archives import remove_all_folders

        remove_all_folders()  # the stuck FMU keeps its library mapped; its extracted files can go
        os._exit(EXIT_FAILED)

    with _StopRequests() as stops:
        def progress(k: int, n: int, t: float) -> None:
            stops.check()
            update(k, n, t)

        try:
            outcome = run_scenario(scenario, out, fmu_dir=args.fmu_dir, progress=progress, plots=not args.no_plots,
                                   isolate=args.isolate, step_timeout=args.step_timeout, on_hang=hung,
                                   results_format=args.format, keep_rows=False, writer_process=True)
        except KeyboardInterrupt as exc:
            print(f"airbearing: {exc or 'interrupted'}; the rows done so far are in {results}, the summary "
                  f"in {out / 'summary.json'}", file=sys.stderr)
            return 143 if "SIGTERM" in str(exc) else 130
        finally:
            close()
    s = outcome.summary
    if outcome.error is not None:
        print(f"airbearing: error: {outcome.error}", file=sys.stderr)
        done = (outcome.summary or {}).get("rows")
        rows = (f"the rows done so far are in {results}" if results.is_file() and done != 0 else
                "no row was computed (the run failed before its first step)")
        print(f"airbearing: {rows}; summary in {out / 'summary.json'}", file=sys.stderr)
        return EXIT_FAILED
    _print_summary(s)
    print(f"results: {results}\nsummary: {out / 'summary.json'}\nplots:   "
          + (", ".join(str(out / p) for p in s["plots"]) or ("none (--no-plots)" if args.no_plots else "none")))
    return EXIT_OK


def _fmt(values, digits: int = 3) -> str:
    if values is None:
        return "-"
    if isinstance(values, (int, float)):
        return f"{values:.{digits}f}"
    return "(" + ", ".join("-" if v is None else f"{v:.{digits}f}" for v in values) + ")"


def _seed_text(s: dict) -> str:
    """The run's seed as used: unused when every seed parameter had a value of its own (``--set``)."""
    if s["seed"] is None or s.get("seeds"):
        return f"seed {s['seed']}"
    own = [f"{k} = {v}" for k, v in (s.get("parameters") or {}).items() if k.rsplit(".", 1)[-1] == "seed"]
    return f"seed {s['seed']} unused ({', '.join(own) or 'no seed parameter'} given its own value)"


def _print_summary(s: dict) -> None:
    m = s.get("metrics", {})
    est = s.get("estimator") or {}
    print(f"scenario {s['scenario']}: {s['algorithm']} order {s.get('order')}, step {s['step_s']} s, "
          f"stop {s['stop_time_s']} s, {_seed_text(s)}")
    if s.get("terminated_by"):
        print(f"ended at t = {s['end_time_s']:.6g} s by {s['terminated_by']} (the FMU terminated the simulation)")
    if s.get("kind") == "generic system":
        for name, v in m.get("signals", {}).items():
            if "min" in v:
                print(f"  {name}: last {v['last']:.6g}, min {v['min']:.6g}, max {v['max']:.6g}")
            else:
                print(f"  {name}: last {v['last']!r}")
        rtf = s.get("real_time_factor")
        print(f"wall time {s['wall_time_s']:.2f} s" + (f" ({rtf:.0f} x real time)" if rtf else ""))
        return
    if est:
        print(f"estimator: {est}")
    ctrl = s.get("controller") or {}
    own = str(ctrl.get("values_from", "")).startswith("the controller FMU")
    print(f"dead band ({m.get('dead_band_deg', math.nan):.2f} deg"
          + ("" if own or not ctrl else f", the built-in law's default: {ctrl.get('model')} has none") + "): "
          "all axes first inside at "
          f"{_fmt(m.get('dead_band_entry_s'), 2)} s; inside to the end from {_fmt(m.get('settling_time_s'), 2)} s "
          f"(per axis {_fmt(m.get('settling_time_per_axis_s'), 2)}); largest error after "
          f"{m.get('steady_state_from_s')} s {_fmt(m.get('max_abs_error_after_deg'))} deg")
    res = m.get("residuals_after")
    if res:
        print(f"residuals after {m['steady_state_from_s']} s [deg]: mean {_fmt(res['mean_deg'])}, "
              f"sigma {_fmt(res['sigma_deg'])}")
    e = m.get("estimation_error")
    if e:
        print(f"estimation error after {m['steady_state_from_s']} s [deg]: mean {_fmt(e['mean_after_deg'])}, "
              f"sigma {_fmt(e['sigma_after_deg'])}")
    if "final_variance_rad2" in m:
        print("final covariance diagonal (Euler angles) [rad^2]: ("
              + ", ".join(f"{v:.2e}" for v in m["final_variance_rad2"]) + ")")
    print(f"final error [deg]: {_fmt(m.get('final_error_deg'))}; valve firings {m.get('valve_firings')}; "
          f"valve-open time [s] {_fmt(m.get('valve_open_time_s'), 2)}")
    rtf = s.get("real_time_factor")
    print(f"wall time {s['wall_time_s']:.2f} s" + (f" ({rtf:.0f} x real time)" if rtf else ""))


def _require_fmu_file(path: Path) -> None:
    if path.is_dir():
        raise InputError(f"{path} is a folder; give an .fmu file")
    if not path.is_file():
        raise InputError(f"FMU file {path} does not exist")


def _output_file(path: Path, what: str, example: str) -> Path:
    """A file to write, its folder made if missing; one line naming the fix when it is a folder
    or its folder cannot be made (a path under a file, no permission)."""
    if path.is_dir():
        raise InputError(f"{what} {path} is a folder; give the file to write, e.g. {path / example}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{what} {path}: cannot make its folder {path.parent} ({exc.strerror}); "
                         "give a path in a folder you can write") from None
    return path


def cmd_export_ssp(args) -> int:
    from .experiment import build_system
    from .ssp import write_ssp

    if Path(args.output).suffix.lower() in (".toml", ".ssd"):  # the arguments swapped: do not write over a scenario
        raise InputError(f"the SSP file to write, {args.output}, is a {Path(args.output).suffix} file: the output "
                         "comes first (airbearing export-ssp OUT.ssp [SCENARIO.toml])")
    out = Path(args.output)
    if out.is_file() and out.suffix.lower() != ".ssp":  # a results CSV, an FMU, a note: never written over
        raise InputError(f"{out} exists and is not an SSP file ({out.suffix or 'no suffix'}); export-ssp writes "
                         f"over .ssp files only: name a .ssp file, e.g. {out.with_suffix('.ssp')}")
    scenario = _load(args)
    system, options = build_system(scenario, args.fmu_dir)
    if options.order:  # an order the run would refuse is not written into the file
        from .ordering import check_order

        check_order(system, options.order)
    output = _output_file(Path(args.output), "the SSP file", scenario.name + ".ssp")
    path = write_ssp(system, output, options, name=scenario.name)
    print(f"wrote {path} ({', '.join(system.components)}; {len(system.connections)} connections)")
    return EXIT_OK


def cmd_analyse(args) -> int:
    from .analysis import analyse
    from .analysis.report import headline_lines, law_lines

    source = Path(args.source) if args.source else None
    if source is not None and source.suffix == ".toml":
        # a scenario: run it first, noise-free analysis on its own results
        from .experiment import run_scenario
        from .scenario import load_scenario

        scenario = load_scenario(source)
        run_dir = Path(args.out or f"out/{scenario.name}-analysis") / "run"
        outcome = run_scenario(scenario, run_dir)
        if outcome.error is not None:
            raise outcome.error
        source = run_dir
    if source is not None and not source.exists():
        raise InputError(f"{source} does not exist (give a results folder, a results CSV or a scenario TOML)")
    if args.ssp is not None and Path(args.ssp).is_dir():
        raise InputError(f"--ssp {args.ssp} is a folder; give the .ssp file of the run's system")
    if args.ssp is not None and not Path(args.ssp).is_file():
        raise InputError(f"--ssp: SSP file {args.ssp} does not exist")
    if args.out:
        out = Path(args.out)
    elif source is None:
        out = Path("out/analysis")
    elif source.is_dir():
        out = source / "analysis"
    else:
        out = source.parent / f"{source.stem}-analysis"
    report = analyse(source, out, ssp=args.ssp, algorithm=args.algorithm, probe=not args.no_probe,
                     reference=not args.no_reference)
    for line in headline_lines(report) + law_lines(report):
        print(line)
    print(f"wrote {out / 'analysis.json'}, {out / 'analysis.md'} and {len(report.get('figures', []))} plots in {out}")
    return EXIT_OK


def cmd_docs(args) -> int:
    from fmus.build import ensure_built

    from .docs import readme_tables, update_readme

    readme = Path(args.file)
    if not readme.is_file():
        raise InputError(f"--file {readme} is {'a folder' if readme.is_dir() else 'missing'}; give the page that holds "
                         "the interface blocks (default docs/interface.md)")
    text = update_readme(readme, readme_tables(ensure_built(args.fmu_dir)))
    if args.check:
        if text != readme.read_text():
            print(f"{readme}: the interface tables differ from the FMUs; run 'airbearing docs'")
            return EXIT_FAILED
        print(f"{readme}: interface tables are current")
        return EXIT_OK
    readme.write_text(text)
    print(f"{readme}: interface tables rewritten from the FMUs' model descriptions")
    return EXIT_OK


def cmd_regress(args) -> int:
    from .regress import CaseFileError, RegressInterrupted, junit_file_error, junit_xml, regress, select_cases

    if args.junit_xml is not None:
        _output_file(args.junit_xml, "--junit-xml", "regress.xml")
    try:
        cases = select_cases(args.path, baseline_dir=args.baselines)
    except CaseFileError as exc:  # no case runs: the report says so (an earlier one would show its results)
        if args.junit_xml is not None:
            import re

            named = re.match(r"case file (.+?): ", str(exc))
            args.junit_xml.write_text(junit_file_error(named.group(1) if named else "case files", str(exc)))
        raise
    if args.step_timeout is not None and not (args.step_timeout > 0 and math.isfinite(args.step_timeout)):
        raise UsageError(f"--step-timeout {args.step_timeout!r} must be a positive number of seconds")
    if args.isolate is not None and not args.isolate.strip(" ,"):
        raise UsageError("--isolate names no component: give NAME,..., all or default")
    stopped = None

    def hung(case, error, done) -> None:
        # an in-process FMU stuck in its step cannot be interrupted: report what is done, then end here
        from .regress import CaseReport

        reports_so_far = done + [CaseReport(case, error=f"the run failed: {error}")]
        if args.junit_xml is not None:
            args.junit_xml.write_text(junit_xml(reports_so_far))
        _print_regress(reports_so_far, args)
        print(f"airbearing: error: case {case.name}: {error}; regress ends here (with --isolate that FMU's "
              "process is ended instead, and the other cases run)", file=sys.stderr, flush=True)
        sys.stdout.flush()
        from .archives import remove_all_folders

        remove_all_folders()
        os._exit(EXIT_FAILED)

    with _StopRequests() as stops:  # Ctrl-C stops a case between two steps, never inside an FMU
        def progress(k: int, n: int, t: float) -> None:
            if stops.signal is not None:
                stops.check()

        try:
            reports = regress(cases, update=args.update, fmu_dir=args.fmu_dir,
                              log=lambda line: print(line, file=sys.stderr), progress=progress,
                              isolate=args.isolate, step_timeout=args.step_timeout, on_hang=hung)
        except RegressInterrupted as exc:
            reports, stopped = exc.reports, exc
    if args.junit_xml is not None:
        try:
            args.junit_xml.write_text(junit_xml(reports))
        except OSError as exc:
            raise InputError(f"--junit-xml {args.junit_xml}: cannot write the report ({exc.strerror})") from None
    if stopped is not None:
        if args.update:
            _print_updates(reports)
        else:
            _print_regress(reports, args)
        print(f"airbearing: {stopped}: regress stopped in case {reports[-1].case.name}; {stopped.not_run} case(s) "
              "not run" + (f"; the report of the cases done is in {args.junit_xml}" if args.junit_xml else ""),
              file=sys.stderr)
        return 143 if "SIGTERM" in str(stopped) else 130
    if args.update:
        _print_updates(reports)
        failed = [r.case.name for r in reports if r.error is not None]
        print(f"regress: baselines written for {len(reports) - len(failed)} case(s)"
              + (f"; FAILED: {', '.join(failed)}" if failed else ""))
        return EXIT_FAILED if failed else EXIT_OK
    _print_regress(reports, args)
    checks = sum(len(r.checks) for r in reports)
    failed = [r.case.name for r in reports if not r.passed]
    print(f"regress: {len(reports)} case(s), {checks} checks, "
          + (f"FAILED: {', '.join(failed)}" if failed else "all passed"))
    return EXIT_FAILED if failed else EXIT_OK


def _print_updates(reports) -> None:
    for rep in reports:
        if rep.error is not None:
            print(f"{rep.case.name}: baseline kept: {rep.error}")
            continue
        print(f"{rep.case.name}: " + (f"{len(rep.changed)} change(s) in {rep.case.baseline_paths[0].parent}"
                                      if rep.changed else "unchanged"))
        for line in rep.changed:
            print(f"  {line}")


def _print_regress(reports, args) -> None:
    from .regress import failure_lines, format_table

    if args.table:
        print(format_table(reports))
    for rep in reports:
        lines = failure_lines(rep)
        print(("FAIL " if lines else "pass ") + f"{rep.case.name} ({len(rep.checks)} checks, "
              f"{rep.wall_time_s:.1f} s)")
        for line in lines:
            print(f"  {line}")


def cmd_campaign(args) -> int:
    from tqdm import tqdm

    from .campaign import make_design, parse_vary, run_campaign
    from .campaign.design import MAX_RUNS

    scenario = _load(args)  # the same run options, parsed the same way, as simulate's
    max_runs = MAX_RUNS if args.max_runs is None else args.max_runs
    if max_runs < 1:
        raise UsageError(f"--max-runs {max_runs} must be a whole number >= 1")
    variations = [parse_vary(s, max_points=max_runs) for s in args.vary or ()]
    design = make_design(scenario, variations, runs=args.runs, grid=args.grid, campaign_seed=args.campaign_seed,
                         max_runs=max_runs)
    if len(design) > 1 and not variations:  # a run is fixed by its seed and parameters: the same run N times
        raise InputError(f"the campaign's {len(design)} runs would be identical: nothing varies between them (no "
                         "--vary); add --vary seed for as many noise realisations (run i gets seed base + i), or "
                         "another --vary, or --runs 1")
    out = Path(args.out or f"out/campaign-{scenario.name}")
    trajectories = None
    if args.keep_trajectories is not None:
        trajectories = args.keep_trajectories or str(out / "trajectories")
        local = Path(trajectories) if "://" not in trajectories else None
        if local is not None and local.exists() and not local.is_dir():
            raise InputError(f"--keep-trajectories {local} is a file; it names the folder (or URL) the runs' "
                             "trajectories are written into")
    bar = tqdm(total=len(design), unit="run", desc=scenario.name, file=sys.stderr, delay=1.0)
    failed = [0]

    def progress(done: int, total: int, row: dict) -> None:  # noqa: ARG001
        failed[0] += row["status"] != "ok"
        bar.set_postfix_str(f"{failed[0]} failed" if failed[0] else "", refresh=False)
        bar.update(done - bar.n)

    try:
        result = run_campaign(scenario, design, out, workers=args.workers, scheduler=args.scheduler,
                              fmu_dir=args.fmu_dir, stop_time=None, reuse=not args.no_reuse,
                              plots=not args.no_plots, variations=variations, progress=progress,
                              resume=args.resume, trajectories=trajectories)
    finally:
        bar.close()
    s = result.summary
    ex = s["execution"]
    rate = f", {ex['runs_per_second']:.2f} runs/s" if ex["runs_per_second"] else ""
    kept = f" ({ex['kept_from_journal']} kept from the journal)" if ex["kept_from_journal"] else ""
    print(f"campaign {s['scenario']}: {result.runs} runs{kept}, {result.ok} ok, {result.failed} failed; "
          f"{ex['workers']} worker thread(s), {ex['wall_time_s']:.1f} s{rate}")
    for col in ("settling_time_s", "valve_open_time_s", "est_error_rms_deg"):
        st = s["statistics"][col]
        if st.get("n"):
            print(f"  {col}: mean {st['mean']:.4g}, p5 {st['p5']:.4g}, p50 {st['p50']:.4g}, p95 {st['p95']:.4g} "
                  f"(n = {st['n']})")
    for f in result.failures[:5]:
        print(f"  run {f['run']} failed: {f['error']}")
    if result.failed > 5:
        print(f"  ... and {result.failed - 5} more failures (campaign.json)")
    print(f"table: {result.table_csv} (and runs.parquet); summary: {out / 'campaign.json'}")
    if result.failed and not args.allow_failures:
        print(f"airbearing: error: {result.failed} of {result.runs} runs failed (first: run "
              f"{result.failures[0]['run']}: {result.failures[0]['error']}); run them again with --resume "
              "or accept them with --allow-failures", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def cmd_trade_study(args) -> int:
    from .trade_study import TUNINGS, Tuning, run_trade_study

    if args.seeds < 1:
        raise UsageError(f"--seeds {args.seeds}: at least 1 seed is needed")
    controllers = _parse_pairs(args.controller, "--controller")
    mappings = _parse_pairs(args.mapping, "--mapping")
    stray = [label for label in mappings if label not in controllers]
    if stray:
        raise UsageError(f"--mapping {stray[0]}=...: no --controller {stray[0]}=PATH.fmu to map; the label is the "
                         "controller's")
    taken = {t.law for t in TUNINGS}
    for label, path in controllers.items():
        if label in taken:
            raise UsageError(f"--controller {label}=...: {label} is one of our laws' labels; give yours another")
        if not Path(path).is_file():
            raise InputError(f"--controller {label}={path}: no such FMU file")
    for label, path in mappings.items():
        if not Path(path).is_file():
            raise InputError(f"--mapping {label}={path}: no such name-mapping file")
    tunings = TUNINGS + tuple(Tuning(label, Path(path).name, fmu=path, mapping=mappings.get(label))
                              for label, path in controllers.items())
    doc = run_trade_study(_out_folder(args.out), seeds=args.seeds, fmu_dir=args.fmu_dir, tunings=tunings,
                          log=lambda line: print(line, file=sys.stderr))
    print(f"{'law':12s} {'tuning':28s} {'manoeuvre':9s} {'settling s':>10s} {'RMS deg':>8s} {'max deg':>8s} "
          f"{'firings':>8s} {'gas g':>7s}")
    for m in doc["means"]:
        print(f"{m['law']:12s} {m['tuning']:28s} {m['manoeuvre']:9s} {_fmt(m['settling_time_s'], 2):>10s} "
              f"{_fmt(m['pointing_error_deg']):>8s} {_fmt(m['max_error_deg']):>8s} {_fmt(m['firings'], 1):>8s} "
              f"{_fmt(None if m['gas_kg'] is None else 1e3 * m['gas_kg'], 2):>7s}")
    met = doc["goal"]["met_by"]
    print("goal (chapter 6, every seed: settles no later, max and RMS error no larger, >= 30 % less gas than "
          "bang-bang): " + (", ".join(met) if met else "met by no tuning"))
    print(f"table: {args.out / 'trade_study.csv'}\nplot:  {args.out / 'trade_study.png'}")
    return EXIT_OK


def cmd_host_env(args) -> int:
    """Diagnostic: what our FMUs' runtime uses in a host without Python, and whether it exists."""
    from fmus.build import COMPONENTS, default_build_dir
    from fmus.runtime import check_interpreter

    fmus = [Path(p) for p in args.fmu]
    if not fmus:
        folder = default_build_dir()
        fmus = [f for f in (folder / f"{s.model_name}.fmu" for s in COMPONENTS.values()) if f.exists()]
    for fmu in fmus:
        _require_fmu_file(fmu)
    checks = [check_interpreter(f) for f in fmus] or [check_interpreter(None)]
    if args.json:
        import json

        print(json.dumps([{"fmu": str(c.fmu) if c.fmu else None, "source": c.source, "ok": c.ok,
                           "items": [dict(zip(("key", "value", "ok", "note"), i)) for i in c.items]}
                          for c in checks], indent=2))
    else:
        print("# Nothing needs to be set: in a host without Python the FMU's runtime starts this interpreter;")
        print("# in a Python host (fmpy, libcosimpy) it uses the host's. Override: $AIRBEARING_FMU_PYTHON "
              "(docs/interop.md).")
        for c in checks:
            print(f"{c.fmu.name if c.fmu else '(no FMU built)'}: {c.source}")
            for key, value, ok, note in c.items:
                print(f"  {key:<10} {value}  [{'ok' if ok else 'MISSING'}{', ' + note if note and ok else ''}]"
                      if value else f"  {key:<10} [{'ok' if ok else 'MISSING'}] {note}")
    bad = [c for c in checks if not c.ok]
    for c in bad:
        missing = ", ".join(f"{k} {v}".strip() for k, v, ok, _ in c.items if not ok)
        print(f"airbearing: error: host-env: {c.fmu or 'this Python'}: {missing} missing: install it, or name "
              f"another Python in $AIRBEARING_FMU_PYTHON", file=sys.stderr)
    return EXIT_FAILED if bad else EXIT_OK


def cmd_cosim_libcosim(args) -> int:
    import numpy as np

    from .interop import run_libcosim_isolated
    from .results import CsvWriter

    path = Path(args.ssp)
    if not path.exists():
        raise InputError(f"SSP file {path} does not exist")
    stop = args.stop_time
    if stop is None:
        from .experiment import scenario_from_ssp

        stop = scenario_from_ssp(path).stop_time
    out = _out_folder(args.out or Path(f"out/libcosim-{path.stem}"))
    result, log = run_libcosim_isolated(path, stop, step=args.step)
    if log.strip():
        print(log.rstrip(), file=sys.stderr)  # libcosim's warnings, as it printed them
    columns = result.outputs() if not args.all else result.columns
    names = list(columns)
    csv = out / "results.csv"
    with CsvWriter(csv, ["time"] + names) as writer:
        writer.write_rows(np.column_stack([result.time] + [np.asarray(columns[n], dtype=float) for n in names]))
    print(f"libcosim: {len(result.time)} rows ({result.step_ns} ns step, to {stop:g} s) of {len(names)} variables "
          f"in {csv}")
    return EXIT_OK


def _out_folder(out: Path) -> Path:
    """An output folder, made if missing; one line naming the fix when it is a file or cannot be made."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file; --out names a folder (the command writes its files into it)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot make the folder ({exc.strerror or exc})") from None
    try:  # found now, not after the work: a folder we may not write into (permissions, read-only mounts)
        import tempfile

        with tempfile.NamedTemporaryFile(dir=out, prefix=".airbearing-write-test-"):
            pass
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write into the folder ({exc.strerror or exc})") from None
    return out


def cmd_bench(args) -> int:
    from .bench import BenchError, BenchOptions, run_bench

    options = BenchOptions(variant=args.variant, measurement=args.measurement, tuning=args.tuning,
                           q_noise=args.q_noise, mag_mode=args.mag_mode, mag_dev_weight=args.mag_dev_weight,
                           mag_dev_samples=args.mag_dev_samples, align=not args.no_align,
                           record_all=args.record_all, source=args.source, gyro_timing=args.gyro_timing,
                           adapt_preset=not args.no_adapt_preset)
    out = Path(args.out or f"out/bench-{Path(args.recording).stem}")
    bar: list = []  # (update, close), made at the first sample, when the number of samples is known

    stops = _StopRequests()  # Ctrl-C stops the replay between samples, not inside the estimator FMU

    def progress(k: int, n: int, t: float) -> None:
        if k % 1000 == 0 or k == n:  # a bar update per sample would cost more than the bar shows
            if not bar:
                bar.append(_progress_bar(n + 1, Path(args.recording).name, unit="sample"))
            bar[0][0](k, n, t)
        if stops.signal is not None:
            stops.check()

    import warnings

    import numpy as np

    try:
        # numpy's RuntimeWarnings on the non-finite samples a recording may hold (inf gaps, 1e300 spikes, NaN
        # reference rows) are not for the user: the bench says what it skipped; its own warnings are its lines
        with stops, warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            outcome = run_bench(args.recording, out, options, fmu_dir=args.fmu_dir, plots=not args.no_plots,
                                observer=progress)
    except BenchError as exc:
        if exc.parameter is not None and vars(args).get(exc.parameter) is not None:  # given on this command line
            raise UsageError(f"--{exc.parameter.replace('_', '-')} {exc.value!r} is not allowed: it must be "
                             f"{exc.allowed}") from None
        raise
    except (AirbearingError, KeyboardInterrupt) as exc:
        kept = getattr(exc, "rows_kept", None)
        if kept is None:
            raise
        if bar:
            bar[0][1]()
            bar.clear()
        print(f"airbearing: error: {exc or 'interrupted'}", file=sys.stderr)
        print(f"airbearing: the {kept[0]} rows replayed before it are in {kept[1]}; summary in "
              f"{out / 'summary.json'}", file=sys.stderr)
        if isinstance(exc, KeyboardInterrupt):
            return 143 if "SIGTERM" in str(exc) else 130
        return EXIT_FAILED
    finally:
        if bar:
            bar[0][1]()
    s = outcome.summary
    al = s["alignment"]
    print(f"recording {s['recording']}: {s['samples']} samples at {s['timing']['sample_rate_hz']:.4g} Hz "
          f"({s['timing']['duration_s']:.1f} s); estimator {_estimator_line(s['estimator'])}")
    if s["timing"].get("regridded"):
        print(f"time stamps: off a uniform grid by up to {1e3 * s['timing']['jitter_s']:.3g} ms (a logger's jitter or "
              f"rounding): the samples replayed on the uniform {s['timing']['sample_rate_hz']:.6g} Hz grid")
    if al.get("still_interval_s") is not None:
        print(f"self-alignment: still interval {al['still_interval_s']:.2f} s, initial angles "
              f"{_fmt(al['initial_euler_deg'], 2)} deg, gyro bias {_fmt(al['gyro_bias_deg_s'], 4)} deg/s, "
              f"field dip {al['field_dip_deg']:.2f} deg")
    adapted = s.get("preset_adapted", {})
    if adapted.get("R_sigma_scaled") or adapted.get("gyro_noise_raised"):
        what = []
        if adapted["R_sigma_scaled"]:
            what.append(f"measurement sigmas x {adapted['rate_scale_of_R']:.3g} (sqrt of "
                        f"{adapted['recording_rate_hz']:.4g} / {adapted['broad_rate_hz']:.4g} Hz)")
        if adapted["gyro_noise_raised"]:
            what.append(f"gyro noise {adapted['still_gyro_arw_rad_sqrt_s']:.3g} rad/sqrt(s) (the still interval's, "
                        "above the preset's)")
        if adapted.get("acc_lp_shortened"):
            n = adapted["acc_lp_samples_used"]
            what.append(f"strapdown low-pass {n:g} samples ({n / adapted['recording_rate_hz']:.3g} s: shortened "
                        "by the square of the gyro noise's ratio)")
        if adapted.get("rest_sigma_raised"):
            what.append(f"zero-rate sigma {adapted['rest_sigma_used']:.3g} rad/s (the still gyro's noise a sample)")
        if adapted.get("mag_sigma_divided_by"):
            what.append(f"magnetometer sigma / {adapted['mag_sigma_divided_by']:.3g} (the gyro noise's ratio: the "
                        "heading corrected faster)")
        print(f"preset {s['estimator']['tuning']} (tuned on BROAD) carried to this recording: {'; '.join(what)} "
              "(--no-adapt-preset: as tuned)")
    field = s.get("reference_field")
    if field:
        src = field["source"]
        print(f"reference field: declination {field['declination_deg']:.2f} deg ({src['declination']}), dip "
              f"{field['dip_deg']:.2f} deg ({src['dip']}), {field['norm_nT']:.0f} nT ({src['norm']})")
    for warning in s.get("warnings", []):
        print(f"warning: {warning}")
    acc = s.get("accuracy")
    if acc and acc.get("total_rmse_deg") is not None:
        print(f"RMSE over {acc['over']} [deg]: total {acc['total_rmse_deg']:.3f}, heading {acc['heading_rmse_deg']:.3f}, "
              f"inclination {acc['inclination_rmse_deg']:.3f}")
    if s.get("skipped_updates") or s.get("held_gyro_samples"):
        print(f"missing samples: {s['skipped_updates']} updates skipped, {s['held_gyro_samples']} gyro readings held")
    print(f"replay {s['replay_wall_time_s']:.2f} s ({s['samples_per_second']:.0f} samples/s), "
          f"total {s['total_wall_time_s']:.2f} s")
    if s.get("data_citation"):
        print(f"data: {s['data_citation']}")
    print(f"results: {out / 'results.csv'}\nsummary: {out / 'summary.json'}\nplots:   "
          + (", ".join(str(out / p) for p in s["plots"]) or ("none (--no-plots)" if args.no_plots else "none")))
    return EXIT_OK


def _estimator_line(e: dict) -> str:
    """The bench's estimator in a few words (every parameter is in summary.json's ``estimator``)."""
    words = [e["variant"], e["measurement"]] + ([e["mag_mode"]] if e["measurement"] == "vectors" else [])
    return " ".join(words + [f"tuning {e['tuning']}", "(all parameters: summary.json)"])


def _show_value(value) -> str:
    return repr(value) if isinstance(value, str) else f"{value}"


def cmd_scenario_show(args) -> int:
    from .describe import scenario_report
    from .experiment import resolve_system

    scenario = _load(args)
    report = scenario_report(scenario, resolve_system(scenario, args.fmu_dir))
    if args.json:
        import json

        from .experiment import json_ready

        print(json.dumps(json_ready(report), indent=2, default=str))
        return EXIT_OK
    print(f"scenario {report['scenario']}: system {report['system']}")
    print(f"time {report['start_time_s']} .. {report['stop_time_s']} s, step {report['step_s']} s, "
          f"{report['algorithm']}, order {', '.join(report['order']) if report['order'] else '(derived)'}")
    seeds = report["seeds"]
    if report["seed"] is None:
        print("seed: none given")
    else:
        print(f"seed {report['seed']}: " + (", ".join(f"{k} = {v}" for k, v in seeds.items()) if seeds else
                                            "every seed parameter has a value of its own (see below)"))
    init = report["estimator_initial"]
    if init:
        print(f"estimator initial attitude: {init['source']} ("
              + ", ".join(f"{math.degrees(v):.4g}" for v in init["euler_rad"]) + ") deg")
    print(f"steady-state window of the metrics from {report['steady_after_s']} s")
    for name, comp in report["components"].items():
        print(f"component {name}: {comp['model']} {comp['fmu']}" + (" (replaced)" if comp["replaced"] else ""))
        for var, p in comp["parameters"].items():
            unit = f" {p['unit']}" if p["unit"] and p["unit"] != "1" else ""
            value = p["value"]
            if p["unit"] in ("rad", "rad/s") and isinstance(value, float):
                unit += f" ({math.degrees(value):.6g} {'deg' if p['unit'] == 'rad' else 'deg/s'})"
            print(f"  {var} = {_show_value(value)}{unit}  [{p['origin']}]")
    print(f"connections ({len(report['connections'])}):")
    for c in report["connections"]:
        print(f"  {c}")
    print(f"outputs: {', '.join(report['outputs'])}")
    return EXIT_OK


def cmd_info(args) -> int:
    from .describe import fmu_report

    path = Path(args.fmu)
    _require_fmu_file(path)
    r = fmu_report(path, validate=not args.no_validate)
    if args.json:
        import json

        print(json.dumps(r, indent=2, default=str))
        return EXIT_OK
    print(f"{r['path']}\n  model {r['model_name']}, FMI {r['fmi_version']} co-simulation, GUID {r['guid']}")
    print(f"  generated by {r['generation_tool']}; platforms {', '.join(r['platforms']) or 'none (sources only)'}")
    if r["description"]:
        print(f"  {r['description']}")
    if r["default_experiment"]:
        print("  default experiment: " + ", ".join(f"{k} {v}" for k, v in r["default_experiment"].items()))
    print("  capabilities: " + ", ".join(k for k, v in r["capabilities"].items() if v))
    print(f"  {len(r['variables'])} variables:")
    print(f"  {'name':24} {'causality':11} {'variability':11} {'type':11} {'unit':8} {'start':>12}  description")
    for v in r["variables"]:
        start = "" if v["start"] is None else str(v["start"])
        deps = ""
        if "depends_on" in v:
            deps = " (depends on " + (v["depends_on"] if isinstance(v["depends_on"], str)
                                      else (", ".join(v["depends_on"]) or "no input")) + ")"
        print(f"  {v['name']:24} {v['causality']:11} {v['variability']:11} {v['type']:11} {v['unit']:8} "
              f"{start:>12}  {v['description']}{deps}")
    if r["validation"] is None:
        print("  validation: not run")
    elif r["validation"]:
        print(f"  validation: {len(r['validation'])} problem(s)")
        for p in r["validation"]:
            print(f"    {p}")
        return EXIT_FAILED
    else:
        print("  validation: no problems found (fmpy validate)")
    return EXIT_OK


def cmd_compare(args) -> int:
    import csv as csv_module

    from .compare import compare_runs, load_run, plot_overlays

    runs = [load_run(p) for p in args.runs]
    if len(runs) < 2:
        raise UsageError("compare needs at least two runs (results folders or CSV files)")
    labels = [r.label for r in runs]
    if len(set(labels)) != len(labels):
        for i, r in enumerate(runs):
            r.label = f"{i + 1}:{r.label}"
    if any(not s.strip() for item in (args.signal or []) for s in item.split(",")):
        raise UsageError("--signal: an empty name; give component.variable names (comma-separated or repeated)")
    signals = [s for item in (args.signal or []) for s in item.split(",") if s]
    diffs = compare_runs(runs, signals or None)
    out = Path(args.out) if args.out else None
    print(f"reference: {runs[0].label} ({runs[0].path})")
    from .compare import overlap, unrelated

    for run in runs[1:]:
        note = unrelated(runs[0], run)
        if note:
            print(f"note: {note}")
        t0, t1 = overlap(runs[0], run)
        if (run.time[0], run.time[-1]) != (runs[0].time[0], runs[0].time[-1]):
            print(f"note: {run.label} covers t = {run.time[0]:g} .. {run.time[-1]:g} s, the reference "
                  f"{runs[0].time[0]:g} .. {runs[0].time[-1]:g} s: compared over {t0:g} .. {t1:g} s only")
    print(f"{'signal':32} {'run':24} {'max |diff|':>12} {'at t [s]':>10} {'max rel':>10}")
    for d in diffs:
        print(f"{d.signal:32} {d.run:24} {d.max_abs:12.4g} {d.at_time:10.4g} {d.max_rel:10.3g}"
              + ("  (interpolated)" if d.interpolated else ""))
    if out is not None:
        if out.exists() and not out.is_dir():
            raise InputError(f"--out {out} is a file; give a folder")
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "differences.csv", "w", newline="") as f:
            writer = csv_module.DictWriter(f, fieldnames=list(diffs[0].as_row()))
            writer.writeheader()
            for d in diffs:
                writer.writerow(d.as_row())
        made = plot_overlays(runs, out) if not args.no_plots else []
        print(f"table: {out / 'differences.csv'}" + (f"\nplots: {', '.join(str(p) for p in made)}" if made else ""))
    return EXIT_OK


def _bench_defaults():
    from .bench import BenchOptions

    return BenchOptions()


def add_isolation_options(p: argparse.ArgumentParser, crash: str, killed: str, in_process: str) -> None:
    """``--isolate`` and ``--step-timeout`` (docs/isolation.md), said for what the subcommand does on a crash
    or hang of an isolated FMU and on a hang of an in-process one."""
    p.add_argument("--isolate", metavar="NAME,...|all|default",
                   help="run these components' FMUs each in a worker process of its own, so that a crash or hang "
                        f"in one {crash} (all: every FMU; default: those not built by this project; "
                        "docs/isolation.md)")
    p.add_argument("--step-timeout", type=float, metavar="SECONDS",
                   help=f"longest wall time of an FMU call: an isolated FMU past it {killed}; for an in-process "
                        f"one {in_process} and the command exits with status 1")


def add_run_options(p: argparse.ArgumentParser, mapping: bool = True) -> None:
    """The options that shape a run, with the same names, types, units and defaults in every subcommand
    (``mapping`` False: the subcommand cannot apply a name mapping, and its help does not offer one)."""
    p.add_argument("--stop-time", type=float, metavar="S", help="stop time in s (default the scenario's)")
    p.add_argument("--step", type=float, metavar="S", help="communication step in s (default the scenario's, 0.05)")
    p.add_argument("--seed", type=int, metavar="N", help="the run's seed, 0 .. 2147483647 (docs/scenarios.md)")
    p.add_argument("--algorithm", choices=["gauss-seidel", "jacobi", "gs"],
                   help="co-simulation algorithm (default the scenario's, gauss-seidel; docs/timing.md)")
    p.add_argument("--order", metavar="A,B,C", help="Gauss-Seidel execution order, comma separated")
    p.add_argument("--replace", action="append", metavar="NAME=PATH.fmu",
                   help="swap a component for another FMU with the same interface")
    p.add_argument("--mapping", action="append", metavar="NAME=MAP.toml",
                   help="name-mapping file for a replacement whose variable names differ" if mapping else
                   argparse.SUPPRESS)
    p.add_argument("--set", action="append", metavar="COMP.VAR=VALUE",
                   help="override a parameter: SI, or with a unit ('1 deg', '-3 deg/s', '0.5 s')")
    p.add_argument("--fmu-dir", type=_path, default=None, help="build folder of our FMUs (default build/fmus)")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="airbearing", description=__doc__.splitlines()[0])
    p.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build", help="build the three FMUs into the build folder")
    b.add_argument("--out", type=_path, default=None, help="build folder (default build/fmus)")
    b.add_argument("--force", action="store_true", help="rebuild even when up to date")
    b.set_defaults(func=cmd_build)

    v = sub.add_parser("validate", help="validate an FMU's model description with fmpy")
    v.add_argument("fmu")
    v.set_defaults(func=cmd_validate)

    s = sub.add_parser("simulate", help="run a scenario or an SSP file (default: the document's chapter-6 run with "
                       "FKEq)")
    s.add_argument("scenario", nargs="?", help="scenario TOML or SSP file (default: the chapter-6 scenario)")
    add_run_options(s)
    s.add_argument("--out", type=_path, help="output folder (default out/<scenario name>)")
    s.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    s.add_argument("--record-every", type=int, metavar="N", help="record every N-th row and the last (default 1)")
    s.add_argument("--max-rows", type=int, metavar="N", help="the most rows the run may record (default 5000000)")
    s.add_argument("--format", choices=["csv", "parquet"], default="csv",
                   help="results file: results.csv (default; every row on disk as the run goes) or "
                        "results.parquet (smaller and faster for long runs; readable once the run has ended)")
    add_isolation_options(s, "ends the run with an error naming it", "is killed",
                          "the rows and the summary are written")
    s.set_defaults(func=cmd_simulate)

    e = sub.add_parser("export-ssp", help="write a scenario's system (default: the reference loop) as SSP")
    e.add_argument("output", type=_path, help="the .ssp file to write")
    e.add_argument("scenario", nargs="?", help="scenario TOML file (default: the chapter-6 scenario)")
    add_run_options(e)
    e.set_defaults(func=cmd_export_ssp)

    d = sub.add_parser("docs", help="rewrite docs/interface.md, the FMUs' interface tables, from the model "
                       "descriptions")
    d.add_argument("--file", default="docs/interface.md", help="the page holding the tables (default "
                   "docs/interface.md)")
    d.add_argument("--check", action="store_true", help="only check that the tables are current")
    d.add_argument("--fmu-dir", type=_path, default=None)
    d.set_defaults(func=cmd_docs)

    bn = sub.add_parser("bench", help="run the estimator on a recording (CSV or BROAD .mat), with self-alignment")
    bn.add_argument("recording", help="recording file: the CSV format of orchestrator/recordings or a BROAD .mat")
    defaults = _bench_defaults()
    bn.add_argument("--variant", default=defaults.variant, choices=["FKEq", "FKEqb", "MEKF"], help="the filter")
    bn.add_argument("--measurement", default=defaults.measurement, choices=["accmag", "vectors"])
    bn.add_argument("--tuning", default=defaults.tuning, help="tuning preset (document, bias, recorded, gated, broad)")
    bn.add_argument("--q-noise", default=defaults.q_noise, choices=["density", "step"])
    bn.add_argument("--mag-mode", default=defaults.mag_mode, choices=["full", "heading"],
                    help="vectors: magnetometer use")
    bn.add_argument("--mag-dev-weight", type=float, default=defaults.mag_dev_weight,
                    help="vectors: adaptive magnetometer noise for a deviating field (0 = off)")
    bn.add_argument("--mag-dev-samples", type=float, default=defaults.mag_dev_samples,
                    help="vectors: samples over which that deviation is averaged (default: 1.75 s at the "
                         "recording's rate)")
    bn.add_argument("--no-adapt-preset", action="store_true",
                    help="run a BROAD-tuned preset as tuned, without carrying it to the recording's rate and gyro "
                         "noise")
    bn.add_argument("--no-align", action="store_true",
                    help="start from the recording's reference attitude instead of self-alignment")
    bn.add_argument("--record-all", action="store_true", help="record every estimator output (slower)")
    bn.add_argument("--source", choices=("table", "fmu"), default=defaults.source,
                    help="what feeds the estimator: a signal table in the master (default, faster) or the "
                         "RecordingPlayer FMU (every component an FMU)")
    bn.add_argument("--gyro-timing", choices=("auto", "start", "end"), default=defaults.gyro_timing,
                    help="which step a gyro sample drives: start (the step from its time stamp), end (the step "
                         "ending at it, BROAD's) or auto (default: end for BROAD, start otherwise)")
    bn.add_argument("--out", type=_path, help="output folder (default out/bench-<recording name>)")
    bn.add_argument("--fmu-dir", type=_path, default=None, help="build folder of the FMUs")
    bn.add_argument("--no-plots", action="store_true")
    bn.set_defaults(func=cmd_bench)

    a = sub.add_parser("analyse", help="phase plane, linearised loop and limit cycle (python-control)")
    a.add_argument("source", nargs="?", help="results folder, results CSV (ours or libcosim's) or scenario TOML "
                   "(default: chapter-6 parameters)")
    a.add_argument("--out", type=_path, help="output folder (default RESULTS/analysis, or CSV-STEM-analysis beside a CSV)")
    a.add_argument("--ssp", type=_path, default=None, help="the system's SSP file, for a CSV without summary.json "
                   "(e.g. libcosim's; its algorithm is then taken as Jacobi)")
    a.add_argument("--algorithm", choices=("gauss-seidel", "jacobi"), default=None,
                   help="the run's master algorithm, if not recorded in summary.json")
    a.add_argument("--no-probe", action="store_true", help="do not probe the FMUs: only the built-in law's analytic "
                   "reference (stated as assumed)")
    a.add_argument("--no-reference", action="store_true", help="skip the built-in law's analytic reference "
                   "(about a minute) when the run's controller is ours")
    a.set_defaults(func=cmd_analyse)

    r = sub.add_parser("regress", help="run regression cases and compare them with their baselines")
    r.add_argument("path", nargs="*", help="case files (regress_*.toml) or folders searched for them "
                   "(default the built-in cases; a built-in case's name also works)")
    r.add_argument("--update", action="store_true", help="write or rewrite the baselines and print what changed")
    r.add_argument("--baselines", "--baseline-dir", dest="baselines", type=_path, default=None, metavar="DIR",
                   help="baseline folder (default beside each case file)")
    r.add_argument("--junit-xml", type=_path, default=None, metavar="FILE", help="write a JUnit XML report")
    r.add_argument("--table", action="store_true", help="print every check, passed or not, as a table")
    r.add_argument("--fmu-dir", type=_path, default=None, help="build folder of our FMUs")
    add_isolation_options(r, "fails its case, and the other cases run", "fails its case",
                          "the cases done are reported")
    r.set_defaults(func=cmd_regress)

    c = sub.add_parser("campaign", help="run a scenario many times (seeds, grids, random draws) on Dask")
    c.add_argument("scenario", nargs="?", help="scenario TOML file (default: the chapter-6 scenario)")
    c.add_argument("--runs", type=int, default=None, help="runs (per grid point with --grid; default 1 with "
                   "--grid, one per value when every --vary is a list, else 10); runs that would be identical "
                   "are refused")
    c.add_argument("--vary", action="append", metavar="SPEC",
                   help="'seed' (run i gets seed base+i), NAME=a:b (runs values from a to b), NAME=a:b:n or "
                   "NAME=linspace(a,b,n), NAME=v1,v2,..., NAME=uniform(a,b), NAME=normal(m,s); units like '0.5deg'")
    c.add_argument("--grid", action="store_true", help="combine the grid/list variations as a full factorial")
    c.add_argument("--max-runs", type=int, default=None, metavar="N",
                   help="the most runs (and grid points) a campaign holds, checked before it starts "
                   "(default 100 000: orchestrator.campaign.design.MAX_RUNS)")
    c.add_argument("--campaign-seed", type=int, default=0, help="seed of the random draws (default 0)")
    add_run_options(c)
    c.add_argument("--workers", type=int, default=2, help="local Dask worker processes (0: in this process)")
    c.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run on an existing Dask cluster")
    c.add_argument("--no-reuse", action="store_true", help="load the FMUs again for every run (without it, this project's FMUs are "
                   "reused with fmi2Reset; another tool's are always loaded again)")
    c.add_argument("--out", type=_path, help="output folder (default out/campaign-<scenario name>)")
    c.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    c.add_argument("--resume", action="store_true", help="run only the runs that --out lacks or records as "
                   "failed (the same campaign: same scenario, design and FMUs)")
    c.add_argument("--allow-failures", action="store_true", help="exit 0 even if some runs failed")
    c.add_argument("--keep-trajectories", nargs="?", const="", default=None, metavar="DIR_OR_URL",
                   help="each worker writes its runs' recorded columns as run_<k>.parquet to this folder or "
                   "fsspec URL, which the workers must reach (default <out>/trajectories)")
    c.set_defaults(func=cmd_campaign)

    sc = sub.add_parser("scenario", help="inspect a scenario")
    scs = sc.add_subparsers(dest="scenario_command", required=True)
    show = scs.add_parser("show", help="print the resolved system: components, every parameter with its value "
                          "and origin, connections, seeds, step, algorithm and order")
    show.add_argument("scenario", nargs="?", help="scenario TOML or SSP file (default: the chapter-6 scenario)")
    add_run_options(show)
    show.add_argument("--json", action="store_true", help="print JSON")
    show.set_defaults(func=cmd_scenario_show)

    inf = sub.add_parser("info", help="an FMU's FMI version, capabilities, variables and validation")
    inf.add_argument("fmu", help="the .fmu file")
    inf.add_argument("--json", action="store_true", help="print JSON")
    inf.add_argument("--no-validate", action="store_true", help="skip fmpy's validation")
    inf.set_defaults(func=cmd_info)

    cp = sub.add_parser("compare", help="largest differences per signal between runs, and overlay plots")
    cp.add_argument("runs", nargs="+", help="results folders or results CSV files (ours or libcosim's); the first "
                    "is the reference")
    cp.add_argument("--signal", action="append", metavar="NAME[,NAME]",
                    help="signals to compare (default every shared one)")
    cp.add_argument("--out", type=_path, help="folder for differences.csv and the overlay PNGs")
    cp.add_argument("--no-plots", action="store_true", help="write only the table")
    cp.set_defaults(func=cmd_compare)

    ts = sub.add_parser("trade-study", help="the control laws compared: settling, pointing, firings, gas")
    ts.add_argument("--seeds", type=int, default=2, help="seeds 1..N of the plant's noise (default 2)")
    ts.add_argument("--out", type=_path, required=True, help="output folder")
    ts.add_argument("--fmu-dir", type=_path, default=None, help="build folder of our FMUs")
    ts.add_argument("--controller", action="append", metavar="LABEL=PATH.fmu",
                    help="also run a controller FMU of your own, shown as LABEL (repeatable; docs/laws.md)")
    ts.add_argument("--mapping", action="append", metavar="LABEL=MAP.toml",
                    help="name-mapping file of that controller when its names differ from the interface's")
    ts.set_defaults(func=cmd_trade_study)

    he = sub.add_parser("host-env", help="diagnostic: the Python our FMUs' runtime uses in a non-Python host, "
                        "and whether it exists (nothing needs to be set)")
    he.add_argument("fmu", nargs="*", help="FMU files (default the built FMUs of the build folder)")
    he.add_argument("--json", action="store_true", help="print JSON")
    he.set_defaults(func=cmd_host_env)

    lc = sub.add_parser("cosim-libcosim", help="run an SSP file in libcosim (libcosimpy), outputs as CSV")
    lc.add_argument("ssp", help="the .ssp file (e.g. from export-ssp)")
    lc.add_argument("--stop-time", type=float, default=None, help="stop time in s (default the SSP's stopTime)")
    lc.add_argument("--step", type=float, default=None, help="step in s (default the SSP's osp baseStepSize)")
    lc.add_argument("--out", type=_path, default=None, help="output folder for results.csv (default "
                    "out/libcosim-<ssp name>)")
    lc.add_argument("--all", action="store_true", help="every variable, not only the outputs")
    lc.set_defaults(func=cmd_cosim_libcosim)
    return p


def _path(text: str) -> Path:
    """A path argument: an empty one (an unset shell variable) is refused, not read as the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (an unset shell variable?); name a file or folder")
    return Path(text)


#: the options that name a folder the command writes into or builds in
_FOLDER_OPTIONS = (("out", "--out"), ("fmu_dir", "--fmu-dir"), ("baselines", "--baselines"))


def _check_folders(args) -> None:
    """A folder option, or ``$AIRBEARING_BUILD_DIR``, that names a file (or lies under one) is refused before
    any work, naming the option (the file system's own "File exists" names neither)."""
    given = [(opt, getattr(args, attr)) for attr, opt in _FOLDER_OPTIONS if getattr(args, attr, None) is not None]
    env = os.environ.get("AIRBEARING_BUILD_DIR")
    builds_default = ((hasattr(args, "fmu_dir") and args.fmu_dir is None)
                      or (args.command == "build" and args.out is None))
    if env and builds_default:
        given.append(("$AIRBEARING_BUILD_DIR", Path(env)))
    for opt, path in given:
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise InputError(f"{opt} {path} is a file; {opt} names a folder")
        parent = next((p for p in path.absolute().parents if p.exists()), None)
        if parent is not None and not parent.is_dir():
            raise InputError(f"{opt} {path}: cannot make the folder: {parent} is a file; name a folder")


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``airbearing`` command; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        _check_folders(args)
        return args.func(args)
    except AirbearingError as exc:  # the project's errors, each a message a person can act on
        if args.debug:
            raise
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        print(f"airbearing: error: {message}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, UsageError) else EXIT_FAILED
    except OSError as exc:  # the file system or the network refused: name the file and the reason
        if args.debug:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"airbearing: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("airbearing: interrupted", file=sys.stderr)
        return 130


def run() -> None:
    """The console entry point: :func:`main`, then leave the process without finalising the interpreter.

    pythonfmu 0.7's library (loaded by any pythonfmu FMU run in this process, ours built
    with it or anybody's) can corrupt the heap while the interpreter finalises, so that a
    finished command would abort with status 134 after printing its results (about one
    exit in ten when several FMUs were loaded; pythonfmu's tracker #192, #228). Every file
    is closed and every stream flushed first; nothing else is left to do at exit.
    """
    code = main()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        from .archives import remove_all_folders

        remove_all_folders()  # what atexit would do: the extracted FMUs and SSPs (os._exit skips atexit)
    finally:
        logging.shutdown()
        os._exit(code)


if __name__ == "__main__":
    run()
