"""The table every ``benchmarks/tune_*.py`` script prints, with the default row marked.

This module owns :func:`print_table` (fixed-width text, one row per setting,
``*`` in the ``default`` column of the current default) and
:func:`mark_default`, shared by the tuning scripts so their tables read alike
and the tests can find the default row.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

__all__ = ["mark_default", "print_table"]


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return str(v)


def mark_default(rows: list[dict], is_default) -> list[dict]:
    """Set ``row["default"]`` to ``"*"`` where ``is_default(row)`` holds, else ``""``.

    Parameters
    ----------
    rows : list of dict
    is_default : callable
        ``is_default(row) -> bool``.

    Returns
    -------
    list of dict
        ``rows``, updated in place.
    """
    for row in rows:
        row["default"] = "*" if is_default(row) else ""
    return rows


def print_table(title: str, rows: list[dict], columns: Sequence[str]) -> str:
    """Print (and return) ``rows`` as a fixed-width table under ``title``.

    Parameters
    ----------
    title : str
    rows : list of dict
        Each holds every name of ``columns``.
    columns : sequence of str

    Returns
    -------
    str
        The printed text.
    """
    if not rows:
        raise ValueError(f"rows must hold at least one setting to print; got none for {title!r}")
    cells = [[_cell(r[c]) for c in columns] for r in rows]
    width = [max(len(c), *(len(x[i]) for x in cells)) for i, c in enumerate(columns)]
    line = "  ".join("=" * w for w in width)
    out = [title, line, "  ".join(c.ljust(w) for c, w in zip(columns, width, strict=True)), line]
    out += ["  ".join(x.ljust(w) for x, w in zip(r, width, strict=True)) for r in cells]
    out.append(line)
    text = "\n".join(out)
    print(text, flush=True)
    return text
