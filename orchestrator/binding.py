"""The one place that knows fmpy's internals and pythonfmu's quirks.

The master calls FMUs through the raw FMI 2.0 functions that fmpy loads (its private
``FMU2Slave._functions`` table): a ctypes call per ``fmi2Get*``/``fmi2Set*`` with
preallocated buffers is several times cheaper than fmpy's list-building wrappers. Only
this module touches that table, fmpy's logger proxy and the pythonfmu workarounds:

* **Logger routing.** fmpy's logger proxy (which formats the variadic message) keeps one
  callback for the whole process, the last one added: every instance's messages reach
  it, so it routes them by instance name to the log of the instance they belong to.
  Callbacks are kept for the life of the process: pythonfmu may call the logger after
  ``fmi2FreeInstance`` (when the slave's Python object is garbage collected).
* **Terminate after an error.** ``fmi2Terminate`` is called before ``fmi2FreeInstance``
  even after ``fmi2Error`` or ``fmi2Fatal`` (FMI 2.0 would allow only the free):
  pythonfmu needs it to release the Python state of the instance, and without it the
  process crashes later when that state is garbage collected. Its status is ignored.
* **No unloading.** A pythonfmu library embeds Python, and objects it created can outlive
  the instance; unloading the library would unmap their code. Libraries stay loaded.
"""

from __future__ import annotations

import ctypes
from collections import deque
from typing import Optional

__all__ = ["FmiInstance", "STATUS_NAMES", "FMI2_OK", "FMI2_WARNING", "FMI2_DISCARD", "FMI2_ERROR",
           "FMI2_FATAL", "FMI2_PENDING", "CTYPES"]

FMI2_OK, FMI2_WARNING, FMI2_DISCARD, FMI2_ERROR, FMI2_FATAL, FMI2_PENDING = range(6)
STATUS_NAMES = ["ok", "warning", "discard", "error", "fatal", "pending"]
#: ctypes element type of the buffer of each numeric FMI type
CTYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}
_FMI2_TERMINATED = 3          # fmi2StatusKind fmi2Terminated
_FMI2_LAST_SUCCESSFUL_TIME = 2  # fmi2StatusKind fmi2LastSuccessfulTime

_KEEP_ALIVE: list = []   # logger callbacks handed to FMUs
_LOG_ROUTES: dict = {}   # instance name -> message log of the instance with that name


def _untyped(function):
    """The same FMI function with no argument types: called with arguments that are already ctypes
    objects (the instance as ``c_void_p``, the arrays, ``c_size_t``), ctypes passes them without
    converting each at every call (about a third of a call's cost)."""
    return ctypes.CFUNCTYPE(ctypes.c_int)(ctypes.cast(function, ctypes.c_void_p).value)


class FmiInstance:
    """One FMU instance through fmpy: extraction folder, raw functions, messages.

    Parameters
    ----------
    unzipdir : str
        The FMU extracted there (by :meth:`load`).
    guid, model_identifier, instance_name : str
    """

    def __init__(self, fmu, unzipdir: str, instance_name: str) -> None:
        self.fmu = fmu
        self.unzipdir = unzipdir
        self.name = instance_name
        self.log: deque = deque(maxlen=200)
        self.c = None

    # -- life cycle ------------------------------------------------------------------
    @classmethod
    def load(cls, fmu_path: str, unzipdir: str, guid: str, model_identifier: str,
             instance_name: str) -> "FmiInstance":
        """Extract ``fmu_path`` into ``unzipdir`` (checked: orchestrator.archives) and load its library.

        Raises ArchiveError for an unsafe archive, else what fmpy raises.
        """
        from fmpy.fmi2 import FMU2Slave

        from .archives import safe_extract

        safe_extract(fmu_path, unzipdir)
        fmu = FMU2Slave(guid=guid, unzipDirectory=unzipdir, modelIdentifier=model_identifier,
                        instanceName=instance_name)
        return cls(fmu, unzipdir, instance_name)

    def instantiate(self, logging_on: bool) -> None:
        """``fmi2Instantiate`` with a logger that routes messages to :attr:`log` (raises on failure)."""
        from fmpy import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)

        log = self.log
        _LOG_ROUTES[self.name] = log

        def logger(env, instance, status, category, message):  # noqa: ARG001
            try:
                name = (instance or b"").decode("utf-8", "replace")
                _LOG_ROUTES.get(name, log).append((int(status), (category or b"").decode("utf-8", "replace"),
                                                   (message or b"").decode("utf-8", "replace")))
            except Exception:  # a logger must never raise into C
                pass

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(cb))
        except Exception:  # the proxy only formats printf arguments
            pass
        _KEEP_ALIVE.append((cb, logger))
        self.fmu.instantiate(callbacks=cb, loggingOn=logging_on)
        self._bind()

    def reuse(self) -> int:
        """Route messages here again and ``fmi2Reset`` (an instance kept by a pool); the status."""
        _LOG_ROUTES[self.name] = self.log
        self.log.clear()
        self._bind()
        return self.functions["fmi2Reset"](self.c)

    def _bind(self) -> None:
        f = self.fmu._functions
        self.functions = f
        self.c = self.fmu.component
        self.get = {"Real": f["fmi2GetReal"], "Integer": f["fmi2GetInteger"], "Boolean": f["fmi2GetBoolean"]}
        self.set = {"Real": f["fmi2SetReal"], "Integer": f["fmi2SetInteger"], "Boolean": f["fmi2SetBoolean"]}
        self.do_step = f["fmi2DoStep"]
        self.c_arg = ctypes.c_void_p(self.c)
        self.get_raw = {t: _untyped(fn) for t, fn in self.get.items()}
        self.set_raw = {t: _untyped(fn) for t, fn in self.set.items()}

    def buffer_calls(self, which: str, buffers: dict) -> tuple:
        """The per-step ``fmi2Get*`` (``which="get"``) or ``fmi2Set*`` (``"set"``) calls of numeric buffers
        (type -> object with ``vrs``, ``n``, ``values``): ``(function, *arguments, type)`` each, the
        arguments converted to ctypes once (call ``function(*arguments)``; the status is returned)."""
        raw = self.get_raw if which == "get" else self.set_raw
        return tuple((raw[t], self.c_arg, b.vrs, ctypes.c_size_t(b.n), b.values, t) for t, b in buffers.items())

    def setup_experiment(self, t0: float) -> int:
        return self.functions["fmi2SetupExperiment"](self.c, 0, 0.0, t0, 0, 0.0)

    def enter_initialization_mode(self) -> int:
        return self.functions["fmi2EnterInitializationMode"](self.c)

    def exit_initialization_mode(self) -> int:
        return self.functions["fmi2ExitInitializationMode"](self.c)

    def terminate(self) -> int:
        return self.functions["fmi2Terminate"](self.c)

    def free(self) -> None:
        """``fmi2Terminate`` (status ignored, see the module docstring), then ``fmi2FreeInstance``."""
        try:
            self.functions["fmi2Terminate"](self.c)
        finally:
            self.functions["fmi2FreeInstance"](self.c)

    def free_only(self) -> None:
        """``fmi2FreeInstance`` of a terminated instance (a pool's)."""
        self.functions["fmi2FreeInstance"](self.c)

    # -- values that are not numeric buffers -------------------------------------------
    def set_values(self, type_: str, vrs: list, values: list) -> None:
        """Set start values of any type through fmpy's checked wrappers (raises with ``.status``)."""
        if type_ == "Real":
            self.fmu.setReal(vrs, values)
        elif type_ in ("Integer", "Enumeration"):
            self.fmu.setInteger(vrs, values)
        elif type_ == "Boolean":
            self.fmu.setBoolean(vrs, values)
        else:
            self.fmu.setString(vrs, values)

    def get_strings(self, vrs) -> list:
        """String values (fmpy's wrapper decodes them; raises with ``.status``)."""
        return [v if isinstance(v, str) else v.decode("utf-8", "replace") for v in self.fmu.getString(list(vrs))]

    def set_strings(self, vrs, values) -> None:
        self.fmu.setString(list(vrs), list(values))

    # -- status after a step -------------------------------------------------------------
    def terminated(self) -> Optional[float]:
        """After ``fmi2Discard``: the last successful time if the FMU says it terminated, else None."""
        flag = ctypes.c_int(0)
        status = self.functions["fmi2GetBooleanStatus"](self.c, _FMI2_TERMINATED, ctypes.byref(flag))
        if status > FMI2_WARNING or not flag.value:
            return None
        t = ctypes.c_double(float("nan"))
        status = self.functions["fmi2GetRealStatus"](self.c, _FMI2_LAST_SUCCESSFUL_TIME, ctypes.byref(t))
        return t.value if status <= FMI2_WARNING else float("nan")

    # -- messages ------------------------------------------------------------------------
    def messages(self) -> list[str]:
        """The FMU's error/warning messages, else its last message (no tracebacks)."""
        picked = [m for s, cat, m in self.log if s >= 1 and cat != "logAll" and m.strip()]
        # pythonfmu adds a generic line to every Python exception; keep it only if it is all there is
        specific = [m for m in picked if not m.startswith("Fatal py exception encountered")]
        picked = specific or picked
        if not picked:
            picked = [m for s, cat, m in self.log if cat != "logAll" and m.strip()][-1:]
        return [" ".join(m.split()) for m in picked[-3:]]
