"""Build the project's FMUs with pythonfmu.

Each FMU carries a copy of the numerical cores it needs under a package name made
unique by a hash of its sources (``airbearing_plant_1a2b3c4d5e``): pythonfmu FMUs in one
process share one interpreter and one ``sys.modules``, so two FMUs that shipped a module
under the same name would silently run whichever was imported first. Identical sources
give the same name, which is harmless; any change gives a new one.

The binary is our own runtime (:mod:`fmus.runtime`: a loader and a Python bridge compiled
here with gcc, sources inside the FMU), not pythonfmu's prebuilt one, so the FMUs load in
any FMI host with nothing set in the environment (docs/interop.md). ``runtime="pythonfmu"``
keeps pythonfmu's binary (for comparisons only).

Built FMUs go to a build folder (``$AIRBEARING_BUILD_DIR`` or ``build/fmus`` at the
project root), are rebuilt when their sources change, and are never committed. Every
build is checked with ``fmpy.validate.validate_fmu`` and refused if it reports anything.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from .errors import AirbearingError

__all__ = ["COMPONENTS", "TOOLS", "FmuSpec", "BuildError", "default_build_dir", "build_fmu", "ensure_built"]

_PACKAGE_DIR = Path(__file__).resolve().parent
_SHARED_MODULES = ("__init__.py", "attitude.py", "errors.py", "fmi_base.py", "testbed.py")


class BuildError(AirbearingError, RuntimeError):
    """An FMU could not be built or did not validate."""


@dataclass(frozen=True)
class FmuSpec:
    """What one FMU is made of.

    Attributes
    ----------
    model_name : str
        FMI model name and identifier (the slave class name).
    subpackage : str
        Folder under ``fmus/`` holding the component's core and slave modules.
    slave_module : str
        Module of the subpackage that defines the slave class.
    """

    model_name: str
    subpackage: str
    slave_module: str = "slave"


COMPONENTS: dict[str, FmuSpec] = {
    "plant": FmuSpec("AirBearingPlant", "plant"),
    "controller": FmuSpec("BangBangController", "controller"),
    "estimator": FmuSpec("AttitudeEKF", "estimator"),
}
#: FMUs that are not part of the reference loop (built on request, not by default):
#: the recording player of the bench mode (orchestrator/bench.py)
TOOLS: dict[str, FmuSpec] = {
    "player": FmuSpec("RecordingPlayer", "player"),
}


def _spec_of(component: str) -> FmuSpec:
    spec = COMPONENTS.get(component) or TOOLS.get(component)
    if spec is None:
        raise BuildError(f"unknown component {component!r}: choose one of {', '.join([*COMPONENTS, *TOOLS])}")
    return spec


def default_build_dir() -> Path:
    """The build folder: ``$AIRBEARING_BUILD_DIR``, else ``build/fmus`` at the project root."""
    env = os.environ.get("AIRBEARING_BUILD_DIR")
    if env:
        return Path(env)
    return _PACKAGE_DIR.parent / "build" / "fmus"


def _sources(spec: FmuSpec) -> list[Path]:
    files = [_PACKAGE_DIR / name for name in _SHARED_MODULES]
    files += sorted((_PACKAGE_DIR / spec.subpackage).glob("*.py"))
    return files


def source_hash(spec: FmuSpec) -> str:
    """Hash of everything that goes into one FMU (sources, pythonfmu version, our runtime and its Python)."""
    import pythonfmu

    from .runtime import runtime_hash

    h = hashlib.sha256(pythonfmu.__version__.encode())
    h.update(runtime_hash().encode())
    for path in _sources(spec):
        h.update(path.relative_to(_PACKAGE_DIR).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:10]


_ENTRY_TEMPLATE = '''"""Entry module of the {model} FMU, written by fmus.build.

pythonfmu's loader finds the slave class by a line of the form
``class Name(Fmi2Slave):`` in this file, hence the alias.
"""
from {package}.{subpackage}.{slave_module} import {model} as Fmi2Slave


class {model}(Fmi2Slave):
    pass


# pythonfmu 0.7.0's findClass executes this file again at every fmi2Instantiate and then
# releases the module globals it only borrowed: keep one reference per execution, or the
# second instance of this FMU in a process finds no class (or crashes).
globals().setdefault("_PYTHONFMU_KEEPALIVE", []).append(globals())
'''


RUNTIMES = ("airbearing", "pythonfmu")


def build_fmu(component: str, dest_dir: Path | str | None = None, runtime: str = "airbearing") -> Path:
    """Build one FMU and validate it.

    Parameters
    ----------
    component : str
        ``plant``, ``controller``, ``estimator`` or a key of :data:`TOOLS` (``player``).
    dest_dir : path, optional
        Folder for the ``.fmu`` (default :func:`default_build_dir`).
    runtime : str
        ``airbearing`` (default): our runtime (:mod:`fmus.runtime`); ``pythonfmu``:
        pythonfmu's prebuilt binary, written as ``<ModelName>.pythonfmu.fmu`` (comparisons).

    Returns
    -------
    Path
        The built FMU, ``<dest_dir>/<ModelName>.fmu``.

    Raises
    ------
    BuildError
        If pythonfmu fails, the runtime cannot be compiled, or ``fmpy validate`` reports a problem.
    """
    from .runtime import RuntimeBuildError, install_runtime

    from fmpy.validation import validate_fmu
    from pythonfmu.builder import FmuBuilder

    if runtime not in RUNTIMES:
        raise BuildError(f"unknown runtime {runtime!r}: choose one of {', '.join(RUNTIMES)}")
    spec = _spec_of(component)
    dest_dir = Path(dest_dir) if dest_dir is not None else default_build_dir()
    dest_dir.mkdir(parents=True, exist_ok=True)
    digest = source_hash(spec)
    package = f"airbearing_{component}_{digest}"
    entry_name = f"{package}_entry"

    with tempfile.TemporaryDirectory(prefix="airbearing_build_") as tmp:
        stage = Path(tmp)
        pkg = stage / package
        (pkg / spec.subpackage).mkdir(parents=True)
        for path in _sources(spec):
            shutil.copy2(path, pkg / path.relative_to(_PACKAGE_DIR))
        sub_init = pkg / spec.subpackage / "__init__.py"
        if not sub_init.exists():
            sub_init.write_text("")
        entry = stage / f"{entry_name}.py"
        entry.write_text(_ENTRY_TEMPLATE.format(model=spec.model_name, package=package,
                                                subpackage=spec.subpackage, slave_module=spec.slave_module))
        built = stage / "out" / f"{spec.model_name}.fmu"
        try:
            FmuBuilder.build_FMU(entry, dest=built, project_files=[pkg])
        except Exception as exc:
            raise BuildError(f"pythonfmu could not build {spec.model_name}: {exc}") from exc
        finally:
            # the builder imports the staged modules; forget them so a rebuild reimports
            for name in [m for m in sys.modules if m == entry_name or m.startswith(package)]:
                del sys.modules[name]
            if str(stage) in sys.path:
                sys.path.remove(str(stage))
        if runtime == "airbearing":
            try:
                install_runtime(built, module=entry_name, class_name=spec.model_name,
                                cache_dir=dest_dir / "runtime")
            except RuntimeBuildError as exc:
                raise BuildError(f"{spec.model_name}: {exc}") from exc
        problems = validate_fmu(str(built))
        if problems:
            raise BuildError(f"{spec.model_name} does not validate: " + "; ".join(problems))
        suffix = ".fmu" if runtime == "airbearing" else ".pythonfmu.fmu"
        target = dest_dir / f"{spec.model_name}{suffix}"
        shutil.copyfile(built, target.with_suffix(".fmu.part"))
        os.replace(target.with_suffix(".fmu.part"), target)
    if runtime == "airbearing":
        (dest_dir / f"{spec.model_name}.sha").write_text(digest + "\n")
    return target


#: the author our slaves declare (fmus/*/slave.py): how a build of ours is told from another tool's FMU
PROJECT_AUTHOR = "airbearing project"


def ensure_built(dest_dir: Path | str | None = None, components: tuple[str, ...] | None = None,
                 force: bool = False) -> dict[str, Path]:
    """Build the FMUs that are missing or older than their sources.

    Parameters
    ----------
    dest_dir : path, optional
        Build folder (default :func:`default_build_dir`).
    components : tuple of str, optional
        Which to build (default the three of :data:`COMPONENTS`; :data:`TOOLS` on request).
    force : bool
        Rebuild even when up to date.

    Returns
    -------
    dict
        Component name -> path of its FMU.
    """
    dest_dir = Path(dest_dir) if dest_dir is not None else default_build_dir()
    out: dict[str, Path] = {}
    for component in components or tuple(COMPONENTS):
        spec = _spec_of(component)
        fmu = dest_dir / f"{spec.model_name}.fmu"
        stamp = dest_dir / f"{spec.model_name}.sha"
        fresh = fmu.exists() and stamp.exists() and stamp.read_text().strip() == source_hash(spec)
        if fmu.exists() and not stamp.exists() and not _ours(fmu):
            # a file of the same name that no build of ours made (another tool's FMU, a user's controller)
            raise BuildError(f"{fmu} was not built here (it is not one of this project's FMUs, and there is no "
                             f"{stamp.name} beside it): the build would overwrite it; move it, or give another "
                             "build folder (--fmu-dir) for the project's FMUs")
        out[component] = fmu if (fresh and not force) else build_fmu(component, dest_dir)
    return out


def _ours(fmu: Path) -> bool:
    """Whether ``fmu``'s model description names this project as its author (a build of ours, copied)."""
    import re
    import zipfile

    try:
        with zipfile.ZipFile(fmu) as archive:
            text = archive.read("modelDescription.xml").decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile):
        return False
    match = re.search(r'<fmiModelDescription[^>]*\sauthor="([^"]*)"', text)
    return bool(match) and match.group(1) == PROJECT_AUTHOR
