"""Tables that stay whole on a narrow terminal or in a pipe: key columns are never cut.

A rich table is cut to the console's width: 80 columns when output goes to a pipe or a file. The
key columns of a table (a run id, a method, a variant, a status) never wrap and never shrink; the
other columns wrap or fold into what is left. When even that does not fit, each row is printed as
a block of `column  value` lines instead (the long format), which no width cuts. Markdown and CSV
are for machines.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from rich import box
from rich.cells import cell_len
from rich.console import Console
from rich.table import Table

#: How a table is printed: a rich table (the long format when it does not fit), always the long
#: format, a markdown pipe table, or CSV.
Format = Literal["table", "long", "markdown", "csv"]


@dataclass(frozen=True)
class Rows:
    """A table as text: column names, rows of cells, and the key columns that must stay whole."""

    title: str
    columns: Sequence[str]
    rows: Sequence[Sequence[str]]
    keys: frozenset[str] = frozenset()
    """Columns never wrapped or shortened."""
    left: frozenset[str] = frozenset()
    """Columns aligned left (the rest: right, as numbers are)."""
    notes: Sequence[str] = ()
    """Lines printed under the table (what its figures are)."""
    not_in_table: frozenset[str] = frozenset()
    """Columns the rich table leaves out when it does not fit the width with them (what a key
    column says already); the long format and markdown always show them."""

    def __post_init__(self) -> None:
        unknown = (self.keys | self.left | self.not_in_table) - set(self.columns)
        if unknown:
            raise ValueError(f"not columns of the table: {', '.join(sorted(unknown))}")
        for row in self.rows:
            if len(row) != len(self.columns):
                raise ValueError(f"a row has {len(row)} cells for {len(self.columns)} columns")


#: Columns of the rich table are this many characters apart (padding, then the box's divider).
GAP = 2


def rich_table(rows: Rows, drop: frozenset[str] = frozenset(), widths: Sequence[int] | None = None) -> Table:
    """The rows as a rich table, without the columns in `drop`, whose key columns never wrap
    (`no_wrap`) and whose others fold; `widths` fixes each shown column's width (`column_widths`).

    A header shows its underscores as spaces, so that `diff_vs_dqn` may wrap there.
    """
    # Two characters between columns and none at the edges: the most of the width for the cells.
    table = Table(
        title=rows.title, box=box.SIMPLE_HEAD, show_edge=False, padding=(0, 1, 0, 0), pad_edge=False
    )
    shown = _shown(rows, drop)
    for j, i in enumerate(shown):
        column = rows.columns[i]
        key = column in rows.keys
        table.add_column(
            _header(rows, i),
            justify="left" if column in rows.left else "right",
            no_wrap=key,
            width=None if widths is None else widths[j],
            overflow="ellipsis" if key else "fold",
        )
    for row in rows.rows:
        table.add_row(*(row[i] for i in shown))
    return table


def _shown(rows: Rows, drop: frozenset[str]) -> list[int]:
    return [i for i, column in enumerate(rows.columns) if column not in drop]


def _header(rows: Rows, i: int) -> str:
    column = rows.columns[i]
    return column if column in rows.keys else column.replace("_", " ")


def column_widths(rows: Rows, drop: frozenset[str], width: int) -> list[int] | None:
    """Widths of the shown columns' cells for a table at most `width` wide, or None if none fits.

    Every column gets at least its longest word (a key column: its widest cell, whole); the room
    left goes first to the columns that need the least of it to show their cells on one line, so
    that as few columns as possible wrap. (Rich's own shrinking would fold the widest column
    first, below its longest word, even where a narrower one could wrap instead.)
    """
    shown = _shown(rows, drop)
    widest, least = [], []
    for i in shown:
        texts = [_header(rows, i), *(row[i] for row in rows.rows)]
        lines = [line for text in texts for line in text.splitlines()] or [""]
        full = max(cell_len(line) for line in lines)
        words = [cell_len(word) for line in lines for word in line.split()] or [1]
        widest.append(full)
        least.append(full if rows.columns[i] in rows.keys else max(words))
    room = width - GAP * (len(shown) - 1)
    if sum(least) > room:
        return None
    widths, extra = list(least), room - sum(least)
    for j in sorted(range(len(shown)), key=lambda j: widest[j] - least[j]):
        give = min(extra, widest[j] - widths[j])
        widths[j] += give
        extra -= give
    return widths


def long_format(rows: Rows) -> str:
    """Each row as a block of `column  value` lines, blocks apart by a blank line, title first."""
    width = max((len(c) for c in rows.columns), default=0)
    blocks = [
        "\n".join(f"{c:<{width}}  {v}" for c, v in zip(rows.columns, row, strict=True)) for row in rows.rows
    ]
    return "\n\n".join([rows.title, *blocks])


def markdown(rows: Rows) -> str:
    """A markdown pipe table (no title), then a blank line and the notes if any: no width wraps it."""
    header = "| " + " | ".join(rows.columns) + " |"
    rule = "|" + "|".join("---" for _ in rows.columns) + "|"
    notes = ["", *rows.notes] if rows.notes else []
    return "\n".join([header, rule, *("| " + " | ".join(row) + " |" for row in rows.rows), *notes])


def to_csv(columns: Sequence[str], records: Sequence[Sequence[object]]) -> str:
    """CSV with a header line; None is an empty field."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([["" if v is None else v for v in record] for record in records])
    return out.getvalue()


def show(rows: Rows, console: Console, fmt: Format = "table") -> None:
    """Print `rows` as `fmt` says ("csv" is the caller's: its raw values are not the cells)."""
    if fmt == "csv":
        raise ValueError("csv is written from the raw values: use to_csv")
    if fmt == "markdown":
        console.print(markdown(rows), highlight=False, soft_wrap=True, markup=False)
        return
    if fmt == "table":
        for drop in (frozenset(), rows.not_in_table):
            widths = column_widths(rows, drop, console.width)
            if widths is not None:
                console.print(rich_table(rows, drop, widths))
                break
        else:
            fmt = "long"
    if fmt == "long":
        # soft_wrap: lines longer than the console are left whole, never cut or broken.
        console.print(
            long_format(rows) + ("\n" if rows.notes else ""), highlight=False, soft_wrap=True, markup=False
        )
    for note in rows.notes:  # prose: wrapped at the console's width between words
        console.print(note, highlight=False, markup=False)
