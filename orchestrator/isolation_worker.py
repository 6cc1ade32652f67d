"""The worker process of an isolated FMU: one :class:`~orchestrator.slaves.FmuSlave`, driven by requests.

Started by :class:`orchestrator.isolation.IsolatedSlave` as a clean interpreter::

    python -m orchestrator.isolation_worker CHANNEL_FD FOLDER

``CHANNEL_FD`` is its end of a Unix socket pair; ``FOLDER`` its temporary folder (its
``TMPDIR``), which the master removes, or the worker itself if the master is gone.

The values do not travel on the socket. Each session (LOAD .. CLOSE) has a **shared block**
(a ``memfd`` made by the master's slave, passed with the LOAD request as ``SCM_RIGHTS``): its
first 64 bytes are the header (:data:`REQUEST` at 0, :data:`REPLY` at :data:`REPLY_AT`, the
phase byte at :data:`PHASE_AT`), then the slave's numeric input buffers and output buffers,
at the offsets the LOAD request lists, 8-byte aligned. On both sides the slave's
:class:`~orchestrator.slaves.Buffer` arrays *are* those areas: the master's links copy into
the worker's input buffers, the worker's ``fmi2Get*`` writes into the master's output
buffers, and nothing is copied or pickled per step. The socket carries only the wake-ups:

* a request is one byte, its operation (``op | MESSAGE`` when a length-prefixed pickle
  follows: the LOAD spec, PREPARE's arguments, the String inputs), the header ``(op, flags,
  t, h, t_write, t_read)`` written before it;
* a reply is one byte, ``OK`` or ``ERROR`` (``| MESSAGE`` when a pickle follows: the error,
  the final values, the String outputs, a deferred error), the header ``(flags, value)``
  written before it: ``HAS_OUTPUTS`` (the output buffers hold the outputs), ``ENDED`` (the
  step ended the simulation at time ``value``), ``DEFERRED`` (getting the outputs after the
  step failed: the master raises that error at its next ``read``, where its own process
  would have met it).

A request with ``HAS_INPUTS`` first sets the inputs (``fmi2Set*`` at ``t_write``, as the
master's ``write`` would have), then makes its own call: the FMU sees the same calls, in
the same order, as in the master's process. Before each FMI call the worker writes which
call it is entering into the phase byte, so that when it dies the master names the call.
The worker exits when the channel closes (the master ended or died), when its parent
process changes (the master was killed while the FMU hangs), or after a CLOSE without KEEP.
It always leaves by ``os._exit`` (pythonfmu may crash at interpreter exit after an exception
inside an FMU); SIGINT is ignored (the master handles Ctrl-C and closes the channel).
"""

from __future__ import annotations

import mmap
import os
import pickle
import signal
import socket
import struct
import sys
import threading
from typing import Optional

#: request header at offset 0: op, flags, t, h, t_write (of the inputs), t_read (of the outputs after a STEP)
REQUEST = struct.Struct("<BBdddd")
#: reply header at REPLY_AT: flags, value
REPLY = struct.Struct("<Bd")
REPLY_AT = 40
#: the call the worker is in (one byte)
PHASE_AT = 56
#: where the buffers start in the shared block
AREAS_AT = 64

# operations (one per protocol call of orchestrator.slaves.Slave)
LOAD, INSTANTIATE, PARAMETERS, PREPARE, ENTER_INIT, EXIT_INIT, READ, STEP, FINAL, CLOSE = range(1, 11)
#: what the master calls each operation in a message
CALLS = {LOAD: "loading the FMU", INSTANTIATE: "fmi2Instantiate", PARAMETERS: "setting the parameters",
         PREPARE: "preparing the buffers",
         ENTER_INIT: "fmi2SetupExperiment/fmi2EnterInitializationMode", EXIT_INIT: "fmi2ExitInitializationMode",
         READ: "fmi2Get*", STEP: "fmi2DoStep", FINAL: "fmi2Get* (final values)",
         CLOSE: "fmi2Terminate/fmi2FreeInstance"}
#: phase byte: setting the inputs of a request (before its own call, whose code is its op)
SETTING_INPUTS = 100
SETTING_CALL = "fmi2Set* (the inputs)"
IDLE = 0

#: in a wake-up byte: a length-prefixed pickle follows on the socket
MESSAGE = 0x80
# request flags
HAS_INPUTS, WANT_OUTPUTS, LOGGING_ON, KEEP = 1, 2, 4, 8
# reply status (the wake-up byte without MESSAGE) and flags
OK, ERROR = 0, 1
HAS_OUTPUTS, ENDED, DEFERRED = 1, 2, 4
#: first message of a worker: it started and imported what it needs
HELLO = b"airbearing-isolation-worker-2"


def layout(inputs: dict, outputs: dict) -> tuple[list, int]:
    """Where each numeric buffer lives in the shared block: ``[(side, type, offset, n), ...]`` and the
    block's size (whole pages), for the :class:`~orchestrator.slaves.Buffer` dicts of a slave."""
    import ctypes

    areas, off = [], AREAS_AT
    for side, buffers in (("in", inputs), ("out", outputs)):
        for type_, buf in buffers.items():
            areas.append((side, type_, off, buf.n))
            off += (ctypes.sizeof(buf.values) + 7) // 8 * 8
    return areas, (off + mmap.PAGESIZE - 1) // mmap.PAGESIZE * mmap.PAGESIZE


def place(shm: mmap.mmap, areas: list, inputs: dict, outputs: dict) -> None:
    """Make the buffers' arrays the areas of the shared block (before any link or raw call uses them)."""
    from .binding import CTYPES

    for side, type_, off, n in areas:
        buf = (inputs if side == "in" else outputs)[type_]
        if buf.n != n:
            raise ValueError(f"the shared block's {side}put area of type {type_} holds {n} values, the slave {buf.n}")
        buf.values = (CTYPES[type_] * n).from_buffer(shm, off)


class Channel:
    """The wake-up bytes and the occasional length-prefixed pickle on a stream socket.

    Strictly request and reply: a side never sends before the other's reply, so a receive
    never reads into the next request.
    """

    _HEAD = struct.Struct("<I")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._one = bytearray(1)
        self._timeout: Optional[float] = None
        sock.settimeout(None)

    def _settimeout(self, timeout: Optional[float]) -> None:
        if timeout != self._timeout:
            self.sock.settimeout(timeout)
            self._timeout = timeout

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def send_with_fd(self, data: bytes, fd: int) -> None:
        """``data`` with a file descriptor (``SCM_RIGHTS``) attached to its first byte."""
        sent = self.sock.sendmsg([data], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, struct.pack("i", fd))])
        if sent < len(data):
            self.sock.sendall(data[sent:])

    @classmethod
    def framed(cls, data: bytes) -> bytes:
        return cls._HEAD.pack(len(data)) + data

    def wait(self, timeout: Optional[float] = None) -> int:
        """The next wake-up byte; ``TimeoutError`` after ``timeout`` s without one, ``EOFError`` at the end."""
        self._settimeout(timeout)
        if not self.sock.recv_into(self._one, 1):
            raise EOFError
        return self._one[0]

    def wait_with_fd(self) -> tuple[int, Optional[int]]:
        """The next wake-up byte and the file descriptor sent with it, if any."""
        self._settimeout(None)
        data, fds, _, _ = socket.recv_fds(self.sock, 1, 1)
        if not data:
            for fd in fds:
                os.close(fd)
            raise EOFError
        return data[0], (fds[0] if fds else None)

    def recv_exact(self, n: int, timeout: Optional[float] = None) -> bytes:
        self._settimeout(timeout)
        buf = bytearray(n)
        view, got = memoryview(buf), 0
        while got < n:
            k = self.sock.recv_into(view[got:])
            if not k:
                raise EOFError
            got += k
        return bytes(buf)

    def recv_message(self, timeout: Optional[float] = None) -> bytes:
        """A length-prefixed message (after a wake-up byte with ``MESSAGE``)."""
        n = self._HEAD.unpack(self.recv_exact(4, timeout))[0]
        return self.recv_exact(n, timeout)

    def close(self) -> None:
        self.sock.close()


class _Worker:
    """The worker's state: the slave of the current session and its shared block, its pool."""

    def __init__(self, conn: Channel) -> None:
        from .slaves import InstancePool

        self.conn = conn
        self.pool = InstancePool()
        self.slave = None
        self.shm: Optional[mmap.mmap] = None
        self.phase = bytearray(PHASE_AT + 1)  # until a session's block is mapped

    # -- a session: LOAD .. CLOSE ---------------------------------------------------------------
    def load(self, spec: dict, fd: Optional[int]) -> None:
        from .model_description import load_fmu_info
        from .slaves import FmuSlave, Link
        from .system import Component

        if fd is None:
            raise ValueError("the LOAD request came without its shared block")
        try:
            self.shm = mmap.mmap(fd, os.fstat(fd).st_size)
        finally:
            os.close(fd)
        self.phase = self.shm
        info = load_fmu_info(spec["path"], spec["name"])
        comp = Component(spec["name"], info.path, dict(spec["parameters"]), spec["nonfinite_ok"])
        slave = FmuSlave(comp, info, self.pool if spec["pooled"] else None)
        slave.bind([info.variables[n] for n in spec["outputs"]], [info.variables[n] for n in spec["inputs"]])
        place(self.shm, spec["areas"], slave.inputs, slave.outputs)
        # the String inputs arrive in a list, linked to the slave's own as the master's links would be
        self.wire_strings = [""] * len(slave.string_inputs)
        for i in range(len(slave.string_inputs)):
            slave.add_link(Link(slave.string_in_values, i, self.wire_strings, i, "string"))
        self.slave = slave
        slave.load()

    def close(self, keep: bool) -> None:
        slave, self.slave = self.slave, None
        try:
            if slave is not None:
                slave.close()
        finally:
            if not keep:
                self.pool.close()
            del slave
            shm, self.shm = self.shm, None
            self.phase = bytearray(PHASE_AT + 1)
            if shm is not None:
                try:
                    shm.close()
                except BufferError:  # a buffer still exported: unmapped when collected
                    pass

    # -- one request -----------------------------------------------------------------------------
    def handle(self, op_byte: int, fd: Optional[int]) -> tuple[int, Optional[bytes], bool]:
        """Serve one request: the reply's status byte, its message (or None), whether the worker stays."""
        op = op_byte & ~MESSAGE
        arg = pickle.loads(self.conn.recv_message()) if op_byte & MESSAGE else None
        if op == LOAD:
            self.load(arg, fd)
            REPLY.pack_into(self.shm, REPLY_AT, 0, 0.0)
            return OK, None, True
        if fd is not None:
            os.close(fd)
        if self.slave is None and op == CLOSE:
            return OK, None, False
        shm, slave = self.shm, self.slave
        _, flags, t, h, t_write, t_read = REQUEST.unpack_from(shm)
        phase = self.phase
        stay = True
        value, out_flags, body = 0.0, 0, None
        if flags & HAS_INPUTS:
            if self.wire_strings:
                self.wire_strings[:] = arg
            phase[PHASE_AT] = SETTING_INPUTS
            slave.write(t_write)
        phase[PHASE_AT] = op
        if op == STEP:
            last = slave.step(t, h)
            if last is not None:
                out_flags |= ENDED
                value = last
            elif flags & WANT_OUTPUTS:
                phase[PHASE_AT] = READ
                try:
                    slave.read(t_read)
                    out_flags |= HAS_OUTPUTS
                except Exception as exc:  # met by the master at its read after the step, not now
                    out_flags |= DEFERRED
                    body = _pickled(exc, slave.name)
        elif op == READ:
            slave.read(t)
            out_flags |= HAS_OUTPUTS
        elif op == INSTANTIATE:
            slave.instantiate(bool(flags & LOGGING_ON))
        elif op == PARAMETERS:
            slave.apply_parameters(t)
        elif op == PREPARE:
            check_finite, step = arg
            slave.prepare(check_finite, step)
        elif op == ENTER_INIT:
            slave.enter_init(t)
        elif op == EXIT_INIT:
            slave.exit_init(t)
        elif op == FINAL:
            body = pickle.dumps(slave.final_values(t))
        elif op == CLOSE:
            stay = bool(flags & KEEP)
            self.close(stay)
            return OK, None, stay
        else:
            raise ValueError(f"unknown request {op}")
        if out_flags & HAS_OUTPUTS and slave.string_outputs:
            body = pickle.dumps(list(slave.string_values))
        phase[PHASE_AT] = IDLE
        REPLY.pack_into(shm, REPLY_AT, out_flags, value)
        return OK, body, stay


def _pickled(exc: BaseException, name: str) -> bytes:
    """A failure as the master will raise it: a CosimError (others wrapped in a StepError naming the component)."""
    from .errors import CosimError, StepError

    if not isinstance(exc, CosimError):
        exc = StepError(f"component {name!r}: the isolated FMU's worker failed: {type(exc).__name__}: {exc}",
                        component=name)
    try:
        return pickle.dumps(exc)
    except Exception:  # an attribute that does not pickle: keep the message
        return pickle.dumps(StepError(str(exc), component=getattr(exc, "component", None),
                                      time=getattr(exc, "time", None)))


def _watch_parent(parent: int, folder: str) -> None:
    """Leave when the master is gone, even while the FMU hangs in a call (no orphans), removing
    the temporary folder the master can no longer remove."""
    import shutil
    import time

    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            shutil.rmtree(folder, ignore_errors=True)
            os._exit(70)


def main(argv: list[str]) -> None:
    """Serve requests on the channel given by ``argv`` until it closes or a CLOSE says leave."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Channel(socket.socket(fileno=int(argv[0])))
    parent = os.getppid()
    threading.Thread(target=_watch_parent, args=(parent, argv[1]), daemon=True, name="parent-watch").start()
    worker = _Worker(conn)
    conn.send(Channel.framed(HELLO))
    while True:
        try:
            # between sessions the next request (LOAD) brings its shared block
            op_byte, fd = conn.wait_with_fd() if worker.slave is None else (conn.wait(), None)
        except (EOFError, OSError):
            break  # the master ended or died
        try:
            status, body, stay = worker.handle(op_byte, fd)
        except BaseException as exc:  # every failure goes back to the master
            worker.phase[PHASE_AT] = IDLE
            name = worker.slave.name if worker.slave is not None else "?"
            status, body, stay = ERROR, _pickled(exc, name), True
        try:
            if body is None:
                conn.send(bytes((status,)))
            else:
                conn.send(bytes((status | MESSAGE,)) + Channel.framed(body))
        except OSError:
            break
        if not stay:
            break
    try:
        worker.close(keep=False)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])
