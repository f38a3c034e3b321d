"""CSV tables of the suite (index.csv, suite.csv): typed values in, typed values out.

Booleans are written ``true``/``false``, a missing value as an empty field, floats in their
shortest exact form; :func:`read_csv` turns them back.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any

from ..exceptions import RunFolderError, SuiteError
from ..schema import finite


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if finite(v) else ""
    return str(v)


#: Columns always read as text (some hold a number when they list a single item).
TEXT_COLUMNS = frozenset({
    "scenario", "path_kind", "path_detail", "motion_kinds", "target_links", "radii_m",
    "camera_fault", "obstacle_attempts", "method", "overrides", "collided_links", "failure",
    "failures", "collision_class", "error",
})


def _parse(text: str, as_text: bool = False):
    if text == "":
        return None
    if as_text:
        return text
    if text in ("true", "false"):
        return text == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


class CsvWriter:
    """Rows appended to a CSV file as they come, flushed after each (a context manager)."""

    def __init__(self, path: str | Path, columns: tuple[str, ...] | list[str]):
        self.path = Path(path)
        self.columns = list(columns)

    def __enter__(self) -> CsvWriter:
        try:
            self._f = open(self.path, "w", newline="", encoding="utf-8")
        except OSError as exc:
            raise RunFolderError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self._w = csv.writer(self._f)
        self._w.writerow(self.columns)
        self._f.flush()
        return self

    def write(self, row: dict) -> None:
        """Append one row (missing columns are empty)."""
        self._w.writerow([_cell(row.get(c)) for c in self.columns])
        self._f.flush()

    def __exit__(self, *exc) -> None:
        self._f.close()


def write_csv(path: str | Path, rows: list[dict], columns: tuple[str, ...] | list[str]) -> Path:
    """Write ``rows`` to ``path`` at once (through a temporary file renamed into place)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with CsvWriter(tmp, columns) as w:
            for r in rows:
                w.write(r)
        os.replace(tmp, path)
    except OSError as exc:
        raise RunFolderError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def read_columns(path: str | Path) -> list[str]:
    """The header of a CSV file: its column names (none for an empty file).

    Raises:
        RunFolderError: the file is missing or not readable.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return next(csv.reader(f), [])
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        msg = getattr(exc, "strerror", None) or exc
        raise RunFolderError(f"cannot read {path}: {msg}") from None


def nan_equal(a: Any, b: Any) -> bool:
    """Equality of two row values, NaN equal to NaN."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def read_csv(path: str | Path) -> list[dict]:
    """Rows of a CSV file written by this module, values typed back.

    ``TEXT_COLUMNS`` stay text; the others become bool, int or float where they read as one.

    Raises:
        RunFolderError: the file is missing or not readable.
        SuiteError: a row with fewer or more fields than the header (row 1 is the first
            after the header).
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, [])
            twice = sorted({c for c in header if header.count(c) > 1})
            if twice:
                raise SuiteError(f"{path}: the header repeats the column(s) "
                                 f"{', '.join(twice)}; every column must be named once")
            rows: list[dict] = []
            for row in reader:
                if not row:  # a blank line, skipped as csv.DictReader skips it
                    continue
                if len(row) != len(header):
                    raise SuiteError(f"{path}, row {len(rows) + 1} (line {reader.line_num}): "
                                     f"{len(row)} fields where the header has {len(header)}; "
                                     "every row must have one field per column")
                rows.append({k: _parse(v, k in TEXT_COLUMNS) for k, v in zip(header, row)})
            return rows
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        msg = getattr(exc, "strerror", None) or exc
        raise RunFolderError(f"cannot read {path}: {msg}") from None
