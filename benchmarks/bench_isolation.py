"""Cost of FMU isolation (docs/isolation.md): microseconds per step, and campaign throughput.

Prints, for the 60-s chapter-6 scenario (FKEq, 1200 steps of three FMUs):

0. **A bare round trip.** Reads of the plant's outputs, in process and isolated, one after
   the other with nothing in between: the channel itself (the header and the wake-up bytes),
   CPU per read of this process and the worker.
1. **Per step.** One run in this process with every FMU in the master's process, and with
   1 and 3 FMUs isolated, workers kept between runs (an :class:`InstancePool`: the worker
   start is not counted); the same with the foreign plant ``AirBearingPlantC`` (foreign/,
   a C FMU) in place of ours, in process and isolated. The variants take turns, best of
   ``--repeat`` turns, in wall time and in CPU time (this process and its workers: less
   disturbed by a busy machine, and what bounds a campaign that keeps every core busy).
   The cost per step is the difference divided by the steps, also per isolated FMU. A
   control run in process sleeps 0.1 ms once per step (an observer): what giving up the core
   once per step costs by itself (the switches, and the caches that other processes use
   meanwhile), which every round trip that blocks also pays.
2. **Campaign-like loop.** ``--runs`` campaign runs one after the other in this process
   (:func:`orchestrator.campaign.execute_run`, instances or workers reused from run to run as
   a campaign worker does), with no isolation, with ``default`` isolation (FMUs not built by
   this project: none in our loop), with the plant isolated, with every FMU isolated, and
   with the C plant in process and isolated; runs/s, runs per CPU-second, and the loss of
   throughput (against the same loop without isolation) beside the 10 % criterion of issue #15.

Both use the 2 cores as they are: run it on a quiet machine and compare the ratios more
than the absolute figures.

Usage::

    python benchmarks/bench_isolation.py [--runs 3] [--repeat 5] [--fmu-dir DIR] [--no-c-plant]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import importlib.util
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from orchestrator.campaign import RunSpec
from orchestrator.campaign.execute import prepare_job
from orchestrator.campaign.runner import _pool, execute_run, system_for
from orchestrator.isolation import apply_isolation
from orchestrator.master import InstancePool, simulate
from orchestrator.scenario import default_scenario_path, load_scenario

CRITERION = 0.10  # isolation is a campaign default only where it costs less than 10 % of the throughput
_ROOT = Path(__file__).resolve().parent.parent


def _worker_cpu() -> float:
    """CPU seconds (user + system) used so far by this process's live isolation workers."""
    tick, me, total = os.sysconf("SC_CLK_TCK"), os.getpid(), 0.0
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) != me or b"isolation_worker" not in Path(f"/proc/{pid}/cmdline").read_bytes():
                continue
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


def timed(f) -> tuple[float, float]:
    """Wall and CPU seconds (this process and its workers) of ``f()``."""
    w0, c0 = time.perf_counter(), time.process_time() + _worker_cpu()
    f()
    return time.perf_counter() - w0, time.process_time() + _worker_cpu() - c0


def interleaved(variants: dict, repeat: int) -> dict:
    """Best wall and best CPU time of each variant's callable, the variants taking turns ``repeat`` times."""
    best = {k: [math.inf, math.inf] for k in variants}
    for _ in range(repeat):
        for k, f in variants.items():
            wall, cpu = timed(f)
            best[k] = [min(best[k][0], wall), min(best[k][1], cpu)]
    return best


def with_isolation(job, names):
    """The campaign job with ``names`` isolated (``"all"``, ``"default"`` or a list) and the names."""
    system = copy.deepcopy(system_for(job.blueprint, dict(job.local_paths)))
    chosen = set(apply_isolation(system, names))
    comps = tuple(c[:4] + (c[0] in chosen,) for c in job.blueprint.components)
    return dataclasses.replace(job, blueprint=dataclasses.replace(job.blueprint, components=comps)), sorted(chosen)


def with_c_plant(job, folder: Path):
    """The campaign job with the C plant (foreign/build_c_plant.py, built into ``folder``) as ``plant``."""
    spec = importlib.util.spec_from_file_location("airbearing_bench_c_plant", _ROOT / "foreign" / "build_c_plant.py")
    builder = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(builder)
    path = Path(builder.build_c_plant(folder))
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    comps = tuple(c[:1] + (sha,) + c[2:] if c[0] == "plant" else c for c in job.blueprint.components)
    return dataclasses.replace(job, blueprint=dataclasses.replace(job.blueprint, components=comps),
                               local_paths=job.local_paths + ((sha, str(path)),))


def bare_reads(system, repeat: int, n: int = 5000) -> dict:
    """CPU seconds per read of the plant's attitude and rates, in process (False) and isolated (True)."""
    from orchestrator.slaves import make_slave

    info, best = system.info("plant"), {}
    for isolate in (False, True):
        comp = dataclasses.replace(system.components["plant"], isolate=isolate)
        slave = make_slave(comp, info, None, None)
        slave.bind([info.variables[v] for v in ("phi", "theta", "psi", "w_x", "w_y", "w_z")], [])
        try:
            slave.load()
            slave.instantiate(False)
            slave.apply_parameters(0.0)
            slave.prepare(True, 0.05)
            slave.enter_init(0.0)
            slave.exit_init(0.0)

            def reads():
                for _ in range(n):
                    slave.read(0.0)
            best[isolate] = min(timed(reads)[1] for _ in range(repeat)) / n
        finally:
            slave.close()
    return best


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3, help="campaign runs per variant and turn (default 3)")
    p.add_argument("--repeat", type=int, default=5, help="turns of every variant (default 5)")
    p.add_argument("--fmu-dir", type=Path, default=None)
    p.add_argument("--no-c-plant", action="store_true", help="leave out the variants with the C plant")
    args = p.parse_args()
    scenario = load_scenario(default_scenario_path("FKEq"))
    job, _ = prepare_job(scenario, args.fmu_dir, None, True, [])
    n = job.options.n_steps
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; scenario {scenario.name}, "
          f"{scenario.stop_time:g} s at {scenario.step:g} s = {n} steps of 3 FMUs; best of {args.repeat} "
          "interleaved turns; CPU = this process + its workers")
    tmp = tempfile.TemporaryDirectory(prefix="bench_isolation_")
    jobs = {"in process": job, "plant isolated": with_isolation(job, ["plant"])[0],
            "all 3 isolated": with_isolation(job, "all")[0]}
    if not args.no_c_plant:
        c_job = with_c_plant(job, Path(tmp.name))
        jobs["C plant, in process"] = c_job
        jobs["C plant isolated"] = with_isolation(c_job, ["plant"])[0]
    # (variant, its base, isolated FMUs)
    pairs = [("plant isolated", "in process", 1), ("all 3 isolated", "in process", 3),
             ("in process, 0.1-ms sleep a step", "in process", 1)]
    if not args.no_c_plant:
        pairs.append(("C plant isolated", "C plant, in process", 1))

    # 0. a bare round trip
    print("\n0. a bare round trip (reads of the plant's outputs with nothing in between):")
    per_read = bare_reads(system_for(job.blueprint, dict(job.local_paths)), args.repeat)
    print(f"   in process {1e6 * per_read[False]:5.1f} us CPU per read, isolated {1e6 * per_read[True]:5.1f} us "
          f"(this process + the worker): the round trip adds {1e6 * (per_read[True] - per_read[False]):5.1f} us")

    # 1. per step
    print("\n1. one run, instances and workers kept between runs:")
    jobs["in process, 0.1-ms sleep a step"] = job
    pools = {k: InstancePool() for k in jobs}

    def nap(k, n, t):
        time.sleep(1e-4)

    def run(k):
        j = jobs[k]
        system = system_for(j.blueprint, dict(j.local_paths))
        observer = nap if "sleep" in k else None
        return lambda: simulate(copy.deepcopy(system), j.options, outputs=list(j.outputs), pool=pools[k],
                                observer=observer)
    try:
        for k in jobs:
            run(k)()  # warm: start the workers, load the FMUs
        best = interleaved({k: run(k) for k in jobs}, args.repeat)
    finally:
        for pool in pools.values():
            pool.close()
    for k, (wall, cpu) in best.items():
        print(f"   {k:20s} wall {wall:.3f} s ({1e6 * wall / n:6.1f} us/step)   CPU {cpu:.3f} s "
              f"({1e6 * cpu / n:6.1f} us/step)")
    for k, base, m in pairs:
        (wall, cpu), (base_wall, base_cpu) = best[k], best[base]
        print(f"   {k} against {base}: +{1e6 * (wall - base_wall) / n:6.1f} us/step wall "
              f"({1e6 * (wall - base_wall) / n / m:5.1f} per isolated FMU), +{1e6 * (cpu - base_cpu) / n:6.1f} "
              f"us/step CPU ({1e6 * (cpu - base_cpu) / n / m:5.1f} per isolated FMU); the run x{wall / base_wall:.2f} "
              f"wall, x{cpu / base_cpu:.2f} CPU")

    # 2. campaign-like loop
    print(f"\n2. campaign runs one after the other in this process (execute_run, reuse; {args.runs} runs a turn):")
    default_job, default_names = with_isolation(job, "default")
    cjobs = {"no isolation": job, f"default {default_names}": default_job}
    cjobs.update((k, v) for k, v in jobs.items() if k != "in process" and "sleep" not in k)
    bases = {k: b for k, b, _ in pairs if "sleep" not in k}
    bases[f"default {default_names}"] = "in process"
    names = {"in process": "no isolation"}

    def campaign(k):
        j = cjobs[k]
        paths = dict(j.local_paths)

        def go():
            rows = [execute_run(j, RunSpec(i, 1 + i), paths) for i in range(args.runs)]
            assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows if r["status"] != "ok"]
        return go
    try:
        for k in cjobs:
            execute_run(cjobs[k], RunSpec(-1, 1000), dict(cjobs[k].local_paths))  # warm
        best = interleaved({k: campaign(k) for k in cjobs}, args.repeat)
    finally:
        _pool().close()
        tmp.cleanup()
    for k, (wall, cpu) in best.items():
        rate, per_cpu = args.runs / wall, args.runs / cpu
        line = f"   {k:22s} {rate:6.2f} runs/s, {per_cpu:6.2f} runs per CPU-s"
        if k in bases:
            base = names.get(bases[k], bases[k])
            base_wall, base_cpu = best[base]
            loss_wall, loss_cpu = 1 - base_wall / wall, 1 - base_cpu / cpu
            verdict = "meets" if loss_cpu < CRITERION else "fails"
            line += (f"   loss against {base}: {100 * loss_wall:5.1f} % (wall), {100 * loss_cpu:5.1f} % (CPU) "
                     f"-> {verdict} the {100 * CRITERION:.0f} % criterion (CPU)")
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
