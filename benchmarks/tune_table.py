"""The table every ``benchmarks/tune_*.py`` script prints, with the default row marked.

This module owns :func:`print_table` (fixed-width text, one row per setting,
``*`` in the ``default`` column of the current default),
:func:`mark_default`, and the two ways the scripts build their rows: the
defaults read from a constructor's signature (:func:`signature_defaults`) and
the one-at-a-time grid around them (:func:`one_at_a_time`); shared so the
tables read alike and the tests can find the default row.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

__all__ = ["mark_default", "one_at_a_time", "print_table", "signature_defaults"]


def signature_defaults(cls: Callable, names: Iterable[str]) -> dict:
    """Return the current defaults of ``cls``'s constructor parameters ``names``."""
    p = inspect.signature(cls.__init__).parameters
    return {k: p[k].default for k in names}


def one_at_a_time(alternatives: Mapping[str, Sequence], quick: bool = False) -> list[dict]:
    """Return the rows: no change, then each option's alternatives alone (quick: the first two)."""
    rows = [{}] + [{k: v} for k, alts in alternatives.items() for v in alts]
    return rows[:2] if quick else rows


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
