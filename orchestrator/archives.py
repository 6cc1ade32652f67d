"""Safe handling of the archives the master opens (FMUs, SSPs) and of their XML.

An FMU or SSP is a zip file from someone else. Before anything is written to disk:

* every member name is checked: no absolute path, no drive letter, no ``..`` part, no
  backslash, no symbolic link (a member whose Unix mode says link);
* sizes are checked against :class:`ArchiveLimits`: the total and per-member uncompressed
  size and the compression ratio of large members (a zip bomb), first from the headers,
  then while copying (a header that lies is caught when the bytes exceed it);
* the files go into a temporary folder of this process that is removed on every exit path:
  normal return, an exception, Ctrl-C (``KeyboardInterrupt``), ``SIGTERM`` (the CLI turns it
  into ``SystemExit``) and interpreter exit (``atexit``), for what a caller forgot.

XML (model descriptions, SSD, SSV) is parsed with ``defusedxml``: a document with a DTD,
entity declarations or external references is refused with a message naming the file.

The limits are documented in docs/interop.md and can be raised with the environment
variables ``AIRBEARING_MAX_EXTRACT_MB`` (total), ``AIRBEARING_MAX_MEMBER_MB`` and
``AIRBEARING_MAX_RATIO``.
"""

from __future__ import annotations

import atexit
import os
import shutil
import stat
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Optional, Union

from .errors import CosimError

__all__ = ["ArchiveError", "ArchiveLimits", "safe_extract", "check_archive", "temporary_folder", "remove_folder",
           "parse_xml", "read_member"]

PathLike = Union[str, Path]
_MB = 1024 * 1024


class ArchiveError(CosimError, ValueError):
    """An archive or XML file that is refused (unsafe name, too large, malformed)."""


@dataclass(frozen=True)
class ArchiveLimits:
    """Limits on what one archive may expand to.

    Attributes
    ----------
    max_total_bytes : int
        Sum of the uncompressed sizes (default 1 GiB, ``AIRBEARING_MAX_EXTRACT_MB``).
    max_member_bytes : int
        Largest uncompressed member (default 512 MiB, ``AIRBEARING_MAX_MEMBER_MB``).
    max_ratio : float
        Largest uncompressed/compressed ratio of a member over 1 MiB (default 200,
        ``AIRBEARING_MAX_RATIO``); FMUs and SSPs compress 2-20x.
    """

    max_total_bytes: int = 1024 * _MB
    max_member_bytes: int = 512 * _MB
    max_ratio: float = 200.0

    @classmethod
    def from_environment(cls) -> "ArchiveLimits":
        def number(name: str, default: float) -> float:
            text = os.environ.get(name)
            if text is None:
                return default
            try:
                value = float(text)
            except ValueError:
                raise ArchiveError(f"{name}={text!r} is not a number") from None
            if not value > 0:
                raise ArchiveError(f"{name}={text!r} must be > 0")
            return value

        d = cls()
        return cls(int(number("AIRBEARING_MAX_EXTRACT_MB", d.max_total_bytes / _MB) * _MB),
                   int(number("AIRBEARING_MAX_MEMBER_MB", d.max_member_bytes / _MB) * _MB),
                   number("AIRBEARING_MAX_RATIO", d.max_ratio))


# -- temporary folders ------------------------------------------------------------------------

_FOLDERS: set = set()


def temporary_folder(prefix: str) -> Path:
    """A new temporary folder, removed at interpreter exit if :func:`remove_folder` was not called."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    _FOLDERS.add(str(path))
    return path


def remove_folder(path: Optional[PathLike]) -> None:
    """Remove a folder made by :func:`temporary_folder` (or any folder), ignoring what is gone."""
    if path is None:
        return
    _FOLDERS.discard(str(path))
    shutil.rmtree(path, ignore_errors=True)


@atexit.register
def remove_all_folders() -> None:
    """Remove every folder :func:`temporary_folder` made that is still there (also at interpreter
    exit; a caller that ends the process with ``os._exit`` calls it first)."""
    for path in list(_FOLDERS):
        shutil.rmtree(path, ignore_errors=True)
    _FOLDERS.clear()


# -- members ----------------------------------------------------------------------------------

def _check_name(archive: Path, name: str) -> None:
    bad = None
    if not name or "\x00" in name:
        bad = "an empty or NUL name"
    elif "\\" in name:
        bad = "a backslash"
    elif name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        bad = "an absolute path"
    elif ".." in PurePosixPath(name).parts:
        bad = "a '..' part"
    if bad:
        raise ArchiveError(f"{archive}: member {name!r} has {bad}; refusing to extract it")


def check_archive(path: PathLike, limits: Optional[ArchiveLimits] = None) -> list[zipfile.ZipInfo]:
    """The members of a zip archive after the name, link and size checks (nothing is extracted).

    Raises
    ------
    ArchiveError
    """
    path = Path(path)
    limits = limits or ArchiveLimits.from_environment()
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ArchiveError(f"{path} is not a readable zip archive: {exc}") from None
    total = 0
    for info in infos:
        _check_name(path, info.filename)
        mode = info.external_attr >> 16
        if stat.S_ISLNK(mode):
            raise ArchiveError(f"{path}: member {info.filename!r} is a symbolic link; refusing to extract it")
        if info.file_size > limits.max_member_bytes:
            raise ArchiveError(f"{path}: member {info.filename!r} expands to {info.file_size / _MB:.0f} MiB, over the "
                               f"limit of {limits.max_member_bytes / _MB:.0f} MiB (AIRBEARING_MAX_MEMBER_MB)")
        if info.file_size > _MB and info.file_size > limits.max_ratio * max(info.compress_size, 1):
            raise ArchiveError(f"{path}: member {info.filename!r} is compressed {info.file_size / max(info.compress_size, 1):.0f}"
                               f" to 1, over the limit of {limits.max_ratio:g} (AIRBEARING_MAX_RATIO): a zip bomb?")
        total += info.file_size
        if total > limits.max_total_bytes:
            raise ArchiveError(f"{path} expands to more than {limits.max_total_bytes / _MB:.0f} MiB "
                               "(AIRBEARING_MAX_EXTRACT_MB)")
    return infos


def safe_extract(path: PathLike, dest: PathLike, limits: Optional[ArchiveLimits] = None) -> Path:
    """Extract a zip archive into ``dest`` after :func:`check_archive`, counting the bytes as they come.

    Raises
    ------
    ArchiveError
        On an unsafe member or a size over the limits (what was written is removed).
    """
    path, dest = Path(path), Path(dest)
    limits = limits or ArchiveLimits.from_environment()
    infos = check_archive(path, limits)
    dest.mkdir(parents=True, exist_ok=True)
    root = dest.resolve()
    written = 0
    try:
        with zipfile.ZipFile(path) as z:
            for info in infos:
                target = (root / info.filename).resolve()
                if target != root and root not in target.parents:
                    raise ArchiveError(f"{path}: member {info.filename!r} would be written outside the folder")
                if info.is_dir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                with z.open(info) as src, open(target, "wb") as out:
                    size = 0
                    while True:
                        chunk = src.read(1 << 20)
                        if not chunk:
                            break
                        size += len(chunk)
                        written += len(chunk)
                        if size > info.file_size or written > limits.max_total_bytes:
                            raise ArchiveError(f"{path}: member {info.filename!r} expands beyond what its header "
                                               "says, or beyond the limits; refusing it")
                        out.write(chunk)
    except ArchiveError:
        for info in infos:
            (root / info.filename).unlink(missing_ok=True) if not info.is_dir() else None
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, zlib.error) as exc:
        raise ArchiveError(f"{path} cannot be extracted: {exc}") from None
    return dest


def read_member(path: PathLike, name: str, max_bytes: int = 64 * _MB) -> bytes:
    """One member's bytes (e.g. ``modelDescription.xml``), refused when larger than ``max_bytes``."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            info = z.getinfo(name)
            if info.file_size > max_bytes:
                raise ArchiveError(f"{path}: {name} is {info.file_size / _MB:.0f} MiB, over {max_bytes / _MB:.0f} MiB")
            with z.open(info) as f:
                data = f.read(max_bytes + 1)
    except KeyError:
        raise ArchiveError(f"{path} has no {name}") from None
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error) as exc:
        raise ArchiveError(f"{path}: cannot read {name}: {exc}") from None
    if len(data) > max_bytes:
        raise ArchiveError(f"{path}: {name} expands beyond {max_bytes / _MB:.0f} MiB")
    return data


def parse_xml(data: Union[bytes, PathLike], what: str):
    """The root element of an XML document, parsed with entities and DTDs refused.

    Raises
    ------
    ArchiveError
        Naming ``what`` (the file) for malformed XML or a document with a DTD or entities.
    """
    import defusedxml.ElementTree as DET
    from defusedxml import DefusedXmlException

    try:
        if isinstance(data, (bytes, bytearray)):
            return DET.fromstring(data, forbid_dtd=True)
        return DET.parse(str(data), forbid_dtd=True).getroot()
    except DefusedXmlException as exc:
        raise ArchiveError(f"{what}: refused: the XML declares a DTD or entities ({type(exc).__name__})") from None
    except DET.ParseError as exc:
        raise ArchiveError(f"{what} is not valid XML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ArchiveError(f"{what} cannot be read: {exc}") from None
