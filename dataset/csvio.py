"""CSV reading shared by the plan and the import: per-line errors, numbers with optional units.

Technicians edit these files in spreadsheets, so reading is forgiving about what does not matter
(surrounding spaces, a blank line, a ``mm`` typed after a number in a ``_mm`` column) and strict about
what does (a wrong unit, a missing value, a number out of range), naming the line and column of each
problem.  Line numbers count the header as line 1, as a spreadsheet shows them.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator


@dataclass(frozen=True)
class RowError:
    """One problem in a CSV file: the 1-based line (header = 1), the column (or ``""``) and what is wrong."""

    line: int
    column: str
    message: str

    def __str__(self) -> str:
        if not self.line and not self.column:  # line 0: the file as a whole (missing, a folder, not text)
            return self.message
        where = f"line {self.line}" + (f", column {self.column!r}" if self.column else "")
        return f"{where}: {self.message}"


class CsvError(ValueError):
    """A CSV file with problems; ``errors`` lists every one (not just the first)."""

    def __init__(self, path: str | Path, errors: list[RowError]):
        self.path = str(path)
        self.errors = list(errors)
        lines = "\n".join(f"  {e}" for e in self.errors)
        super().__init__(f"{path}: {len(self.errors)} problem(s):\n{lines}")


#: The unit suffixes a column name may carry and the unit text accepted after a number in a cell.
COLUMN_UNITS = {"_mm": "mm", "_n": "N", "_deg": "deg", "_rad": "rad", "_s": "s", "_mpa": "MPa",
                "_per_mm": "1/mm"}

_NUM_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z/°0-9]*)\s*$")


def column_unit(column: str) -> str | None:
    for suffix in sorted(COLUMN_UNITS, key=len, reverse=True):
        if column.endswith(suffix):
            return COLUMN_UNITS[suffix]
    return None


def parse_number(text: str, *, column: str) -> float:
    """Parse a cell of a unit-suffixed column; a unit typed in the cell must be the column's.

    >>> parse_number("12.5", column="diameter_mm"), parse_number(" 12.5 mm", column="diameter_mm")
    (12.5, 12.5)
    >>> parse_number("1.2 cm", column="diameter_mm")
    Traceback (most recent call last):
    ...
    ValueError: '1.2 cm' is in cm, but column 'diameter_mm' is in mm: convert it to mm
    """
    m = _NUM_RE.match(text.replace(",", ".") if text.count(",") == 1 and "." not in text else text)
    if not m:
        raise ValueError(f"{text.strip()!r} is not a number")
    value, unit = float(m.group(1)), m.group(2)
    expected = column_unit(column)
    if unit and unit.lower() not in {(expected or "").lower(), "°" if expected == "deg" else "-"}:
        raise ValueError(f"{text.strip()!r} is in {unit}, but column {column!r} is in {expected}: "
                         f"convert it to {expected}")
    if not math.isfinite(value):
        raise ValueError(f"{text.strip()!r} is not a finite number")
    return value


def read_rows(path: str | Path) -> tuple[list[str], Iterator[tuple[int, dict[str, str]]]]:
    """Header (stripped names) and ``(line, row)`` pairs, blank lines skipped.  Raises CsvError if empty."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise CsvError(p, [RowError(0, "", "file not found")]) from None
    except IsADirectoryError:
        raise CsvError(p, [RowError(0, "", "is a folder, not a CSV file")]) from None
    except OSError as exc:  # permissions, a device file, ...: the reason without a traceback
        raise CsvError(p, [RowError(0, "", f"cannot be read ({exc.strerror or exc})")]) from None
    except UnicodeDecodeError as exc:
        raise CsvError(p, [RowError(0, "", f"not UTF-8 text ({exc}); save it as CSV UTF-8")]) from None
    lines = text.splitlines()
    try:
        dialect = csv.Sniffer().sniff(lines[0], delimiters=",;\t") if lines else csv.excel
    except csv.Error:
        dialect = csv.excel
    reader = csv.reader(lines, dialect)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise CsvError(p, [RowError(1, "", "the file is empty; it needs a header row")]) from None

    def rows():
        for lineno, cells in enumerate(reader, start=2):
            if not any(c.strip() for c in cells):
                continue
            if len(cells) > len(header):
                yield lineno, None
                continue
            cells = cells + [""] * (len(header) - len(cells))
            yield lineno, {h: c.strip() for h, c in zip(header, cells)}

    return header, rows()
