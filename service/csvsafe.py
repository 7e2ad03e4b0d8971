"""CSV that is safe to open in a spreadsheet (OWASP, "CSV Injection").

A text cell that begins with = + - @, a tab or a carriage return is read by Excel, LibreOffice and Google Sheets as a
formula (`=1+2*cmd|' /C calc'!A0` runs a program). Such a cell gets a leading single quote, which the spreadsheet
shows as text; the csv module quotes cells and doubles embedded quotes. Numbers stay numbers: int and float values,
and text that is a plain number such as the label "-5" or "-1.5e-3", are written as they are.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Iterable
from typing import IO, Any

FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
PLAIN_NUMBER = re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$")


def safe_cell(value: Any) -> Any:
    """The value as a CSV cell that no spreadsheet runs as a formula."""
    if value is None or isinstance(value, bool | int | float):
        return value
    text = str(value)
    if text.startswith(FORMULA_START) and not PLAIN_NUMBER.match(text):
        return "'" + text
    return text


class SafeWriter:
    """csv.writer whose every cell goes through safe_cell."""

    def __init__(self, stream: IO[str], **options: Any):
        self._writer = csv.writer(stream, **options)

    def writerow(self, row: Iterable[Any]) -> None:
        self._writer.writerow([safe_cell(cell) for cell in row])

    def writerows(self, rows: Iterable[Iterable[Any]]) -> None:
        for row in rows:
            self.writerow(row)


def writer(stream: IO[str], **options: Any) -> SafeWriter:
    """A csv.writer (same options) that escapes formula cells."""
    return SafeWriter(stream, **options)
