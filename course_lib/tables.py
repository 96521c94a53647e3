"""One text table for every result the course prints: :func:`format_table`.

>>> rows = [{"method": "DIS", "epe": 1.771}, {"method": "PWC-Net", "epe": 1.97}]
>>> print(format_table(rows, [("method", "method", ""), ("epe", "EPE px", ".2f")]))
method   EPE px
DIS        1.77
PWC-Net    1.97
"""

from __future__ import annotations

from numbers import Number
from typing import Callable, Sequence

__all__ = ["format_table"]

Column = tuple[str | Callable[[dict], object], str, str]
"""``(key, heading, format)``: ``key`` names a field of a row or computes the cell from the
row; ``format`` is a format spec for ``format()`` (``".2f"``, ``",d"``, ``""``)."""

GAP = "  "


def _cell(row: dict, column: Column) -> tuple[str, bool | None]:
    """The text of one cell and whether it is a number (numbers align right); ``None`` for a
    missing value, which takes the alignment of its column."""
    key, _, spec = column
    value = key(row) if callable(key) else row[key]
    if value is None:
        return "-", None
    return format(value, spec), isinstance(value, Number) and not isinstance(value, bool)


def format_table(rows: Sequence[dict], columns: Sequence[Column], *,
                 title: str | None = None) -> str:
    """The rows as a fixed-width table: a heading line, then one line per row.

    Each column is as wide as its widest cell or heading; numbers are aligned right (their
    headings too), text left; a missing value (``None``) prints ``-``. ``title``, if given,
    is the first line.
    """
    cells = [[_cell(row, column) for column in columns] for row in rows]
    kinds = [[cell[i][1] for cell in cells if cell[i][1] is not None] for i in range(len(columns))]
    numeric = [bool(kind) and all(kind) for kind in kinds]
    widths = [max([len(heading)] + [len(cell[i][0]) for cell in cells])
              for i, (_, heading, _) in enumerate(columns)]

    def line(texts):
        return GAP.join(text.rjust(width) if right else text.ljust(width)
                        for text, width, right in zip(texts, widths, numeric)).rstrip()

    lines = [title] if title else []
    lines.append(line([heading for _, heading, _ in columns]))
    lines += [line([text for text, _ in cell]) for cell in cells]
    return "\n".join(lines)
