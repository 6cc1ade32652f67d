"""Results on disk: a CSV or a Parquet file written as the run goes.

The first column is ``time`` (s), the others are named ``component.variable`` and hold
the FMUs' values in their declared (SI) units (String columns last). In the CSV, values are
written with ``repr`` so a file read back gives the same floats bit for bit; rows are
appended in chunks and flushed to disk after each chunk, so a failed run leaves every
completed row on disk. The Parquet file (for long runs: smaller, faster to write and read)
holds the same columns as float64 (String columns as strings), written one row group at a
time; its footer is written when the file is closed, so a process killed outright
(SIGKILL) leaves a file that cannot be read (docs/reliability.md).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from fmus.errors import AirbearingError

__all__ = ["CsvWriter", "ParquetWriter", "RESULT_FORMATS", "result_file_name", "open_writer", "read_csv",
           "read_parquet", "read_results", "find_results", "ResultsFileError"]

#: the formats of a results file, by the name of ``--format``
RESULT_FORMATS = ("csv", "parquet")


class ResultsFileError(AirbearingError, ValueError):
    """A results file that cannot be read or written as asked."""


def result_file_name(fmt: str) -> str:
    """``results.csv`` or ``results.parquet``.

    Raises
    ------
    ResultsFileError
        For a format not in :data:`RESULT_FORMATS`.
    """
    if fmt not in RESULT_FORMATS:
        raise ResultsFileError(f"results format {fmt!r}: choose one of {', '.join(RESULT_FORMATS)}")
    return f"results.{fmt}"


class CsvWriter:
    """Append-only CSV writer with an explicit flush.

    Parameters
    ----------
    path : path
        File to write (replaced if it exists; parent folders are created).
    columns : sequence of str
        Header, ``time`` first.
    process : bool
        Format the text in a process of its own (:mod:`orchestrator.csv_process`): the
        rows go to it as raw floats, and the ``repr`` of every value (most of a CSV
        writer's time) runs beside the simulation instead of in it. The file is the same,
        byte for byte. Rows given are written even if this process dies (the formatter
        finishes its whole frames); :meth:`close` waits for them. Only for numeric rows
        (a call with ``texts`` formats them here).
    """

    def __init__(self, path: Union[str, Path], columns: Sequence[str], process: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.rows_written = 0
        self._process = None
        self._file = open(self.path, "w", newline="\n", encoding="utf-8")
        self._file.write(",".join(self.columns) + "\n")
        self.flush()
        if process:
            self._file.close()
            self._process = _start_formatter(self.path, len(self.columns))

    def write_rows(self, rows: np.ndarray, texts: Optional[Sequence[Sequence[str]]] = None) -> None:
        """Append rows (a 2-D array of the numeric columns) and flush them to disk.

        ``texts`` holds, per row, the values of the String columns, which come after the
        numeric ones in the header; each is written as a quoted CSV field.
        """
        if len(rows) == 0:
            return
        if self._process is not None and texts is None:
            block = np.ascontiguousarray(rows, dtype="<f8")
            try:
                self._process.stdin.write(len(block).to_bytes(4, "little") + block.tobytes())
                self._process.stdin.flush()
            except (BrokenPipeError, OSError):
                raise self._failed() from None
            self.rows_written += len(rows)
            return
        if self._process is not None:
            raise ResultsFileError(f"{self.path}: String columns are written by an in-process CsvWriter "
                                   "(process=False)")
        numeric = np.asarray(rows, dtype=float).tolist()
        if texts is None:
            # the list's repr formats every float with repr in C: the rows, without the brackets
            # and with ", " -> "," (neither occurs inside a float's repr)
            text = repr(numeric)[2:-2].replace("], [", "\n").replace(", ", ",")
        else:
            text = "\n".join(",".join([*map(repr, row), *map(_quote, strings)])
                              for row, strings in zip(numeric, texts))
        self._file.write(text + "\n")
        self.rows_written += len(rows)
        self.flush()

    def _failed(self) -> "ResultsFileError":
        self._process.wait()
        message = self._process.stderr.read().decode(errors="replace").strip().splitlines()
        self._process.stderr.close()
        return ResultsFileError(message[-1] if message else f"writing {self.path}: the CSV formatter process "
                                f"ended with status {self._process.returncode}")

    def flush(self) -> None:
        """Push what was written to the operating system (survives the process failing)."""
        if self._process is not None:
            return  # the formatter flushes every frame
        self._file.flush()
        os.fsync(self._file.fileno()) if os.environ.get("COSIM_FSYNC") else None

    def close(self) -> None:
        """Write what is left and close the file (wait for the formatter process)."""
        if self._process is not None:
            process, self._process = self._process, None
            try:
                process.stdin.close()
            except OSError:
                pass
            if process.wait() != 0:
                self._process = process
                raise self._failed()
            process.stderr.close()
            return
        if not self._file.closed:
            self.flush()
            self._file.close()

    def __enter__(self) -> "CsvWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _start_formatter(path: Path, width: int):
    """The formatter process, appending to ``path`` (header written), in a session of its own."""
    import subprocess
    import sys

    script = Path(__file__).with_name("csv_process.py")
    process = subprocess.Popen([sys.executable, "-I", str(script), str(path), str(width)], stdin=subprocess.PIPE,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        import fcntl

        fcntl.fcntl(process.stdin.fileno(), 1031, 1 << 20)  # F_SETPIPE_SZ: room for several frames
    except (ImportError, OSError):
        pass
    return process


class ParquetWriter:
    """Append-only Parquet writer: the rows in row groups of up to :attr:`ROW_GROUP` rows.

    Same interface as :class:`CsvWriter`. Rows given to :meth:`write_rows` wait in memory
    until a row group is full (at most :attr:`ROW_GROUP` rows), so memory stays bounded;
    :meth:`close` writes the rest and the footer (the file is readable only after it).

    Parameters
    ----------
    path : path
        File to write (replaced if it exists; parent folders are created).
    columns : sequence of str
        Header, ``time`` first; the numeric columns, then ``n_text`` String columns.
    n_text : int
        How many of the last columns hold strings.
    """

    ROW_GROUP = 8192

    def __init__(self, path: Union[str, Path], columns: Sequence[str], n_text: int = 0) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self._pa = pa
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(columns)
        self.n_numeric = len(self.columns) - n_text
        self.schema = pa.schema([(c, pa.float64()) for c in self.columns[:self.n_numeric]]
                                + [(c, pa.string()) for c in self.columns[self.n_numeric:]])
        self.rows_written = 0
        self._pending: list = []
        self._pending_rows = 0
        self._writer = pq.ParquetWriter(str(self.path), self.schema, compression="zstd")

    def write_rows(self, rows: np.ndarray, texts: Optional[Sequence[Sequence[str]]] = None) -> None:
        """Append rows (a 2-D array of the numeric columns, and per row the String values)."""
        if len(rows) == 0:
            return
        self._pending.append((np.array(rows, dtype=float), None if texts is None else [list(r) for r in texts]))
        self._pending_rows += len(rows)
        self.rows_written += len(rows)
        if self._pending_rows >= self.ROW_GROUP:
            self.flush()

    def flush(self) -> None:
        """Write the rows waiting as one row group."""
        if not self._pending:
            return
        pa = self._pa
        numeric = np.concatenate([r for r, _ in self._pending])
        arrays = [pa.array(numeric[:, j]) for j in range(self.n_numeric)]
        if self.n_numeric < len(self.columns):
            texts = [row for _, t in self._pending for row in t]
            arrays += [pa.array([str(row[j]) for row in texts], type=pa.string())
                       for j in range(len(self.columns) - self.n_numeric)]
        self._pending, self._pending_rows = [], 0
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))

    def close(self) -> None:
        if self._writer is not None:
            self.flush()
            self._writer.close()
            self._writer = None

    def __enter__(self) -> "ParquetWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_writer(path: Union[str, Path], columns: Sequence[str], n_text: int = 0, process: bool = False):
    """A :class:`ParquetWriter` for a ``.parquet`` path, else a :class:`CsvWriter` (formatting in a
    process of its own if ``process`` and there are no String columns)."""
    if Path(path).suffix == ".parquet":
        return ParquetWriter(path, columns, n_text)
    return CsvWriter(path, columns, process=process and n_text == 0)


def _quote(value: str) -> str:
    """A String value as one CSV field: in double quotes, quotes doubled, line breaks kept."""
    return '"' + str(value).replace('"', '""') + '"'


def read_csv(path: Union[str, Path]) -> dict[str, np.ndarray]:
    """Read a results CSV back as ``{column: array}`` (an empty file gives empty arrays).

    Numeric columns come back as float arrays; quoted (String) columns as object arrays of str.
    A gzip-compressed one (``.csv.gz``: a regression baseline's signals) is read the same way.
    """
    import gzip

    path = Path(path)
    with open(path, "rb") as raw:
        packed = raw.read(2) == b"\x1f\x8b"
    opener = gzip.open if packed else open
    with opener(path, "rt", encoding="utf-8", newline="") as f:
        header = f.readline().strip().split(",")
        body = f.read()
    if '"' not in body:
        numbered = [(n, line.strip().split(",")) for n, line in enumerate(body.splitlines(), start=2) if line.strip()]
        _check_row_lengths(path, header, numbered)
        rows = [r for _, r in numbered]
        data = np.array(rows, dtype=float).reshape(len(rows), len(header))
        return {name: data[:, j] for j, name in enumerate(header)}
    import csv
    import io

    reader = csv.reader(io.StringIO(body))
    numbered = [(reader.line_num + 1, r) for r in reader if r]
    _check_row_lengths(path, header, numbered)
    rows = [r for _, r in numbered]
    out = {}
    for j, name in enumerate(header):
        col = [r[j] for r in rows]
        try:
            out[name] = np.array(col, dtype=float)
        except ValueError:  # a String column
            out[name] = np.array(col, dtype=object)
    return out


def _check_row_lengths(path: Path, header: list, numbered: list) -> None:
    """Every row as long as the header (ResultsFileError naming the first line that is not)."""
    for line, row in numbered:
        if len(row) != len(header):
            raise ResultsFileError(f"{path} line {line} has {len(row)} values, its header {len(header)} columns"
                                   + (" (the last row, cut short: was the run stopped while writing?)"
                                      if line == numbered[-1][0] else "") + "; remove or complete that line")


def read_parquet(path: Union[str, Path]) -> dict[str, np.ndarray]:
    """Read a results Parquet file back as ``{column: array}`` (floats; String columns as object arrays).

    Raises
    ------
    ResultsFileError
        A file that is not Parquet, or one whose run was killed before it was closed.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(str(path))
    except (pa.ArrowInvalid, OSError) as exc:
        raise ResultsFileError(f"{path} cannot be read as Parquet ({exc}); a run killed outright leaves its Parquet "
                               "file without the footer: write CSV (--format csv) where that matters") from None
    out = {}
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            out[name] = np.array(col.to_pylist(), dtype=object)
        else:
            out[name] = col.to_numpy().astype(float, copy=False)
    return out


def read_results(path: Union[str, Path]) -> dict[str, np.ndarray]:
    """Read a results file, CSV or Parquet by its suffix, as ``{column: array}``."""
    return read_parquet(path) if Path(path).suffix == ".parquet" else read_csv(path)


def find_results(folder: Union[str, Path]) -> Optional[Path]:
    """The results file of a results folder: the one its ``summary.json`` names, else
    ``results.csv`` or ``results.parquet`` (None if there is none)."""
    import json

    folder = Path(folder)
    try:
        named = json.loads((folder / "summary.json").read_text()).get("results_file")
    except (OSError, ValueError, AttributeError):
        named = None
    if isinstance(named, str) and (folder / Path(named).name).is_file():
        return folder / Path(named).name
    for fmt in RESULT_FORMATS:
        if (folder / result_file_name(fmt)).is_file():
            return folder / result_file_name(fmt)
    return None
