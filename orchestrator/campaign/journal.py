"""The journal of a campaign: its rows on disk as they arrive, the ground for ``resume``.

``runs.journal.jsonl`` in the output folder: a header line (the campaign's digest and
number of runs), then one JSON line per finished run in completion order, flushed as
it is written. A run written more than once (failed, then run again by a resumed
campaign) counts by its last line. A line cut short by a crash is ignored. JSON keeps
floats exactly (shortest repr round trip), so a table rebuilt from the journal is the
same, byte for byte, however the rows got there.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator, Optional

from .design import CampaignError

__all__ = ["Journal", "read_journal", "iter_journal", "JOURNAL_NAME"]

JOURNAL_NAME = "runs.journal.jsonl"
_FORMAT = 1


def iter_journal(path: Path) -> Iterator[dict]:
    """The complete lines of a journal in file order, header first (nothing if it does not exist)."""
    path = Path(path)
    if not path.is_file():
        return
    with path.open("r", encoding="utf-8") as f:
        for line in f:
            try:
                item = json.loads(line)
            except ValueError:
                continue  # cut short by a crash
            if isinstance(item, dict):
                yield item


def read_journal(path: Path) -> tuple[Optional[dict], dict]:
    """The header of a journal and the status of each run in it (by its last line).

    Returns
    -------
    header : dict or None
        None if the journal does not exist or its first line is damaged.
    status : dict
        Run index -> ``"ok"`` or ``"failed"``.
    """
    header, status = None, {}
    for i, item in enumerate(iter_journal(path)):
        if "journal" in item and "campaign" in item:
            header = item if i == 0 else header
        elif "run" in item:
            status[int(item["run"])] = item.get("status")
    return header, status


class Journal:
    """The journal being written (use :meth:`open`).

    Attributes
    ----------
    path : Path
    previous : dict
        Run index -> status of the runs already in the journal when it was opened to resume.
    """

    def __init__(self, path: Path, previous: dict, file) -> None:
        self.path = path
        self.previous = previous
        self._file = file

    @classmethod
    def open(cls, out_dir: Path, digests: dict, runs: int, resume: bool) -> "Journal":
        """Start a journal in ``out_dir`` or, with ``resume``, continue the one there.

        Parameters
        ----------
        out_dir : Path
        digests : dict
            Part name (``design``, ``FMUs``, ...) -> hash, and ``campaign`` -> hash of them all.
        runs : int
        resume : bool

        Raises
        ------
        CampaignError
            When resuming a journal of another campaign (other design, scenario or FMUs).
        """
        path = Path(out_dir) / JOURNAL_NAME
        header, previous = read_journal(path) if resume else (None, {})
        if resume and header is None and path.is_file() and path.stat().st_size > 0:
            # a journal whose header cannot be read: starting over would silently redo (and lose) its runs
            raise CampaignError(f"{path} cannot be resumed: its first line is not a campaign journal's header "
                                "(damaged?); run without --resume to start over, or use a new --out")
        if header is not None and header.get("campaign") != digests["campaign"]:
            theirs = header.get("parts") or {}
            differ = [k for k in digests if k != "campaign" and theirs.get(k) != digests[k]]
            raise CampaignError(f"{out_dir} holds another campaign than the one asked to resume (it differs in: "
                                f"{', '.join(differ) or 'its digest'}); use a new --out, or run it again without "
                                "--resume")
        if header is not None:
            with path.open("rb") as tail:
                tail.seek(-1, 2)
                cut = tail.read(1) != b"\n"
            f = path.open("a", encoding="utf-8")
            if cut:  # a line cut short by a crash: end it, so the next row starts a line of its own
                f.write("\n")
        else:
            previous = {}
            f = path.open("w", encoding="utf-8")
            parts = {k: v for k, v in digests.items() if k != "campaign"}
            f.write(json.dumps({"journal": _FORMAT, "campaign": digests["campaign"], "runs": runs,
                                "parts": parts}) + "\n")
            f.flush()
        return cls(path, previous, f)

    def append(self, row: dict) -> None:
        """Write one finished run (a line, flushed)."""
        self._file.write(json.dumps(row, allow_nan=True) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()
