"""Traces as CSV: a header naming the signals (x, y), one row per plan step."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from mastl_cli.errors import TraceError, read_user_file

SIGNAL_COLUMNS = ("x", "y")


def read_trace(path: str | Path) -> np.ndarray:
    """The x, y columns of a CSV file as a [time, 2] float array (other columns are ignored)."""
    path = Path(path)
    text = read_user_file(path, "trace file")
    try:
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as error:
        raise TraceError(f"trace file {path} is not CSV: {error}") from None
    rows = [row for row in rows if any(cell.strip() for cell in row)]
    if not rows:
        raise TraceError(f"trace file {path} is empty; it needs a header line 'x,y' and rows")
    header = [cell.strip() for cell in rows[0]]
    missing = [name for name in SIGNAL_COLUMNS if name not in header]
    if missing:
        raise TraceError(f"trace file {path} has no column {', '.join(missing)}; its header "
                         f"must name the signals, like 'x,y' (found: {','.join(header)})")
    columns = [header.index(name) for name in SIGNAL_COLUMNS]
    if len(rows) == 1:
        raise TraceError(f"trace file {path} has a header but no rows")
    values = np.empty((len(rows) - 1, len(columns)), dtype=np.float64)
    for line, row in enumerate(rows[1:], start=2):
        for j, column in enumerate(columns):
            cell = row[column].strip() if column < len(row) else ""
            try:
                value = float(cell)
            except ValueError:
                raise TraceError(f"{path}:{line}: column {SIGNAL_COLUMNS[j]} holds "
                                 f"{cell!r}, not a number") from None
            if not math.isfinite(value):
                raise TraceError(f"{path}:{line}: column {SIGNAL_COLUMNS[j]} is {cell}; "
                                 "a trace must be finite")
            values[line - 2, j] = value
    return values
