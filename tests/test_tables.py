"""Tables that neither a narrow terminal nor a pipe cuts: key cells stay whole, the rest wraps."""

from __future__ import annotations

import io
import re

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from rich.console import Console

from prefmorl_cli.cli.tables import Rows, long_format, markdown, show, to_csv

WORD = st.text(alphabet="abcdefghij0123456789.=-_", min_size=1, max_size=12)
CELL = st.lists(WORD, min_size=1, max_size=3).map(" ".join)


def _printed(rows: Rows, width: int, fmt: str = "table") -> str:
    out = io.StringIO()
    show(rows, Console(file=out, width=width, force_terminal=False), fmt)  # type: ignore[arg-type]
    return out.getvalue()


@settings(max_examples=80, deadline=None)
@given(
    width=st.integers(20, 100),
    keys=st.lists(
        st.text(alphabet="abcdefghij-0123456789", min_size=8, max_size=60).map("KEY-".__add__),
        min_size=1,
        max_size=4,
        unique=True,
    ),
    others=st.lists(st.lists(CELL, min_size=3, max_size=3), min_size=1, max_size=4),
)
@example(width=30, keys=["KEY-" + "0123456789" * 3], others=[["a b", "c", "d"]])
def test_key_cells_are_printed_whole_at_any_width_and_a_table_never_overflows(width, keys, others):
    columns = ["id", "a", "b", "c"]
    body = [[key, *rest] for key, rest in zip(keys, others * len(keys), strict=False)]
    rows = Rows("title", columns, body, keys=frozenset({"id"}), left=frozenset({"id"}))
    printed = _printed(rows, width)
    lines = printed.splitlines()
    for row in body:
        whole = re.compile(re.escape(row[0]) + r"(\s|$)")  # not cut, not the start of a longer key
        assert any(whole.search(line) for line in lines), (row[0], printed)
    if "─" in printed:  # the rich table's header rule: not the long format
        assert max(len(line) for line in lines) <= width


def test_a_table_that_fits_is_a_table_and_one_that_does_not_is_one_block_per_row():
    rows = Rows(
        "runs",
        ["run", "status", "deliveries"],
        [["pmorl-obj3-g0.9-s0-d6920150", "finished", "5.31"]],
        keys=frozenset({"run", "status"}),
    )
    wide = _printed(rows, 80).splitlines()
    assert any(line.split() == ["run", "status", "deliveries"] for line in wide)
    narrow = _printed(rows, 30)
    assert narrow.splitlines()[2:] == ["run         pmorl-obj3-g0.9-s0-d6920150", "status      finished",
                                       "deliveries  5.31"]  # fmt: skip
    assert _printed(rows, 200, "long") == long_format(rows) + "\n"


def test_markdown_and_csv_are_whole_lines_whatever_the_width():
    rows = Rows("t", ["a", "b"], [["x y", "1"]], not_in_table=frozenset({"b"}))
    assert _printed(rows, 10, "markdown") == "| a | b |\n|---|---|\n| x y | 1 |\n"
    assert markdown(rows).splitlines()[2] == "| x y | 1 |"  # markdown keeps what the table leaves out
    assert to_csv(["a", "b"], [["x, y", None]]) == 'a,b\n"x, y",\n'
    with pytest.raises(ValueError, match="raw values"):
        _printed(rows, 80, "csv")


def test_rows_refuse_key_columns_that_are_not_columns_and_ragged_rows():
    with pytest.raises(ValueError, match="not columns"):
        Rows("t", ["a"], [["1"]], keys=frozenset({"b"}))
    with pytest.raises(ValueError, match="1 cells for 2 columns"):
        Rows("t", ["a", "b"], [["1"]])


def test_a_table_drops_what_the_key_columns_say_before_it_gives_up_the_table_form():
    rows = Rows(
        "runs",
        ["run", "seed", "deliveries"],
        [["pmorl-obj3-g0.9-s0-d6920150", "0", "5.31"]],
        keys=frozenset({"run"}),
        not_in_table=frozenset({"seed"}),
    )
    assert _printed(rows, 60).splitlines()[1].split() == ["run", "seed", "deliveries"]
    assert _printed(rows, 42).splitlines()[1].split() == ["run", "deliveries"]
    assert "seed        0" in _printed(rows, 30).splitlines()  # the long format keeps every column
