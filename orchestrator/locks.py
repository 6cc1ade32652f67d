"""An exclusive lock on a file, held for a block: what keeps two runs out of one output folder or baseline.

The lock is the operating system's (``flock``), released however the holder ends, SIGKILL
included; the file holds the holder's ``pid`` for the message of the one refused.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

__all__ = ["LockHeld", "exclusive"]


class LockHeld(Exception):
    """The lock is held by another process; ``holder`` says which (``"pid 1234"``)."""

    def __init__(self, holder: str) -> None:
        super().__init__(holder)
        self.holder = holder


@contextlib.contextmanager
def exclusive(path: Path, remove: bool = False):
    """Hold ``path`` locked for the block, or raise :class:`LockHeld` at once (no waiting).

    ``remove``: delete the lock file when released, so that nothing is left behind (a file left by a
    killed holder is harmless: it holds no lock).
    """
    import fcntl

    path = Path(path)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    held = False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise LockHeld(os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process") from None
        held = True
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}".encode(), 0)
        yield
    finally:
        os.close(fd)
        if held and remove:
            try:
                path.unlink()
            except OSError:
                pass
