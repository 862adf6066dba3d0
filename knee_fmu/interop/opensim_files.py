"""OpenSim ``.sto``/``.mot`` tables (STOFileAdapter conventions), read and written with numpy only.

File layout::

    <table name>            (version=1 files; version=3 files may omit it)
    version=1               (or 3)
    nRows=N                 (``nRows N`` is accepted too)
    nColumns=M              (time included)
    inDegrees=yes           (or no: rotational columns in radians)
    <free text lines>
    endheader
    time<TAB>col1<TAB>...   (column labels)
    0.0<TAB>...             (N rows of M numbers)

Values are returned as read: converting degrees is the caller's business
(:func:`rotational_columns` names the columns ``inDegrees`` applies to).
The package does not require ``opensim``; the tests cross-check with it when installed.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import KneeFmuError


class OpenSimFileError(KneeFmuError, ValueError):
    """An unusable .sto/.mot file: ``path``, and where known the 1-based ``line`` and the ``column`` name."""

    def __init__(self, path, problem: str, line: int | None = None, column: str | None = None):
        where = str(path)
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column {column!r}"
        super().__init__(f"{where}: {problem}")
        self.path, self.line, self.column, self.problem = Path(path), line, column, problem


@dataclass
class Table:
    """A table read from a .sto/.mot file.

    columns: label -> (nRows,) array, ``time`` first (s); in_degrees: the
    header's ``inDegrees`` (None when absent); header: every ``key=value``
    header entry (lower-case keys); name: the first header line when it is
    not a ``key=value`` line.
    """
    path: Path
    columns: dict
    in_degrees: bool | None = None
    header: dict = field(default_factory=dict)
    name: str = ""

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    @property
    def labels(self) -> list:
        return list(self.columns)


def _header_entry(line: str):
    """(key, value) of ``key=value`` or ``nRows 12`` header lines, else None."""
    s = line.strip()
    if "=" in s:
        key, _, value = s.partition("=")
        key = key.strip()
        if key and " " not in key:
            return key.lower(), value.strip()
        return None
    parts = s.split()
    if len(parts) == 2 and parts[0].lower() in ("nrows", "ncolumns", "version"):
        return parts[0].lower(), parts[1]
    return None


def _split(line: str) -> list:
    # STOFileAdapter writes tabs; older tools pad with spaces as well
    return [c.strip() for c in line.split("\t") if c.strip()] if "\t" in line else line.split()


def read_table(path, required=()) -> Table:
    """Read a .sto/.mot file; raises OpenSimFileError naming the file and the line or column.

    required: column labels that must be present (``time`` always is).
    """
    path = Path(path)
    lines = _read_lines(path)
    end = next((i for i, l in enumerate(lines) if l.strip().lower() == "endheader"), None)
    if end is None:
        raise OpenSimFileError(path, "missing end of header block: no 'endheader' line", line=len(lines))
    header, name, in_degrees = _read_header(path, lines[:end])
    labels, label_line = _read_labels(path, lines, end)
    data, row_lines = _read_rows(path, lines, labels, label_line)
    _check_against_header(path, lines, header, data, labels, label_line, row_lines)
    columns = {n: data[:, j].copy() for j, n in enumerate(labels)}
    for n in required:
        if n not in columns:
            raise OpenSimFileError(path, f"required column missing; columns are {labels[:12]}"
                                   + ("..." if len(labels) > 12 else ""), column=n)
    return Table(path, columns, in_degrees, header, name)


def _read_lines(path: Path) -> list:
    """The file's lines; OpenSimFileError when it is missing, unreadable or empty."""
    if not path.is_file():
        raise OpenSimFileError(path, "file not found" if not path.exists() else "not a regular file")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise OpenSimFileError(path, f"cannot read: {exc}") from exc
    lines = text.splitlines()
    if not any(l.strip() for l in lines):
        raise OpenSimFileError(path, "file is empty")
    return lines


def _read_header(path: Path, head: list):
    """(header entries {lower-case key: text}, the table's name (first line), inDegrees as bool or None) of the lines
    before ``endheader``."""
    header, name = {}, ""
    for i, l in enumerate(head):
        entry = _header_entry(l)
        if entry is not None:
            header[entry[0]] = entry[1]
        elif i == 0 and l.strip():
            name = l.strip()
    in_degrees = None
    if "indegrees" in header:
        v = header["indegrees"].lower()
        if v not in ("yes", "no"):
            line = next(i for i, l in enumerate(head) if l.strip().lower().startswith("indegrees")) + 1
            raise OpenSimFileError(path, f"inDegrees must be 'yes' or 'no', got {header['indegrees']!r}", line=line)
        in_degrees = v == "yes"
    return header, name, in_degrees


def _read_labels(path: Path, lines: list, end: int):
    """(column labels, 0-based index of their line) after the ``endheader`` line ``end``: first ``time``, none twice."""
    label_line = end + 1
    while label_line < len(lines) and not lines[label_line].strip():
        label_line += 1
    if label_line >= len(lines):
        raise OpenSimFileError(path, "no column labels after 'endheader'", line=end + 1)
    labels = _split(lines[label_line])
    if labels[0].lower() != "time":
        raise OpenSimFileError(path, f"the first column must be 'time', got {labels[0]!r}", line=label_line + 1,
                               column=labels[0])
    labels[0] = "time"
    dup = next((n for n in labels if labels.count(n) > 1), None)
    if dup is not None:
        raise OpenSimFileError(path, "column label appears more than once", line=label_line + 1, column=dup)
    return labels, label_line


def _read_rows(path: Path, lines: list, labels: list, label_line: int):
    """(data (n_rows, n_columns), 0-based line index of each data row): numbers only, one per column, all finite."""
    fast = _parsed_rows(lines, labels, label_line)
    if fast is not None:
        data, row_lines = fast
    else:
        data, row_lines = _checked_rows(path, lines, labels, label_line)
    bad = np.argwhere(~np.isfinite(data))
    if bad.size:
        r, j = bad[0]
        raise OpenSimFileError(path, f"non-finite value {_cell(lines, row_lines[r], j)!r}", line=row_lines[r] + 1,
                               column=labels[j])
    return data, row_lines


def _parsed_rows(lines: list, labels: list, label_line: int):
    """(data, row lines) by numpy's compiled reader when every data row is plainly numeric with one value per column
    (all tab-separated or all space-separated); None otherwise, and _checked_rows finds and names the problem."""
    rows = [(i, text) for i, text in ((i, lines[i].strip()) for i in range(label_line + 1, len(lines))) if text]
    row_lines = [i for i, _ in rows]
    tabbed = sum("\t" in text for _, text in rows)
    if not rows or tabbed not in (0, len(rows)):
        return None
    try:
        data = np.loadtxt(io.StringIO("\n".join(text for _, text in rows)), dtype=float,
                          delimiter="\t" if tabbed else None, comments=None, ndmin=2)
    except ValueError:
        return None
    return (data, row_lines) if data.shape == (len(row_lines), len(labels)) else None


def _checked_rows(path: Path, lines: list, labels: list, label_line: int):
    """(data, row lines) row by row, raising OpenSimFileError at the first row that is short, long or not numeric."""
    rows, row_lines = [], []     # row_lines: 0-based line index of each data row (blank lines skipped)
    for i in range(label_line + 1, len(lines)):
        cells = _split(lines[i])
        if not cells:
            continue
        row_lines.append(i)
        if len(cells) != len(labels):
            what = "truncated row" if len(cells) < len(labels) else "row too long"
            raise OpenSimFileError(path, f"{what}: {len(cells)} values for {len(labels)} columns", line=i + 1)
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            j = next(j for j, c in enumerate(cells) if not _is_number(c))
            raise OpenSimFileError(path, f"non-numeric value {cells[j]!r}", line=i + 1, column=labels[j]) from None
    if not rows:
        raise OpenSimFileError(path, "no data rows after the column labels", line=label_line + 1)
    return np.array(rows, float), row_lines


def _check_against_header(path, lines, header, data, labels, label_line, row_lines):
    """nRows/nColumns as the header says, and time increasing."""
    if "nrows" in header and _is_number(header["nrows"]) and int(float(header["nrows"])) != len(data):
        raise OpenSimFileError(path, f"header says nRows={header['nrows']} but {len(data)} data rows follow "
                                     "(truncated file?)", line=len(lines))
    if "ncolumns" in header and _is_number(header["ncolumns"]) and int(float(header["ncolumns"])) != len(labels):
        raise OpenSimFileError(path, f"header says nColumns={header['ncolumns']} but {len(labels)} column labels",
                               line=label_line + 1)
    if np.any(np.diff(data[:, 0]) <= 0):
        r = int(np.flatnonzero(np.diff(data[:, 0]) <= 0)[0]) + 1
        raise OpenSimFileError(path, f"time must increase, got {_cell(lines, row_lines[r], 0)} after "
                                     f"{_cell(lines, row_lines[r - 1], 0)}", line=row_lines[r] + 1, column="time")


def _cell(lines, i: int, j: int) -> str:
    """The j-th value of line i as written in the file."""
    return _split(lines[i])[j]


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def rotational_columns(labels) -> list:
    """Labels ``inDegrees`` applies to: every column but time, translations, forces, moments, positions."""
    return [n for n in labels if n != "time" and not _is_non_rotational(n)]


def _is_non_rotational(name: str) -> bool:
    base = name[:-2] if name.endswith(("_r", "_l")) else name
    low = name.lower()
    return base.endswith(("_tx", "_ty", "_tz")) or "force" in low or "torque" in low or "moment" in low \
        or name.endswith(("_px", "_py", "_pz", "_vx", "_vy", "_vz"))


def write_table(path, columns: dict, *, name: str = "", in_degrees: bool = False, version: int = 1,
                comments=(), fmt: str = "%.10g") -> Path:
    """Write {label: array} (``time`` first or added first) as an OpenSim .sto/.mot; returns the path.

    version: 1 (a name line, then ``version=1``, nRows, nColumns, inDegrees)
    or 3 (as STOFileAdapter 4.x: no name line, ``version=3`` and the same
    keys); comments: extra header lines (e.g. a units note); values are
    written as given (pass degrees when in_degrees is True).
    """
    if version not in (1, 3):
        raise ValueError(f"version must be 1 or 3, got {version!r}")
    if "time" not in columns:
        raise ValueError("columns need a 'time' entry (s)")
    labels = ["time"] + [n for n in columns if n != "time"]
    for n in labels:
        if not n or any(c.isspace() for c in n):
            raise ValueError(f"column label {n!r} must be non-empty without white space")
    data = np.column_stack([np.asarray(columns[n], float).ravel() for n in labels]) if len(columns["time"]) \
        else np.zeros((0, len(labels)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    head = []
    if version == 1:
        head.append(name or path.stem)
    head += [f"version={version}", f"nRows={data.shape[0]}", f"nColumns={data.shape[1]}",
             f"inDegrees={'yes' if in_degrees else 'no'}"]
    head += [c for c in comments if c.strip().lower() != "endheader"]
    head += ["endheader", "\t".join(labels)]
    with path.open("w", encoding="utf-8", newline="\n") as f:
        f.write("\n".join(head) + "\n")
        if data.size:
            np.savetxt(f, data, delimiter="\t", fmt=fmt)
    return path

