"""Our FMI 2.0 co-simulation runtime for pythonfmu slaves: build it and put it into an FMU.

pythonfmu's prebuilt binary is not linked to libpython and starts whatever Python the
host's environment points to, so our FMUs did not load in non-Python hosts as shipped
(issue #14). This package replaces that binary with two small C libraries, compiled here
with gcc from ``src/`` (the sources travel inside the FMU, in ``sources/``):

``binaries/<platform>/<model>.so`` (``src/loader.c``)
    What the host loads. It uses no Python symbol; it reads
    ``resources/airbearing_runtime.cfg`` (written by :func:`install_runtime`: the Python the
    FMU was built for), uses the process's Python if one is running, else dlopens the
    recorded libpython with ``RTLD_GLOBAL``, then loads the bridge.
``binaries/<platform>/<model>_pybridge.so`` (``src/bridge.c``)
    Built against that Python's headers: starts an isolated interpreter if needed (never
    finalised), runs the ``pythonfmu.Fmi2Slave`` class, turns Python exceptions into
    ``fmi2Error`` with the message in the host's log.

The interpreter settings can be overridden (never required) by a file with the keys
``version``, ``libpython``, ``home`` and ``site`` (see :func:`config_text`): the one named by
``$AIRBEARING_FMU_PYTHON``, else ``$XDG_CONFIG_HOME/airbearing/fmu-python.cfg`` (default
``~/.config/airbearing/fmu-python.cfg``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional
from xml.etree import ElementTree as ET

from ..build import BuildError

__all__ = ["CONFIG_NAME", "OVERRIDE_VARIABLE", "RuntimeBuildError", "PythonTarget", "platform_folder",
           "find_libpython", "current_python", "runtime_hash", "compile_runtime", "config_text", "read_config",
           "override_file", "install_runtime", "InterpreterCheck", "check_interpreter", "build_script_fmu"]

SOURCE_DIR = Path(__file__).resolve().parent / "src"
#: the runtime's own C sources (shipped in the FMU's ``sources/`` with the FMI headers)
SOURCES = ("ab_runtime.h", "loader.c", "bridge.c")
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
CONFIG_NAME = "airbearing_runtime.cfg"
OVERRIDE_VARIABLE = "AIRBEARING_FMU_PYTHON"
_CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra",
           "-Wno-format-truncation", "-Werror")


class RuntimeBuildError(BuildError):
    """The runtime could not be compiled or put into an FMU (a :class:`fmus.build.BuildError`)."""


class InterpreterCheckError(BuildError, ValueError):
    """What :func:`check_interpreter` was given is no FMU of ours, or the override is no config file."""


@dataclass(frozen=True)
class PythonTarget:
    """The Python an FMU's runtime is built for and starts in a non-Python host.

    Attributes
    ----------
    version : str
        ``major.minor`` (the bridge is compiled for this version only).
    libpython : Path
        The shared libpython (``sysconfig`` ``INSTSONAME`` in ``LIBDIR``).
    home : Path
        The installation's prefix, ``sys.base_prefix`` (standard library under ``lib/``).
    site : tuple of Path
        site-packages to add (the virtual environment's, where numpy is).
    include : Path
        The headers the bridge is compiled against.
    """

    version: str
    libpython: Path
    home: Path
    site: tuple[Path, ...]
    include: Path


def platform_folder() -> str:
    """FMI 2.0 platform folder of this machine (``linux64``); only Linux is built for now.

    Raises
    ------
    RuntimeBuildError
        On another operating system.
    """
    bits = "64" if sys.maxsize > 2**32 else "32"
    if sys.platform.startswith("linux"):
        return "linux" + bits
    raise RuntimeBuildError(f"the airbearing FMU runtime is built for Linux only, not {sys.platform}: "
                            f"build the FMUs on Linux (docs/interop.md)")


def find_libpython() -> Optional[Path]:
    """The shared libpython of the running interpreter (``None`` for a static build).

    Looked for as ``sysconfig``'s ``INSTSONAME`` (e.g. ``libpython3.11.so.1.0``), then
    ``LDLIBRARY``, in ``LIBDIR`` and the other library folders of the installation.
    """
    names = [sysconfig.get_config_var(k) for k in ("INSTSONAME", "LDLIBRARY")]
    names = [n for n in dict.fromkeys(names) if n and ".so" in n]
    folders = [sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LIBPL"),
               os.path.join(sys.base_prefix, "lib"), os.path.join(sys.base_prefix, "lib64")]
    multiarch = sysconfig.get_config_var("MULTIARCH")
    if multiarch and sysconfig.get_config_var("LIBDIR"):
        folders.append(os.path.join(sysconfig.get_config_var("LIBDIR"), multiarch))
    for folder in [f for f in dict.fromkeys(folders) if f]:
        for name in names:
            candidate = Path(folder) / name
            if candidate.is_file():
                return candidate.resolve()
    return None


def current_python() -> PythonTarget:
    """The running interpreter as a :class:`PythonTarget`.

    Raises
    ------
    RuntimeBuildError
        If this Python has no shared libpython or no headers.
    """
    lib = find_libpython()
    if lib is None:
        raise RuntimeBuildError(f"{sys.executable} has no shared libpython (Py_ENABLE_SHARED="
                                f"{sysconfig.get_config_var('Py_ENABLE_SHARED')}): build the FMUs with a Python "
                                f"configured with --enable-shared")
    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        raise RuntimeBuildError(f"{include}/Python.h is missing: install this Python's development headers")
    site = tuple(dict.fromkeys(Path(sysconfig.get_paths()[k]) for k in ("purelib", "platlib")))
    return PythonTarget(version=f"{sys.version_info.major}.{sys.version_info.minor}", libpython=lib,
                        home=Path(sys.base_prefix), site=site, include=include)


def _fmi_include() -> Path:
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def runtime_hash(target: Optional[PythonTarget] = None) -> str:
    """Hash of the runtime's sources and the Python it is compiled for (part of an FMU's build hash)."""
    target = target or current_python()
    h = hashlib.sha256()
    for name in SOURCES:
        h.update(name.encode())
        h.update((SOURCE_DIR / name).read_bytes())
    h.update(f"{target.version}|{target.include}|{target.libpython}|{target.home}|{target.site}".encode())
    return h.hexdigest()[:10]


def _gcc(args: list[str]) -> None:
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeBuildError("gcc is not installed: the FMU runtime is compiled with gcc (apt-get install gcc)")
    proc = subprocess.run([gcc, *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeBuildError(f"gcc failed compiling the FMU runtime ({' '.join(args)}):\n{proc.stderr}")


def compile_runtime(cache_dir: Path | str, target: Optional[PythonTarget] = None) -> tuple[Path, Path]:
    """Compile the loader and the bridge once per source hash into ``cache_dir``.

    Parameters
    ----------
    cache_dir : path
        Folder for the compiled libraries (``<cache_dir>/runtime-<hash>/``).
    target : PythonTarget, optional
        The Python to build the bridge for (default :func:`current_python`).

    Returns
    -------
    (Path, Path)
        The loader and the bridge.

    Raises
    ------
    RuntimeBuildError
        If gcc is missing or fails.
    """
    target = target or current_python()
    out = Path(cache_dir) / f"runtime-{runtime_hash(target)}"
    loader, bridge = out / "loader.so", out / "pybridge.so"
    if loader.is_file() and bridge.is_file():
        return loader, bridge
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ab_runtime_", dir=out) as tmp:
        common = [*_CFLAGS, f"-I{SOURCE_DIR}", f"-I{_fmi_include()}"]
        _gcc([*common, str(SOURCE_DIR / "loader.c"), "-o", f"{tmp}/loader.so", "-ldl", "-lpthread"])
        _gcc([*common, f"-I{target.include}", str(SOURCE_DIR / "bridge.c"), "-o", f"{tmp}/pybridge.so",
              "-Wl,-z,nodelete", "-lpthread"])
        os.replace(f"{tmp}/loader.so", loader)
        os.replace(f"{tmp}/pybridge.so", bridge)
    return loader, bridge


def config_text(target: PythonTarget, module: str = "", class_name: str = "", guid: str = "",
                bridge: str = "") -> str:
    """The text of ``resources/airbearing_runtime.cfg`` (or, without the FMU keys, of an override file).

    Parameters
    ----------
    target : PythonTarget
        The interpreter to record.
    module, class_name, guid, bridge : str
        The slave's entry module and class, the model description's GUID and the bridge's
        file name; left out when empty (an override file has only the interpreter's keys).
    """
    lines = ["# The Python this FMU's runtime starts in a host that has none (written by fmus.runtime).",
             f"# Override: a file with these four keys named by ${OVERRIDE_VARIABLE}, or",
             "# $XDG_CONFIG_HOME/airbearing/fmu-python.cfg (default ~/.config/airbearing/fmu-python.cfg).",
             f"version = {target.version}", f"libpython = {target.libpython}", f"home = {target.home}"]
    lines += [f"site = {p}" for p in target.site]
    for key, value in (("module", module), ("class", class_name), ("guid", guid), ("bridge", bridge)):
        if value:
            lines.append(f"{key} = {value}")
    return "\n".join(lines) + "\n"


def read_config(text: str, source: Optional[str] = None) -> dict[str, list[str]]:
    """Parse ``key = value`` lines (comments ``#``) as the loader does: key -> values in order.

    With ``source`` (the file's name), a line that is not ``key = value`` raises ``ValueError`` with the
    loader's own words (``<source>, line N: expected key = value``); without, it is skipped."""
    out: dict[str, list[str]] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if "=" not in line:
            if source is not None:
                raise ValueError(f"{source}, line {number}: expected key = value")
            continue
        key, value = line.split("=", 1)
        out.setdefault(key.strip(), []).append(value.strip())
    return out


def override_file() -> Optional[Path]:
    """The override file the loader would read now (``$AIRBEARING_FMU_PYTHON`` or the per-user file), if any."""
    env = os.environ.get(OVERRIDE_VARIABLE)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    candidate = Path(base) / "airbearing" / "fmu-python.cfg"
    return candidate if candidate.is_file() else None


def install_runtime(fmu: Path | str, module: str, class_name: str, cache_dir: Path | str,
                    target: Optional[PythonTarget] = None) -> None:
    """Replace the binaries of a pythonfmu-built FMU by our runtime, in place.

    Every file under ``binaries/`` (pythonfmu's prebuilt libraries for all platforms) is
    dropped; the loader and bridge for this platform, ``resources/airbearing_runtime.cfg``
    and the sources (``sources/``, with a README giving the gcc commands) are added. The
    model description is left as it is.

    Parameters
    ----------
    fmu : path
        The FMU file (rewritten).
    module, class_name : str
        The slave's entry module (``resources/<module>.py``) and class.
    cache_dir : path
        Where :func:`compile_runtime` keeps the compiled libraries.
    target : PythonTarget, optional
        Default :func:`current_python`.
    """
    target = target or current_python()
    fmu = Path(fmu)
    loader, bridge = compile_runtime(cache_dir, target)
    with zipfile.ZipFile(fmu) as z:
        entries = [(info, z.read(info)) for info in z.infolist()]
        md = ET.fromstring(z.read("modelDescription.xml"))
    model = md.find("CoSimulation").get("modelIdentifier")
    guid = md.get("guid")
    folder = platform_folder()
    bridge_name = f"{model}_pybridge.so"
    tmp = fmu.with_suffix(".fmu.runtime")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in entries:
            if not info.filename.startswith("binaries/"):
                z.writestr(info, data)
        z.write(loader, f"binaries/{folder}/{model}.so")
        z.write(bridge, f"binaries/{folder}/{bridge_name}")
        z.writestr(f"resources/{CONFIG_NAME}", config_text(target, module, class_name, guid, bridge_name))
        for name in SOURCES:
            z.write(SOURCE_DIR / name, f"sources/{name}")
        for name in FMI_HEADERS:
            z.write(_fmi_include() / name, f"sources/{name}")
        z.writestr("sources/README.txt", _SOURCES_README.format(model=model, folder=folder, bridge=bridge_name))
    os.replace(tmp, fmu)


_SOURCES_README = """\
The FMI 2.0 co-simulation runtime of this FMU (airbearing project, fmus/runtime).
It runs the Python slave in resources/ and is not an FMU source on its own (no <SourceFiles>
in the model description: the binary needs the Python named in resources/airbearing_runtime.cfg).
To rebuild the binaries for another Python (edit airbearing_runtime.cfg to name it):

  gcc -std=c99 -O2 -fPIC -shared -fvisibility=hidden -I. loader.c -o ../binaries/{folder}/{model}.so -ldl -lpthread
  gcc -std=c99 -O2 -fPIC -shared -fvisibility=hidden -I. -I"$(python3 -c 'import sysconfig; print(sysconfig.get_paths()["include"])')" \\
      bridge.c -o ../binaries/{folder}/{bridge} -Wl,-z,nodelete -lpthread
"""


@dataclass(frozen=True)
class InterpreterCheck:
    """What an FMU's runtime will use in a host without Python, and whether it exists.

    Attributes
    ----------
    fmu : Path or None
        The FMU read (None: what a build would record now, from this Python).
    source : str
        Where the settings come from: the FMU's ``resources/airbearing_runtime.cfg``, an
        override file, or this Python.
    items : tuple of (str, str, bool, str)
        ``(key, value, ok, note)`` for ``version``, ``libpython``, ``home`` and each ``site``.
    """

    fmu: Optional[Path]
    source: str
    items: tuple[tuple[str, str, bool, str], ...]

    @property
    def ok(self) -> bool:
        """True when every path exists (and numpy is in one of the site-packages)."""
        return all(item[2] for item in self.items)


def check_interpreter(fmu: Path | str | None = None) -> InterpreterCheck:
    """Read what the runtime of ``fmu`` will start in a non-Python host and check that it exists.

    The override (``$AIRBEARING_FMU_PYTHON`` or the per-user file) wins over what the FMU
    recorded, as in the loader. In a Python host the runtime uses that host's interpreter
    instead, whatever the settings say.

    Parameters
    ----------
    fmu : path, optional
        An FMU built by :func:`fmus.build.build_fmu`; default: this Python, as a build would record it.

    Returns
    -------
    InterpreterCheck
    """
    values: dict[str, list[str]]
    if fmu is not None:
        fmu = Path(fmu)
        try:
            with zipfile.ZipFile(fmu) as z:
                names = set(z.namelist())
                text = z.read(f"resources/{CONFIG_NAME}").decode() if f"resources/{CONFIG_NAME}" in names else None
        except (zipfile.BadZipFile, EOFError) as exc:
            raise InterpreterCheckError(f"{fmu} is not an FMU (not a readable zip archive: {exc})") from None
        if "modelDescription.xml" not in names:
            raise InterpreterCheckError(f"{fmu} is not an FMU (no modelDescription.xml)")
        if text is None:
            raise InterpreterCheckError(f"{fmu} has no resources/{CONFIG_NAME}: it was not built with this "
                                        "project's runtime, so there is no Python of ours to check (an FMU in C "
                                        "needs none; another tool's Python FMU is that tool's to check)")
        values = read_config(text)
        source = f"{fmu}: resources/{CONFIG_NAME}"
    else:
        target = current_python()
        values = read_config(config_text(target))
        source = f"this Python ({sys.executable}), as a build would record it"
    over = override_file()
    if over is not None:
        if over.is_dir():
            raise InterpreterCheckError(f"the override {over} is a folder; it names a config file (lines version, "
                                        "libpython, home, site; docs/interop.md)")
        if over.is_file():
            try:
                extra = read_config(over.read_text(encoding="utf-8"), source=str(over))
            except UnicodeDecodeError:
                raise InterpreterCheckError(f"the override {over} is not a text file (an interpreter?); it names a "
                                            "config file (lines version, libpython, home, site; docs/interop.md), "
                                            "not the Python itself") from None
            except ValueError as exc:  # the loader refuses the file the same way: the FMU will not load
                raise InterpreterCheckError(f"override {exc}: the FMU will refuse to load (lines version, "
                                            "libpython, home, site; docs/interop.md)") from None
            built_for = (values.get("version") or [""])[0]
            named = (extra.get("version") or [""])[0]
            if named and built_for and named != built_for:
                raise InterpreterCheckError(f"override {over} names Python {named}, but this FMU's runtime was "
                                            f"built for Python {built_for}: the FMU will refuse to load; name a "
                                            f"Python {built_for} there, or rebuild the FMU with that Python")
            values.update({k: v for k, v in extra.items() if k in ("libpython", "home", "site")})
            source = f"override {over}"
        else:
            source = f"override {over} (missing: the FMU will refuse to load)"
    items = [("version", (values.get("version") or ["?"])[0], bool(values.get("version")), "")]
    for key in ("libpython", "home"):
        value = (values.get(key) or [""])[0]
        ok = bool(value) and Path(value).exists()
        items.append((key, value, ok, "" if ok else "missing"))
    has_numpy = False
    for value in values.get("site", []):
        ok = Path(value).is_dir()
        numpy = ok and (Path(value) / "numpy").is_dir()
        has_numpy |= numpy
        items.append(("site", value, ok, ("numpy found" if numpy else "") if ok else "missing"))
    if not has_numpy:
        items.append(("numpy", "", False, "numpy is in none of the site-packages: install it there"))
    if over is not None and not over.is_file():
        items.append(("override", str(over), False, "missing: the FMU will refuse to load"))
    return InterpreterCheck(fmu=fmu, source=source, items=tuple(items))


def build_script_fmu(script: Path | str, dest_dir: Path | str, runtime: str = "airbearing",
                     cache_dir: Path | str | None = None) -> Path:
    """Build a one-file pythonfmu slave (``script``) with our runtime or pythonfmu's binary.

    Parameters
    ----------
    script : path
        A Python file defining one ``pythonfmu.Fmi2Slave`` subclass.
    dest_dir : path
        Folder for the FMU.
    runtime : str
        ``airbearing`` (our runtime) or ``pythonfmu`` (its prebuilt binary, as stock pythonfmu builds it).
    cache_dir : path, optional
        Where compiled runtime libraries are kept (default ``dest_dir/runtime``).

    Returns
    -------
    Path
        The FMU.
    """
    from pythonfmu.builder import FmuBuilder

    if runtime not in ("airbearing", "pythonfmu"):
        raise RuntimeBuildError(f"unknown runtime {runtime!r}: choose airbearing or pythonfmu")
    script, dest_dir = Path(script), Path(dest_dir)
    fmu = Path(FmuBuilder.build_FMU(script, dest=dest_dir, project_files=[]))
    sys.modules.pop(script.stem, None)
    if runtime == "airbearing":
        with zipfile.ZipFile(fmu) as z:
            model = ET.fromstring(z.read("modelDescription.xml")).find("CoSimulation").get("modelIdentifier")
        install_runtime(fmu, module=script.stem, class_name=model,
                        cache_dir=cache_dir if cache_dir is not None else dest_dir / "runtime")
    return fmu
