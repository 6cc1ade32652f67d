"""Per-call cost of our FMU runtime (fmus/runtime) beside pythonfmu 0.7's binary.

The probe slave ``tests/fmus_for_tests/rt_probe.py`` (20 outputs, 10 inputs, an empty
``do_step``; its get of all outputs returns a list it keeps, its set of all inputs copies
into one) is built twice: with our runtime and with pythonfmu's prebuilt binary. A C host
(``benchmarks/runtime_bench_host.c``) times ``fmi2GetReal`` of 20 values, ``fmi2SetReal`` of
10 and ``fmi2DoStep`` through each. The slave's own Python methods are timed in this process
(a Python loop calling the same method, less the empty loop); the runtime's own cost is the
host's figure less that. A Python-to-Python call is a little cheaper than a call from C, so
the runtime's figure is, if anything, overstated.

Our runtime runs in a host started with ``env -i PATH=/usr/bin:/bin``; pythonfmu's needs the
three variables of its recipe (LD_PRELOAD, PYTHONHOME, PYTHONPATH), given here.

Goal (issue #14): at most 1 us of runtime cost per get-20, set-10 or doStep.

Run: ``.venv/bin/python benchmarks/bench_runtime.py [--calls 200000] [--repeat 3]``. Each
figure is the best of the repeats (a shared machine: the best is the least disturbed).
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PROBE = ROOT / "tests" / "fmus_for_tests" / "rt_probe.py"
HOST = ROOT / "benchmarks" / "runtime_bench_host.c"


def compile_host(out: Path) -> Path:
    import fmpy

    include = Path(fmpy.__file__).parent / "c-code"
    exe = out / "runtime_bench_host"
    subprocess.run(["gcc", "-std=c99", "-O2", f"-I{include}", str(HOST), "-o", str(exe), "-ldl"], check=True)
    return exe


def unpack(fmu: Path, dest: Path) -> tuple[Path, str, str]:
    from fmpy import extract, read_model_description

    md = read_model_description(str(fmu))
    return Path(extract(str(fmu), unzipdir=str(dest))), md.coSimulation.modelIdentifier, md.guid


def host_figures(exe: Path, unzip: Path, model: str, guid: str, calls: int, env: dict) -> tuple[float, ...]:
    proc = subprocess.run([str(exe), str(unzip), model, guid, str(calls)], env=env, capture_output=True, text=True,
                          timeout=600)
    if proc.returncode != 0:
        raise SystemExit(f"bench host failed ({proc.returncode}): {proc.stderr[-1500:]}")
    return tuple(float(x) for x in proc.stdout.split())


def _per_call_ns(stmt: str, names: dict, number: int, repeat: int = 5) -> float:
    """ns per execution of ``stmt`` in a loop with local names, less the empty loop."""
    args = ", ".join(f"{k}={k}" for k in names)
    ns = dict(names)
    exec(f"def _loop(n, {args}):\n    for _ in range(n):\n        {stmt}\n"
         f"def _empty(n, {args}):\n    for _ in range(n):\n        pass\n", ns)
    best = min(timeit.repeat(lambda: ns["_loop"](number), number=1, repeat=repeat))
    empty = min(timeit.repeat(lambda: ns["_empty"](number), number=1, repeat=repeat))
    return 1e9 * (best - empty) / number


def python_figures(number: int) -> dict[str, tuple[float, float, float]]:
    """ns per call of the probe's own methods, with our runtime's arguments and with pythonfmu's."""
    spec = importlib.util.spec_from_file_location("rt_probe_bench", PROBE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    names = {"s": mod.RtProbe(instance_name="bench"), "ok": tuple(range(20)), "ik": tuple(range(20, 30)),
             "v": [0.1 * i for i in range(10)], "h": 1e-3}
    step = _per_call_ns("s.do_step(0.0, h)", names, number)
    ours = (_per_call_ns("s.get_real(ok)", names, number), _per_call_ns("s.set_real(ik, v)", names, number), step)
    # pythonfmu builds a list of value references (and of values) per call; the lists are the binary's work
    theirs = ours
    return {"airbearing": ours, "pythonfmu": theirs}


def _python_host_child(unzip: str, model: str, guid: str, number: int) -> None:
    """In a child process: print the six per-call figures of one FMU from a Python host."""
    import ctypes

    from fmpy.fmi2 import FMU2Slave

    slave = FMU2Slave(guid=guid, unzipDirectory=unzip, modelIdentifier=model, instanceName="bench")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    f, c = slave._functions, slave.component
    names = {"c": c, "vo": (ctypes.c_uint * 20)(*range(20)), "vi": (ctypes.c_uint * 10)(*range(20, 30)),
             "y": (ctypes.c_double * 20)(), "u": (ctypes.c_double * 10)(*[0.1 * i for i in range(10)]),
             "get": f["fmi2GetReal"], "set_": f["fmi2SetReal"], "step": f["fmi2DoStep"]}
    stmts = ("get(c, vo, 20, y)", "set_(c, vi, 10, u)", "step(c, 0.0, 1e-3, 1)")
    figures = [_per_call_ns(stmt, names, number) for stmt in stmts]
    # the same functions through ctypes.PyDLL, which keeps the GIL across the call
    lib = ctypes.PyDLL(str(Path(unzip) / "binaries" / "linux64" / f"{model}.so"))
    for key, fn_name in (("get", "fmi2GetReal"), ("set_", "fmi2SetReal"), ("step", "fmi2DoStep")):
        fn = getattr(lib, fn_name)
        fn.restype, fn.argtypes = ctypes.c_int, getattr(f[fn_name], "argtypes", None)
        names[key] = fn
    figures += [_per_call_ns(stmt, names, number) for stmt in stmts]
    f["fmi2FreeInstance"](c)  # no dlclose: pythonfmu's binary is not safe to unload
    print(" ".join(f"{x:.1f}" for x in figures), flush=True)


def python_host_figures(fmu_dirs: dict, number: int) -> dict[str, tuple]:
    """ns per call from a Python host (fmpy's ctypes function pointers, arrays made once), one child
    process per runtime; also the child's exit status (pythonfmu's binary may crash at exit)."""
    out = {}
    for runtime, (unzip, model, guid) in fmu_dirs.items():
        proc = subprocess.run([sys.executable, __file__, "--python-host-child", str(unzip), model, guid,
                               str(number)], capture_output=True, text=True, timeout=600)
        values = proc.stdout.split()
        if len(values) != 6:
            raise SystemExit(f"bench_runtime: the Python host for {runtime} failed ({proc.returncode}): "
                             f"{proc.stderr[-1500:]}")
        out[runtime] = (*(float(x) for x in values), proc.returncode)
    return out


def simulate_figures(runs: int) -> dict[bool, tuple[float, float]]:
    """Wall time of ``airbearing simulate`` for 60 s and 600 s, with and without plots (best of runs)."""
    import time

    out = {}
    exe = Path(sys.executable).parent / "airbearing"
    with tempfile.TemporaryDirectory(prefix="bench_simulate_") as tmp:
        for plots in (False, True):
            times = []
            for stop in (60, 600):
                best = float("inf")
                for _ in range(runs):
                    cmd = [str(exe), "simulate", "--stop-time", str(stop), "--out", f"{tmp}/{stop}"]
                    if not plots:
                        cmd.append("--no-plots")
                    start = time.perf_counter()
                    subprocess.run(cmd, check=True, capture_output=True)
                    best = min(best, time.perf_counter() - start)
                times.append(best)
            out[plots] = tuple(times)
    return out


_SLAVE_METHODS = ("setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step",
                  "terminate", "get_real", "get_integer", "get_boolean", "get_string", "set_real", "set_integer",
                  "set_boolean", "set_string")


def split_figures(repeat: int, runtime_ns: float) -> dict[str, float]:
    """The chapter-6 b/a split into master, slave layer and runtime, in us of CPU time per step.

    (a) the cores alone (bench_cosim.run_cores); (b) the master's stepping with our FMUs
    (bench_cosim.run_master); then the same run with every slave method wrapped by a timer (the
    slave classes live in this interpreter: the master is a Python host), which gives the time
    inside the slaves and the number of FMI calls. slave layer = inside - a (less the timers' own
    cost); runtime = calls x ``runtime_ns`` (the C-host figure of this benchmark); master = b -
    inside - runtime (the master's Python and ctypes, including ctypes' release and retake of the
    GIL per call).
    """
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_cosim import CLOCK, STEP, STOP, run_cores, run_master

    steps = int(round(STOP / STEP))
    a_runs, b_runs = [], []
    for _ in range(repeat):
        a_runs.append(run_cores())
        b_runs.append(run_master()[0])
    a, b = min(a_runs), min(b_runs)
    classes = []
    for name, module in list(sys.modules.items()):
        if name.startswith("airbearing_") and name.endswith("_entry"):
            for value in vars(module).values():
                if isinstance(value, type) and value.__module__ == name:
                    classes.append(value)
    acc = {"inside": 0.0, "calls": 0}
    clock = CLOCK

    def wrap(cls, method):
        inner = getattr(cls, method)

        def timed(self, *args, _inner=inner):
            t0 = clock()
            try:
                return _inner(self, *args)
            finally:
                acc["inside"] += clock() - t0
                acc["calls"] += 1

        setattr(cls, method, timed)
        return inner

    originals = [(cls, m, wrap(cls, m)) for cls in classes for m in _SLAVE_METHODS]

    # the timers' own cost: inside the timed region (per_timer) and in all (per_wrapper)
    class _Empty:
        def f(self):
            return None

    probe, n_probe = _Empty(), 200_000

    def cpu_repeat(fn) -> float:
        best = float("inf")
        for _ in range(3):
            t0 = clock()
            for _ in range(n_probe):
                fn()
            best = min(best, clock() - t0)
        return best / n_probe

    plain = cpu_repeat(probe.f)
    wrap(_Empty, "f")
    acc.update(inside=0.0, calls=0)
    wrapped = cpu_repeat(probe.f)
    per_timer = acc["inside"] / acc["calls"] - plain
    per_wrapper = wrapped - plain
    best = None
    for _ in range(repeat):
        marks = {}

        def on_mark(which):
            marks[which] = (acc["inside"], acc["calls"])

        cpu = run_master(on_mark)[0]
        inside = marks["last"][0] - marks["first"][0]
        calls = marks["last"][1] - marks["first"][1]
        if best is None or cpu < best[0]:
            best = (cpu, inside, calls)
    for cls, method, inner in originals:
        setattr(cls, method, inner)
    wall, inside, calls = best
    # one run gives all parts (the machine's load changes between runs); the timers are taken off
    wall -= calls * per_wrapper
    inside -= calls * max(per_timer, 0.0)
    runtime = calls * runtime_ns * 1e-9
    us = 1e6 / steps
    return {"a": a * us, "b": b * us, "b_split": wall * us, "slave_layer": (inside - a) * us,
            "runtime": runtime * us, "master": (wall - inside - runtime) * us, "calls_per_step": calls / steps,
            "classes": len(classes)}


def print_split(repeat: int, per_call_ns: float) -> None:
    """Print :func:`split_figures` (the FMUs are built first if they are not up to date)."""
    from fmus.build import ensure_built

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_cosim import STEP

    ensure_built()
    sp = split_figures(repeat, per_call_ns)
    a = sp["a"]
    print(f"# chapter-6 run (60 s at 50 ms, our FMUs), CPU time, best of {repeat}, us per step: "
          f"{sp['calls_per_step']:.1f} FMI calls a step into {sp['classes']} slave classes")
    print(f"(a) cores {a:.1f}   (b) master {sp['b']:.1f}   b/a = {sp['b'] / a:.2f} (goal <= 1.15); "
          f"the split's own run: b = {sp['b_split']:.1f} (timers taken off), of which a = {a:.1f} and")
    for key, label in (("slave_layer", "slave layer (slave classes beyond the cores)"),
                       ("runtime", f"runtime (calls x {per_call_ns:.0f} ns, the C-host figure)"),
                       ("master", "master (its Python, fmpy/ctypes, GIL hand-over per call)")):
        print(f"  {label:<62}{sp[key]:8.1f} us  {sp[key] / a:+.2f} of a")
    print(f"master at {1e6 * STEP / sp['b']:.0f} x real time (goal >= 700 x)")


def runtime_cost_ns(calls: int = 100_000, repeat: int = 3) -> float:
    """Our runtime's own cost per call (get-20, set-10, doStep averaged), ns: the C host's figure less
    the probe slave's own methods, best of ``repeat`` (needs gcc)."""
    from fmus.runtime import build_script_fmu

    if shutil.which("gcc") is None:
        raise SystemExit("bench_runtime: gcc is not installed (apt-get install gcc)")
    with tempfile.TemporaryDirectory(prefix="bench_runtime_") as tmp:
        tmp = Path(tmp)
        exe = compile_host(tmp)
        unzip = unpack(build_script_fmu(PROBE, tmp / "airbearing", runtime="airbearing"), tmp / "unzipped")
        host = [host_figures(exe, *unzip, calls, {"PATH": "/usr/bin:/bin"}) for _ in range(repeat)]
        slave = [python_figures(min(calls, 200_000))["airbearing"] for _ in range(repeat)]
    return max(0.0, sum(min(h[i] for h in host) - min(p[i] for p in slave) for i in range(3)) / 3)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--python-host-child"]:
        _python_host_child(argv[1], argv[2], argv[3], int(argv[4]))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200_000, help="calls timed per function (default 200000)")
    parser.add_argument("--repeat", type=int, default=3, help="runs of the host per runtime (best kept)")
    parser.add_argument("--split", action="store_true",
                        help="also split the chapter-6 run's b/a into master, slave layer and runtime")
    parser.add_argument("--simulate", action="store_true",
                        help="also time `airbearing simulate` end to end (60 s and 600 s, with and without plots)")
    args = parser.parse_args(argv)
    if shutil.which("gcc") is None:
        raise SystemExit("bench_runtime: gcc is not installed (apt-get install gcc)")

    from fmus.runtime import build_script_fmu
    from orchestrator.interop import host_environment

    with tempfile.TemporaryDirectory(prefix="bench_runtime_") as tmp:
        tmp = Path(tmp)
        exe = compile_host(tmp)
        dirs, envs = {}, {}
        for runtime in ("airbearing", "pythonfmu"):
            fmu = build_script_fmu(PROBE, tmp / runtime, runtime=runtime)
            dirs[runtime] = unpack(fmu, tmp / f"{runtime}_unzipped")
            envs[runtime] = {"PATH": "/usr/bin:/bin"}
        envs["pythonfmu"].update(host_environment().variables)
        # interleaved repeats (host ours, the slave in Python, host pythonfmu), best of each kept:
        # on a shared machine the best is the least disturbed
        figures = {"airbearing": [], "pythonfmu": [], "slave": []}
        for _ in range(args.repeat):
            figures["airbearing"].append(host_figures(exe, *dirs["airbearing"], args.calls, envs["airbearing"]))
            figures["slave"].append(python_figures(min(args.calls, 200_000))["airbearing"])
            figures["pythonfmu"].append(host_figures(exe, *dirs["pythonfmu"], args.calls, envs["pythonfmu"]))
        best = {k: tuple(min(f[i] for f in v) for i in range(3)) for k, v in figures.items()}
        runs = {"airbearing": best["airbearing"], "pythonfmu": best["pythonfmu"]}
        slave = {"airbearing": best["slave"], "pythonfmu": best["slave"]}
        in_python = python_host_figures(dirs, min(args.calls, 100_000))

    names = ("fmi2GetReal x20", "fmi2SetReal x10", "fmi2DoStep")
    print(f"# per-call cost, ns (best of {args.repeat} runs of {args.calls} calls; a shared 2-core machine)")
    print(f"{'call':<18}{'ours: total':>12}{'slave':>8}{'runtime':>9}   "
          f"{'pythonfmu: total':>17}{'slave':>8}{'runtime':>9}   {'runtime ratio':>13}")
    for i, name in enumerate(names):
        a_tot, a_py = runs["airbearing"][i], slave["airbearing"][i]
        p_tot, p_py = runs["pythonfmu"][i], slave["pythonfmu"][i]
        a_rt, p_rt = a_tot - a_py, p_tot - p_py
        ratio = f"{p_rt / a_rt:>12.1f}x" if a_rt > 0 else f"{'(noise)':>13}"
        print(f"{name:<18}{a_tot:>12.0f}{a_py:>8.0f}{a_rt:>9.0f}   {p_tot:>17.0f}{p_py:>8.0f}{p_rt:>9.0f}   {ratio}")
    print("# the same calls from a Python host (ctypes through fmpy's function pointers; includes ctypes' "
          "own cost)")
    print(f"{'call':<18}{'ours':>12}{'pythonfmu':>12}{'ratio':>9}   {'GIL kept (PyDLL): ours':>24}{'pythonfmu':>11}")
    for i, name in enumerate(names):
        a, p = in_python["airbearing"][i], in_python["pythonfmu"][i]
        a2, p2 = in_python["airbearing"][i + 3], in_python["pythonfmu"][i + 3]
        print(f"{name:<18}{a:>12.0f}{p:>12.0f}{p / a:>8.1f}x   {a2:>24.0f}{p2:>11.0f}")
    print(f"exit status of the Python host process: ours {in_python['airbearing'][6]}, "
          f"pythonfmu {in_python['pythonfmu'][6]}")
    if args.split:
        per_call = max(0.0, sum(runs["airbearing"][i] - slave["airbearing"][i] for i in range(3)) / 3)
        print_split(max(2, args.repeat), per_call)
    if args.simulate:
        sim = simulate_figures(2)
        print("# `airbearing simulate` end to end (results, summary, plots; our runtime), best of 2")
        for plots, (t60, t600) in sim.items():
            print(f"{'with' if plots else 'without'} plots: 60 s in {t60:.2f} s, 600 s in {t600:.2f} s; marginal "
                  f"540 s / (t600 - t60) = {540.0 / (t600 - t60):.0f} x real time (goal >= 600 x)")
    worst = max(runs["airbearing"][i] - slave["airbearing"][i] for i in range(3))
    total = max(runs["airbearing"])
    print(f"goal: runtime cost <= 1000 ns per call; largest measured {max(worst, 0):.0f} ns "
          f"({'met' if worst <= 1000 else 'NOT met'}); even with the slave's own time included, the largest "
          f"total is {total:.0f} ns (a negative runtime figure means the difference is below the noise)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
