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
from rich.measure import Measurement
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


def rich_table(rows: Rows, drop: frozenset[str] = frozenset()) -> Table:
    """The rows as a rich table whose key columns never wrap (`no_wrap`) and whose others fold;
    without the columns in `drop`.

    A key column's minimum width is its widest cell, so that `fits` counts it whole (rich measures
    a cell's minimum as its longest word, wrapped or not). A header shows its underscores as
    spaces, so that `diff_vs_dqn` may wrap there.
    """
    # Two spaces between columns and none at the edges: the most of the width for the cells.
    table = Table(
        title=rows.title, box=box.SIMPLE_HEAD, show_edge=False, padding=(0, 1, 0, 0), pad_edge=False
    )
    shown = [i for i, column in enumerate(rows.columns) if column not in drop]
    for i in shown:
        column = rows.columns[i]
        key = column in rows.keys
        widest = max(cell_len(text) for text in [column, *(row[i] for row in rows.rows)])
        table.add_column(
            column if key else column.replace("_", " "),
            justify="left" if column in rows.left else "right",
            no_wrap=key,
            min_width=widest if key else None,
            overflow="ellipsis" if key else "fold",
        )
    for row in rows.rows:
        table.add_row(*(row[i] for i in shown))
    return table


def fits(table: Table, console: Console) -> bool:
    """Whether `table` fits the console's width with every column at least its widest word (a key
    column: its widest cell), so that rich need not cut or squeeze anything."""
    unbounded = console.options.update_width(10**6)  # a measurement is clamped to the width it is given
    return Measurement.get(console, unbounded, table).minimum <= console.width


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
            table = rich_table(rows, drop)
            if fits(table, console):
                console.print(table)
                break
        else:
            fmt = "long"
    if fmt == "long":
        # soft_wrap: lines longer than the console are left whole, never cut or broken.
        console.print(long_format(rows), highlight=False, soft_wrap=True, markup=False)
    for note in rows.notes:  # prose: wrapped at the console's width between words
        console.print(note, highlight=False, markup=False)
