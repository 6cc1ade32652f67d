"""Driving one FMU through FMI 2.0 for identification: a session with save and restore.

The loop analysis identifies the components of a run from their FMUs, not from our source
code: it sets inputs, steps, reads outputs, and goes back to a saved point between probes.
:class:`FmuSession` is that one protocol, over :class:`fmpy.fmi2.FMU2Slave` directly (not
through the master): load, instantiate, set the run's parameters, initialise, then
``set`` / ``get`` / ``step`` / ``save`` / ``restore``.

``restore`` uses ``fmi2SetFMUstate`` when the FMU offers it (``canGetAndSetFMUstate``);
otherwise the FMU is reset (``fmi2Reset``), initialised again with the same parameters
and the inputs and steps made since initialisation up to the saved point are replayed
(re-instantiating it when ``fmi2Reset`` fails). Either way the next probe starts from the
same state; which one was used is in :attr:`FmuSession.restore_method`.

Feedthrough (docs/timing.md) is read from the model description: an output whose
``ModelStructure`` entry lists no dependencies attribute depends on every input (fmpy
gives ``None``), an empty list on none.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

__all__ = ["ProbeError", "FmuSession", "declared_dependencies"]


class ProbeError(RuntimeError):
    """An FMU could not be driven for identification (names the component and what failed)."""

    def __init__(self, component: str, message: str) -> None:
        self.component = component
        super().__init__(f"{component}: {message}")


def declared_dependencies(md, output: str) -> Optional[list[str]]:
    """Inputs an output depends on per ``ModelStructure``: a list of names, or None for "all inputs".

    Parameters
    ----------
    md : fmpy ModelDescription
    output : str
        Output variable name.

    Returns
    -------
    list of str or None
        None when the model description gives no ``dependencies`` attribute (FMI 2.0: the
        output may depend on every input) or does not list the output.
    """
    for unknown in md.outputs:
        if unknown.variable.name == output:
            if unknown.dependencies is None:
                return None
            return [v.name for v in unknown.dependencies if v.causality == "input"]
    return None


class FmuSession:
    """One instance of an FMU, initialised with given parameters, for probing.

    Parameters
    ----------
    path : Path
        The ``.fmu`` file.
    component : str
        Name used in messages (the component's name in the system).
    parameters : mapping, optional
        Start values to set before initialisation (name -> value); names the FMU lacks are
        skipped and listed in :attr:`skipped_parameters`.
    start_time : float
        ``t0`` (s).
    aliases : mapping, optional
        Interface name -> the FMU's own name (a replacement's name mapping, recorded in the
        run's ``summary.json``): the probe asks for ``phi`` and reaches the FMU's variable.

    Raises
    ------
    ProbeError
        The FMU cannot be loaded, instantiated or initialised.
    """

    def __init__(self, path: Path, component: str, parameters: Optional[Mapping[str, Any]] = None,
                 start_time: float = 0.0, aliases: Optional[Mapping[str, str]] = None) -> None:
        from fmpy import extract, read_model_description

        self.path = Path(path)
        self.component = component
        self.parameters = dict(parameters or {})
        self.start_time = float(start_time)
        if not self.path.is_file():
            raise ProbeError(component, f"FMU file {self.path} does not exist (was the run's build folder removed?)")
        try:
            self.md = read_model_description(str(self.path), validate=False)
        except Exception as exc:  # fmpy raises plain Exceptions for a bad archive
            raise ProbeError(component, f"cannot read the model description of {self.path}: {exc}") from exc
        if self.md.coSimulation is None:
            raise ProbeError(component, f"{self.path} has no co-simulation interface")
        self.model_name = self.md.modelName
        self.variables = {v.name: v for v in self.md.modelVariables}
        for ours, theirs in (aliases or {}).items():  # the interface's names onto the FMU's own
            if theirs in self.variables and ours not in self.variables:
                self.variables[ours] = self.variables[theirs]
        self.can_save = bool(self.md.coSimulation.canGetAndSetFMUstate)
        self.skipped_parameters = sorted(n for n in self.parameters if n not in self.variables)
        self.calls = 0
        self._dir = tempfile.mkdtemp(prefix="airbearing-probe-")
        self._fmu = None
        self._log: list[tuple] = []  # inputs set and steps made since initialisation
        self._mark: Optional[int] = None
        self._state = None
        self.restore_method = "fmi2SetFMUstate" if self.can_save else "fmi2Reset and replay"
        try:
            extract(str(self.path), self._dir)
            self._instantiate()
        except ProbeError:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise ProbeError(component, f"cannot instantiate and initialise {self.path.name}: {exc}") from exc

    # -- life cycle ------------------------------------------------------------------
    def _instantiate(self) -> None:
        from fmpy.fmi2 import FMU2Slave

        self._fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                              modelIdentifier=self.md.coSimulation.modelIdentifier,
                              instanceName=f"{self.component}_probe")
        self._fmu.instantiate()
        self._initialise()

    def _initialise(self) -> None:
        self._fmu.setupExperiment(startTime=self.start_time)
        for name, value in self.parameters.items():
            if name in self.variables:
                self._set_one(name, value)
        self._fmu.enterInitializationMode()
        self._fmu.exitInitializationMode()

    def _set_one(self, name: str, value: Any) -> None:
        v = self.variables[name]
        vr = [v.valueReference]
        if v.type == "Real":
            self._fmu.setReal(vr, [float(value)])
        elif v.type in ("Integer", "Enumeration"):
            self._fmu.setInteger(vr, [int(value)])
        elif v.type == "Boolean":
            self._fmu.setBoolean(vr, [bool(value)])
        elif v.type == "String":
            self._fmu.setString(vr, [str(value)])
        else:
            raise ProbeError(self.component, f"variable {name} has type {v.type}, which the probe cannot set")

    def reinitialise(self, parameters: Mapping[str, Any]) -> None:
        """``fmi2Reset`` and initialise again with ``parameters`` updated (a new start, same instance).

        Raises
        ------
        ProbeError
            If the FMU cannot be reset.
        """
        self.parameters.update(parameters)
        try:
            if self._state is not None:
                self._fmu.freeFMUstate(self._state)
                self._state = None
            self._fmu.reset()
            self._initialise()
        except Exception as exc:  # noqa: BLE001 - fmpy raises FMICallException
            raise ProbeError(self.component, f"fmi2Reset and initialisation failed: {exc}") from exc
        self._log = []
        self._mark = None
        self.calls += 1

    def close(self) -> None:
        """Terminate and free the instance, remove the extracted files."""
        if self._fmu is not None:
            try:
                if self._state is not None:
                    self._fmu.freeFMUstate(self._state)
                self._fmu.terminate()
                self._fmu.freeInstance()
            except Exception:  # noqa: BLE001 - a failing FMU must not hide the result
                pass
            self._fmu = None
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> "FmuSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- access ------------------------------------------------------------------------
    def require(self, names: Sequence[str], what: str) -> None:
        """Raise :class:`ProbeError` naming every one of ``names`` the FMU does not have."""
        missing = [n for n in names if n not in self.variables]
        if missing:
            raise ProbeError(self.component, f"{self.model_name} has no variable(s) {', '.join(missing)} "
                                             f"(needed for {what})")

    def set(self, values: Mapping[str, float]) -> None:
        """Set Real inputs by name (one ``fmi2SetReal``)."""
        names = list(values)
        self._fmu.setReal([self.variables[n].valueReference for n in names], [float(values[n]) for n in names])
        self._log.append(("set", dict(values)))
        self.calls += 1

    def get(self, names: Sequence[str]) -> list[float]:
        """Real values by name (one ``fmi2GetReal``)."""
        self.calls += 1
        return list(self._fmu.getReal([self.variables[n].valueReference for n in names]))

    def step(self, t: float, h: float) -> None:
        """``fmi2DoStep(t, h)``; raises :class:`ProbeError` when it does not return OK."""
        self.calls += 1
        try:
            self._fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except Exception as exc:  # fmpy raises FMICallException for a status other than OK
            raise ProbeError(self.component, f"fmi2DoStep({t:.6g}, {h:.6g}) failed: {exc}") from exc
        self._log.append(("step", (t, h)))

    def start_value(self, name: str, default: Optional[float] = None) -> Optional[float]:
        """The parameter's value in this session: the one set, else the declared start value."""
        if name in self.parameters:
            return float(self.parameters[name])
        v = self.variables.get(name)
        if v is None or v.start is None:
            return default
        return float(v.start)

    # -- save and restore --------------------------------------------------------------
    def save(self) -> None:
        """Remember the current state (``fmi2GetFMUstate``, or the operations made so far)."""
        if self.can_save:
            if self._state is not None:
                self._fmu.freeFMUstate(self._state)
            self._state = self._fmu.getFMUstate()
        self._mark = len(self._log)

    def restore(self) -> None:
        """Go back to the state of the last :meth:`save`."""
        if self._mark is None:
            raise ProbeError(self.component, "restore() before save()")
        if self.can_save:
            self._fmu.setFMUstate(self._state)
            self._log = self._log[: self._mark]
            self.calls += 1
            return
        replay = self._log[: self._mark]
        try:
            self._fmu.reset()
            self._initialise()
        except Exception:  # noqa: BLE001 - fmi2Reset is optional in practice: instantiate anew
            try:
                self._fmu.freeInstance()
            except Exception:  # noqa: BLE001
                pass
            self._instantiate()
            self.restore_method = "re-instantiation and replay"
        self._log = []
        for kind, arg in replay:
            if kind == "set":
                self.set(arg)
            else:
                self.step(*arg)
        self.calls += 1
