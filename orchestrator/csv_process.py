"""The CSV formatter process: rows in as raw float64 frames on stdin, ``repr``-exact text out.

Started by :class:`orchestrator.results.CsvWriter` with ``process=True`` as
``python -I csv_process.py PATH WIDTH``, after the writer has written the header. Each
frame is a little-endian uint32 row count followed by ``rows * WIDTH`` float64 values;
the frame's rows are formatted as :meth:`CsvWriter.write_rows` formats them, appended to
``PATH`` and flushed. At the end of stdin (the master closed it, or died) every whole frame
received has been written and the process exits 0; a frame cut short is dropped, so the
file only ever holds whole rows. SIGINT is ignored: Ctrl-C in a terminal reaches the whole
process group, and the master decides when the run ends. Standard library only (it starts
in a few milliseconds); an error writing the file is one line on stderr and exit status 1.
"""

import os
import signal
import struct
import sys


def _read(stream, n: int) -> bytes:
    parts, got = [], 0
    while got < n:
        part = stream.read(n - got)
        if not part:
            break
        parts.append(part)
        got += len(part)
    return b"".join(parts)


def main(path: str, width: int) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    source = sys.stdin.buffer
    fsync = bool(os.environ.get("COSIM_FSYNC"))
    try:
        with open(path, "a", newline="\n", encoding="utf-8") as out:
            while True:
                head = _read(source, 4)
                if len(head) < 4:
                    return 0
                (rows,) = struct.unpack("<I", head)
                data = _read(source, rows * width * 8)
                if len(data) < rows * width * 8:
                    return 0  # the master died inside a frame: keep only whole rows
                flat = memoryview(data).cast("d").tolist()
                table = [flat[i:i + width] for i in range(0, len(flat), width)]
                out.write(repr(table)[2:-2].replace("], [", "\n").replace(", ", ",") + "\n")
                out.flush()
                if fsync:
                    os.fsync(out.fileno())
    except OSError as exc:
        print(f"writing {path} failed: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2])))
