"""FMU isolation: a component's FMU in a worker process of its own (docs/isolation.md).

:class:`IsolatedSlave` implements the slave protocol of :mod:`orchestrator.slaves` on the
master's side. It keeps the same :class:`~orchestrator.slaves.Buffer` objects and
:class:`~orchestrator.slaves.Link` objects as an in-process slave (so the links, the
recorder and the two algorithms are unchanged) and turns each protocol call into one
request to a worker process (:mod:`orchestrator.isolation_worker`) that owns a real
:class:`~orchestrator.slaves.FmuSlave`. The buffers' arrays live in a shared block (a
``memfd``) that the worker's slave uses as its own buffers, so a request is a header in the
block and one wake-up byte, and its reply one byte (the wire format is in
:mod:`orchestrator.isolation_worker`). Two things keep a communication step at one round
trip per slave:

* ``write(t)`` copies the links into the input buffers (in the block) and marks them
  pending; the next request says so, and the worker sets them before its own call (the FMU
  sees the calls in the order it would in the master's process);
* ``step`` asks for the outputs after the step in the same request once the slave has seen
  that the master reads it right after stepping (learnt at the first step: the execution's
  pattern is the same at every step), so that read costs no message.

A crash, ``os._exit`` or signal in the worker is seen as the end of the channel, and a hang
as a reply that does not come within the step timeout (the worker is then killed); both
raise :class:`~orchestrator.errors.IsolatedFmuError` naming the component, the call and the
time. The worker is a clean interpreter (``python -m orchestrator.isolation_worker``), not
a fork; its temporary files (the extracted FMU) live in a folder of the master's, removed
when the worker ends however it ends.
"""

from __future__ import annotations

import mmap
import os
import pickle
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from typing import Iterable, Optional, Union

from fmus.build import PROJECT_AUTHOR  # the author our slaves declare: our FMUs told from others'

from . import isolation_worker as wire
from .errors import FmuLoadError, IsolatedFmuError, StepError, UnknownComponentError, suggest
from .model_description import FmuInfo
from .slaves import InstancePool, Slave
from .system import Component, SignalTable, System

__all__ = ["IsolatedSlave", "WorkerProcess", "apply_isolation", "built_by_this_project", "default_isolation",
           "START_TIMEOUT_S"]

#: seconds a worker may take to start (a fresh interpreter importing numpy and fmpy)
START_TIMEOUT_S = 60.0


class WorkerProcess:
    """One worker process and its channel; kept by an :class:`InstancePool` between runs.

    Parameters
    ----------
    name : str
        The component's name (for messages).

    Attributes
    ----------
    unzipdir : str
        The worker's temporary folder (its ``TMPDIR``: the FMU is extracted there), removed
        with :meth:`free_only` or :meth:`end` (what an :class:`InstancePool` asks of what it keeps).
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.unzipdir = tempfile.mkdtemp(prefix=f"cosim_isolated_{name}_")
        parent, child = socket.socketpair()
        env = dict(os.environ, TMPDIR=self.unzipdir)
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "orchestrator.isolation_worker", str(child.fileno()), self.unzipdir],
                pass_fds=(child.fileno(),), stdin=subprocess.DEVNULL, env=env)
        except BaseException:
            parent.close()
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            raise
        finally:
            child.close()
        self.conn = wire.Channel(parent)
        #: a request was sent and its reply not read (an interrupted wait): the channel is out of step
        self.busy = False

    # -- exchange ----------------------------------------------------------------------------
    def wait_hello(self) -> None:
        """Wait until the worker has started (:data:`START_TIMEOUT_S`)."""
        try:
            hello = self.conn.recv_message(START_TIMEOUT_S)
        except TimeoutError:
            self.kill()
            raise OSError(f"the worker process did not start within {START_TIMEOUT_S:g} s") from None
        except EOFError:
            raise OSError(f"the worker process ended as it started ({self.how_it_ended()[0]})") from None
        if hello != wire.HELLO:
            self.kill()
            raise OSError(f"the worker process said {hello[:40]!r} instead of hello")

    def alive(self) -> bool:
        return self.process.poll() is None

    def kill(self) -> None:
        """SIGKILL the worker and reap it."""
        if self.process.poll() is None:
            self.process.kill()
        try:
            self.process.wait(10.0)
        except subprocess.TimeoutExpired:  # pragma: no cover - a process SIGKILL does not end
            pass

    def how_it_ended(self) -> tuple[str, Optional[int], Optional[str]]:
        """``("exited with status 3", 3, None)`` or ``("killed by signal 11, SIGSEGV", None, "SIGSEGV")``."""
        try:
            rc = self.process.wait(10.0)
        except subprocess.TimeoutExpired:
            self.kill()
            rc = self.process.returncode
        if rc is not None and rc < 0:
            try:
                sig = signal.Signals(-rc).name
            except ValueError:
                sig = f"signal {-rc}"
            return f"killed by signal {-rc}, {sig}", None, sig
        return f"exited with status {rc}", rc, None

    # -- ending ------------------------------------------------------------------------------
    def end(self, timeout: float = 10.0) -> None:
        """Close the channel, let the worker leave (killed after ``timeout``), remove its folder."""
        try:
            self.conn.close()
        except OSError:
            pass
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
        shutil.rmtree(self.unzipdir, ignore_errors=True)

    def free_only(self) -> None:
        """End a worker kept by a pool (its instances are freed by the worker as it leaves)."""
        self.end()


def _shared_block(name: str, size: int) -> tuple[int, mmap.mmap]:
    """An anonymous shared block (a ``memfd``: no name, no file, gone with its last mapping,
    however the processes end) of ``size`` bytes: its descriptor and the master's mapping."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create(f"airbearing-isolated-{name}", os.MFD_CLOEXEC)
    else:  # pragma: no cover - POSIX without memfd: an unlinked temporary file
        with tempfile.TemporaryFile() as f:
            fd = os.dup(f.fileno())
    try:
        os.ftruncate(fd, size)
        return fd, mmap.mmap(fd, size)
    except BaseException:
        os.close(fd)
        raise


class IsolatedSlave(Slave):
    """A component's FMU in a worker process, behind the slave protocol (see the module docstring).

    Parameters
    ----------
    comp : Component
    info : FmuInfo
    pool : InstancePool, optional
        Keep the worker (and, in it, the FMU instance) for the next run after a good run.
    step_timeout : float, optional
        Seconds every call may take before the worker is killed (None: no limit; a dead
        worker is still detected at once).
    """

    def __init__(self, comp: Component, info: FmuInfo, pool: Optional[InstancePool] = None,
                 step_timeout: Optional[float] = None) -> None:
        super().__init__(comp, info)
        self.pool = pool
        self.step_timeout = step_timeout
        self.worker: Optional[WorkerProcess] = None
        self.loaded = False
        self._shm: Optional[mmap.mmap] = None
        self._shm_fd: Optional[int] = None
        self._areas: list = []
        self._pending = False   # inputs copied here and not yet set
        self._t_write = 0.0
        self._stepped = False   # the last request was a step (no write since)
        self._prefetch = False  # ask for the outputs with every step
        self._fresh = False     # the outputs of the last step are in the buffers
        self._deferred: Optional[BaseException] = None
        self._t0 = 0.0
        self._h = 1.0

    @property
    def key(self) -> tuple:
        return ("isolated",) + InstancePool.key(self.name, self.info)

    def bind(self, outputs: list, inputs: list) -> None:
        """Allocate the buffers as any slave, then move their arrays into the shared block."""
        super().bind(outputs, inputs)
        self._close_block()
        self._areas, size = wire.layout(self.inputs, self.outputs)
        self._shm_fd, self._shm = _shared_block(self.name, size)
        wire.place(self._shm, self._areas, self.inputs, self.outputs)

    def _close_block(self) -> None:
        if self._shm_fd is not None:
            os.close(self._shm_fd)
            self._shm_fd = None
        # the mapping goes when the buffers that export it go (the recorder may hold them)
        self._shm = None

    # -- the channel -------------------------------------------------------------------------
    def _phase_call(self) -> Optional[str]:
        """The call the worker was in, as it wrote before making it (None if idle)."""
        code = self._shm[wire.PHASE_AT]
        if code == wire.SETTING_INPUTS:
            return wire.SETTING_CALL
        return wire.CALLS.get(code)

    def _request(self, op: int, t: float, h: float = 0.0, flags: int = 0, arg=None,
                 t_read: float = 0.0) -> tuple[int, float, Optional[bytes]]:
        """One round trip: header, wake-up byte, wait for the reply's (step timeout); raise the worker's error."""
        worker = self.worker
        if self._pending and op not in (wire.LOAD, wire.CLOSE):
            flags |= wire.HAS_INPUTS
            self._pending = False
            if self.string_inputs:
                arg = list(self.string_in_values)
        shm = self._shm
        wire.REQUEST.pack_into(shm, 0, op, flags, t, h, self._t_write, t_read)
        timeout = self.step_timeout
        try:
            worker.busy = True
            if op == wire.LOAD:
                worker.conn.send_with_fd(bytes((op | wire.MESSAGE,)) + wire.Channel.framed(pickle.dumps(arg)),
                                         self._shm_fd)
            elif arg is None:
                worker.conn.send(bytes((op,)))
            else:
                worker.conn.send(bytes((op | wire.MESSAGE,)) + wire.Channel.framed(pickle.dumps(arg)))
            status = worker.conn.wait(timeout)
            body = worker.conn.recv_message(timeout) if status & wire.MESSAGE else None
            worker.busy = False
        except TimeoutError:
            what = self._phase_call() or wire.CALLS[op]
            worker.kill()
            self.failed_status = 4
            raise IsolatedFmuError(
                f"component {self.name!r}: {what} did not return within the step timeout of {timeout:g} s at "
                f"t = {t:.6g} s (its process was killed)", component=self.name, time=t, call=what,
                cause="timeout", signal="SIGKILL") from None
        except (EOFError, OSError):
            what = self._phase_call() or wire.CALLS[op]
            how, status, sig = worker.how_it_ended()
            self.failed_status = 4
            raise IsolatedFmuError(f"component {self.name!r}: the FMU's process died during {what} at "
                                   f"t = {t:.6g} s ({how})", component=self.name, time=t, call=what,
                                   cause="died", exit_status=status, signal=sig) from None
        if status & ~wire.MESSAGE == wire.ERROR:
            exc = pickle.loads(body)
            if isinstance(exc, StepError) and exc.status is not None:
                self.failed_status = max(self.failed_status, exc.status)
            else:
                self.failed_status = max(self.failed_status, 3)
            raise exc
        out_flags, value = wire.REPLY.unpack_from(shm, wire.REPLY_AT)
        return out_flags, value, body

    def _take_strings(self, body: Optional[bytes]) -> None:
        if self.string_outputs:
            self.string_values[:] = pickle.loads(body)

    # -- the protocol ------------------------------------------------------------------------
    def load(self) -> None:
        if self.pool is not None:
            worker = self.pool.take(self.key)
            if worker is not None and not worker.alive():
                worker.end()
                worker = None
            if worker is None:
                self.pool.loads += 1
            else:
                self.pool.resets += 1
        else:
            worker = None
        if worker is None:
            try:
                worker = WorkerProcess(self.name)
                self.worker = worker
                worker.wait_hello()
            except OSError as exc:
                raise FmuLoadError(f"component {self.name!r}: cannot start the worker process of its isolated "
                                   f"FMU: {exc}", component=self.name) from exc
        self.worker = worker
        spec = {"name": self.name, "path": str(self.info.path), "parameters": dict(self.comp.parameters),
                "nonfinite_ok": self.comp.nonfinite_ok, "pooled": self.pool is not None, "areas": self._areas,
                "outputs": [n for b in self.outputs.values() for n in b.names] + [v.name for v in self.string_outputs],
                "inputs": [n for b in self.inputs.values() for n in b.names] + [v.name for v in self.string_inputs]}
        self._request(wire.LOAD, 0.0, arg=spec)
        os.close(self._shm_fd)  # the worker has its own descriptor of the block now
        self._shm_fd = None
        self.loaded = True

    def instantiate(self, logging_on: bool) -> None:
        self._request(wire.INSTANTIATE, 0.0, flags=wire.LOGGING_ON if logging_on else 0)

    def apply_parameters(self, t0: float) -> None:
        self._request(wire.PARAMETERS, t0)

    def prepare(self, check_finite: bool, step: float) -> None:
        """The worker's slave checks the outputs; here ``write`` copies the links, ``read`` asks."""
        self._request(wire.PREPARE, 0.0, arg=(bool(check_finite), float(step)))
        self._h = step
        copy_links = self._make_writer()  # no raw calls here: the links only, into the shared block

        def write(t: float) -> None:
            copy_links(t)
            self._pending = True
            self._t_write = t
            self._stepped = False

        def read(t: float) -> None:
            if self._stepped:
                self._stepped = False
                if self._deferred is not None:
                    exc, self._deferred = self._deferred, None
                    raise exc
                if self._fresh:
                    self._fresh = False
                    return
                self._prefetch = True  # read right after a step: ask with the next steps
            _, _, body = self._request(wire.READ, t)
            self._take_strings(body)

        self.write = write
        self.read = read

    def enter_init(self, t0: float) -> None:
        self._t0 = t0
        self._request(wire.ENTER_INIT, t0)

    def exit_init(self, t0: float) -> None:
        self._request(wire.EXIT_INIT, t0)

    def step(self, t: float, h: float) -> Optional[float]:
        flags, t_read = 0, 0.0
        if self._prefetch:
            flags = wire.WANT_OUTPUTS
            # the time of the next row as the execution computes it: t0 + (k + 1) h
            t_read = self._t0 + (round((t - self._t0) / self._h) + 1) * self._h
        out_flags, value, body = self._request(wire.STEP, t, h, flags=flags, t_read=t_read)
        self._stepped = True
        self._fresh = bool(out_flags & wire.HAS_OUTPUTS)
        if self._fresh:
            self._take_strings(body)
        elif out_flags & wire.DEFERRED:
            self._deferred = pickle.loads(body)
            if isinstance(self._deferred, StepError) and self._deferred.status is not None:
                self.failed_status = max(self.failed_status, self._deferred.status)
        return value if out_flags & wire.ENDED else None

    def final_values(self, t: float) -> dict:
        _, _, body = self._request(wire.FINAL, t)
        return pickle.loads(body)

    def close(self) -> None:
        """After a good run with a pool: the worker gives its instance back and waits for the next run;
        otherwise it frees the instance and leaves (a dead or killed worker is only reaped)."""
        worker = self.worker
        if worker is None:
            self._close_block()
            return
        keep = self.pool is not None and self.loaded and self.failed_status <= 1
        if worker.busy:  # a wait was interrupted (Ctrl-C): its reply would answer the next request
            worker.kill()
        try:
            if worker.alive():
                self._pending = False
                self._request(wire.CLOSE, 0.0, flags=wire.KEEP if keep else 0)
            else:
                keep = False
        except Exception:
            keep = False
            raise
        finally:
            self.worker = None
            self._close_block()
            if keep:
                self.pool.give(self.key, worker)
            else:
                worker.end()

    def fail(self, what: str, status: int, t: float, variable: Optional[str] = None) -> StepError:
        self.failed_status = max(self.failed_status, status)
        return StepError(f"component {self.name!r}: {what} failed at t = {t:.6g} s", component=self.name,
                         variable=variable, time=t, status=status)


# -- which components to isolate ---------------------------------------------------------------

def built_by_this_project(info: FmuInfo) -> bool:
    """Whether an FMU's model description names this project as its author (our fmus/* FMUs)."""
    description = info.description
    return getattr(description, "author", None) == PROJECT_AUTHOR


def default_isolation(system: System) -> list[str]:
    """The components isolated by default where isolation is the default: every FMU not built
    by this project (signal tables excluded), in the system's order."""
    return [name for name, comp in system.components.items()
            if not isinstance(comp, SignalTable) and not built_by_this_project(system.info(name))]


def apply_isolation(system: System, names: Union[str, Iterable[str], None]) -> list[str]:
    """Mark components to run isolated: ``"all"`` (every FMU), ``"default"`` (:func:`default_isolation`),
    or names; the names marked.

    Raises
    ------
    UnknownComponentError
        For a name the system does not have (with suggestions).
    ValueError
        For a signal table (it has no FMU to isolate).
    """
    if names is None:
        return []
    if isinstance(names, str):
        if names == "all":
            names = [n for n, c in system.components.items() if not isinstance(c, SignalTable)]
        elif names == "default":
            names = default_isolation(system)
        else:
            names = [n.strip() for n in names.split(",") if n.strip()]
            if not names:  # "" or ",": an unset shell variable, most likely; isolating nothing silently is not asked
                raise UnknownComponentError("isolate names no component: give component names, all or default")
    names = list(dict.fromkeys(names))
    for name in names:
        if name not in system.components:
            raise UnknownComponentError(f"cannot isolate {name!r}: the system has no such component"
                                        + suggest(name, system.components), component=name)
        if isinstance(system.components[name], SignalTable):
            raise ValueError(f"cannot isolate {name!r}: it is a signal table, not an FMU")
    for name in names:
        system.components[name].isolate = True
    return names
