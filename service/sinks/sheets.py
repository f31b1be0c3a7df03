"""Formatted write-only sheets: styled frozen header, widths, number formats, tables, a chart.

Everything here streams (openpyxl write-only mode): column widths and the frozen pane are
set before the first row, rows are appended once, and the table (or autofilter) is added
at the end, when the number of rows is known.  Write-only tables need their column names
given explicitly; they are the header cells' text, as Excel requires.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from datetime import datetime
from itertools import zip_longest
from typing import Any

from openpyxl.cell import WriteOnlyCell
from openpyxl.cell.cell import ILLEGAL_CHARACTERS_RE
from openpyxl.chart import Reference, ScatterChart, Series
from openpyxl.comments import Comment
from openpyxl.styles import Alignment, Font, PatternFill
from openpyxl.utils import get_column_letter
from openpyxl.workbook import Workbook
from openpyxl.worksheet.filters import AutoFilter
from openpyxl.worksheet.table import Table, TableColumn, TableStyleInfo

from service.sinks.rows import DATETIME, DETECTION_COLUMNS, DETECTION_KEYS, Column, Row, excel_datetime

__all__ = ["DetectionSheets", "SheetWriter", "detections_title", "write_chart_sheet"]

HEADER_FONT = Font(bold=True, color="FFFFFF")
HEADER_FILL = PatternFill(fill_type="solid", fgColor="1F4E78")
HEADER_ALIGNMENT = Alignment(horizontal="center", vertical="center", wrap_text=True)
TABLE_STYLE = "TableStyleMedium2"
FROZEN_BELOW_HEADER = "A2"
#: Excel's longest cell text
MAX_CELL_TEXT = 32_767
_PLAIN_FORMATS = ("", "0", "General")
#: the Chart sheet: the chart on top, its data from this row down
CHART_DATA_ROW = 26
CHART_WIDTH_CM, CHART_HEIGHT_CM = 26.0, 12.5
CHART_STYLE = 13
CHART_MARKER_SIZE = 3
CHART_TIME_HEADER = "Elapsed (s)"
#: the Chart sheet's note when nothing is drawn: a column wide enough to read it
NOTE_WIDTH = 120
#: header comments (each column's meaning): the box size in points; larger covers more cells
COMMENT_WIDTH_PT, COMMENT_HEIGHT_PT = 320, 110
COMMENT_AUTHOR = "rgbd-detect"


def detections_title(index: int) -> str:
    """``Detections``, ``Detections (2)``, ..."""
    return "Detections" if index == 1 else f"Detections ({index})"


class SheetWriter:
    """One streamed sheet of ``columns``: call :meth:`append` per row, then :meth:`finish`."""

    def __init__(self, wb: Workbook, title: str, columns: Sequence[Column], *, table_name: str,
                 tables: bool) -> None:
        self.ws = wb.create_sheet(title)
        self.columns = tuple(columns)
        self.rows = 0
        self._table_name = table_name
        self._tables = tables
        self._formats = [None if c.number_format in _PLAIN_FORMATS else c.number_format
                         for c in self.columns]
        for i, c in enumerate(self.columns, start=1):
            self.ws.column_dimensions[get_column_letter(i)].width = c.width
        self.ws.freeze_panes = FROZEN_BELOW_HEADER
        header = []
        for c in self.columns:
            cell = WriteOnlyCell(self.ws, value=c.header)
            cell.font, cell.fill, cell.alignment = HEADER_FONT, HEADER_FILL, HEADER_ALIGNMENT
            if c.doc:  # what the column means, on hovering its header (e.g. Object No. -1)
                cell.comment = Comment(f"{c.header}: {c.doc}", COMMENT_AUTHOR,
                                       width=COMMENT_WIDTH_PT, height=COMMENT_HEIGHT_PT)
            header.append(cell)
        self.ws.append(header)

    def append(self, values: Sequence[Any]) -> None:
        self.ws.append([self._cell(v, fmt) for v, fmt in zip(values, self._formats, strict=True)])
        self.rows += 1

    def _cell(self, value: Any, number_format: str | None) -> Any:
        if number_format == DATETIME and isinstance(value, str):
            value = excel_datetime(value)  # the journal's ISO text: a real Excel date-time
        if value is None or isinstance(value, bool):
            return value
        if isinstance(value, str):
            return text_cell(self.ws, value)
        if isinstance(value, datetime):
            number_format = DATETIME
        if number_format is None:
            return value
        cell = WriteOnlyCell(self.ws, value=value)
        cell.number_format = number_format
        return cell

    def finish(self) -> None:
        """Add the table over the rows (or an autofilter on the header when empty or off)."""
        ref = f"A1:{get_column_letter(len(self.columns))}{self.rows + 1}"
        if self._tables and self.rows:
            table = Table(displayName=self._table_name, ref=ref, autoFilter=AutoFilter(ref=ref))
            table.tableColumns = [TableColumn(id=i, name=c.header)
                                  for i, c in enumerate(self.columns, start=1)]
            table.tableStyleInfo = TableStyleInfo(name=TABLE_STYLE, showRowStripes=True,
                                                  showColumnStripes=False)
            with warnings.catch_warnings():  # "add table columns manually": done above
                warnings.simplefilter("ignore", UserWarning)
                self.ws.add_table(table)
        else:
            self.ws.auto_filter.ref = ref


def clean_text(value: str) -> str:
    """Text Excel accepts: no control characters, at most MAX_CELL_TEXT characters."""
    text: str = ILLEGAL_CHARACTERS_RE.sub("\N{REPLACEMENT CHARACTER}", value)
    return text if len(text) <= MAX_CELL_TEXT else text[: MAX_CELL_TEXT - 1] + "…"


def text_cell(ws: Any, value: str) -> Any:
    """A text cell that stays text (a leading ``=`` would otherwise make it a formula)."""
    text = clean_text(value)
    if not text.startswith("="):
        return text
    cell = WriteOnlyCell(ws, value=text)
    cell.data_type = "s"
    return cell


class DetectionSheets:
    """The Detections sheet(s): a new ``Detections (k)`` every ``row_limit`` rows."""

    def __init__(self, wb: Workbook, *, row_limit: int, tables: bool) -> None:
        self._wb = wb
        self._per_sheet = row_limit - 1  # the header takes a row
        self._tables = tables
        self.sheets: list[SheetWriter] = []
        self._new_sheet()

    def _new_sheet(self) -> None:
        k = len(self.sheets) + 1
        name = "DetectionsTable" if k == 1 else f"DetectionsTable{k}"
        self.sheets.append(SheetWriter(self._wb, detections_title(k), DETECTION_COLUMNS,
                                       table_name=name, tables=self._tables))

    def append(self, row: Row) -> None:
        if self.sheets[-1].rows >= self._per_sheet:
            self._new_sheet()
        self.sheets[-1].append([row[k] for k in DETECTION_KEYS])

    def finish(self) -> None:
        for sheet in self.sheets:
            sheet.finish()


def write_chart_sheet(wb: Workbook, series: Sequence[tuple[str, Sequence[tuple[float, float | None]]]],
                      *, title: str, empty_note: str) -> None:
    """A ``Chart`` sheet: distance over time, one scatter series per (label, points);
    ``empty_note`` (what was logged, and why nothing is drawn) when there is no series."""
    ws = wb.create_sheet("Chart")
    if not series:
        ws.column_dimensions["A"].width = NOTE_WIDTH
        ws.append([text_cell(ws, empty_note)])
        return
    for i in range(2 * len(series)):
        ws.column_dimensions[get_column_letter(i + 1)].width = len(CHART_TIME_HEADER) + 2
    for _ in range(CHART_DATA_ROW - 1):
        ws.append([])
    header: list[Any] = []
    for label, _ in series:
        header += [CHART_TIME_HEADER, text_cell(ws, f"{label} (m)")]
    ws.append(header)
    columns = [points for _, points in series]
    for row in zip_longest(*columns, fillvalue=(None, None)):
        ws.append([v for point in row for v in point])
    chart = ScatterChart()
    chart.title = title
    chart.style = CHART_STYLE
    chart.width, chart.height = CHART_WIDTH_CM, CHART_HEIGHT_CM
    chart.x_axis.title = CHART_TIME_HEADER
    chart.y_axis.title = "Distance (m)"
    chart.x_axis.delete = False
    chart.y_axis.delete = False
    for i, (_, points) in enumerate(series):
        last = CHART_DATA_ROW + len(points)
        xs = Reference(ws, min_col=2 * i + 1, min_row=CHART_DATA_ROW + 1, max_row=last)
        ys = Reference(ws, min_col=2 * i + 2, min_row=CHART_DATA_ROW, max_row=last)
        s = Series(ys, xs, title_from_data=True)
        s.marker.symbol = "circle"
        s.marker.size = CHART_MARKER_SIZE
        chart.series.append(s)
    ws.add_chart(chart, "A1")
