"""HTML tables of the report pages, their stylesheet and how their cells read.

The pages of :mod:`graspilc.report.page` and :mod:`graspilc.report.compare` share :data:`CSS` and
build every table with :func:`html_table` (every cell escaped, numbers by
:func:`format_number`); nested settings (a campaign's configuration, a design's checks)
are listed under dotted names by :func:`flatten` (also the design checks' columns of
:mod:`graspilc.export`), their values by :func:`format_setting`.
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any

__all__ = ["CSS", "format_number", "format_setting", "flatten", "html_table", "shown_config"]

CSS = """
body { font-family: system-ui, sans-serif; max-width: 60rem; margin: 2rem auto;
       padding: 0 1rem; color: #222; line-height: 1.4; }
h1, h2, h3 { line-height: 1.2; }
table { border-collapse: collapse; margin: 0.5rem 0 1.5rem; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.2rem 0.5rem; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f2f2f2; }
figure { margin: 1rem 0 2rem; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 0.9rem; color: #444; }
.missing li { color: #8a4b00; }
.disagree li { color: #b00020; font-weight: bold; }
code { font-size: 0.85rem; }
"""
"""The stylesheet every report page embeds (no external address)."""


def format_number(value: Any, digits: int = 4) -> str:
    """A number for the tables: ``digits`` significant digits, NaN as an em dash."""
    if isinstance(value, bool | int) or not isinstance(value, float):
        return str(value)
    if isinstance(value, float) and math.isnan(value):
        return "—"
    return f"{value:.{digits}g}"


def format_setting(value: Any) -> str:
    """A configuration value exactly as stored; lists comma-separated."""
    return ", ".join(map(str, value)) if isinstance(value, list) else str(value)


def flatten(data: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted name, value) of every leaf of nested mappings, in order: ``a.b``."""
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from flatten(value, f"{name}.")
        else:
            yield name, value


def html_table(
    headers: Sequence[str],
    rows: Iterable[Sequence[Any]],
    table_id: str,
    numeric: Sequence[bool] | None = None,
) -> str:
    """An HTML table; every cell is escaped, numbers formatted by :func:`format_number`.

    Parameters
    ----------
    headers : sequence of str
        Column headers.
    rows : iterable of sequences
        Cells, one sequence a row; no row gives one cell "none".
    table_id : str
        The table's ``id``.
    numeric : sequence of bool, optional
        Which columns are right-aligned numbers; default: every cell that is not a str.
    """
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = []
    for row in rows:
        cells = []
        for i, cell in enumerate(row):
            is_num = numeric[i] if numeric else not isinstance(cell, str)
            cls = ' class="num"' if is_num else ""
            cells.append(f"<td{cls}>{html.escape(format_number(cell))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    if not body:
        body.append(f'<tr><td class="none" colspan="{len(headers)}">none</td></tr>')
    return (
        f'<table id="{table_id}"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(body)}</tbody></table>"
    )


def shown_config(config: dict[str, Any]) -> dict[str, Any]:
    """The configuration as the page shows it: a warm start by its entries' sources."""
    warm = config.get("warm_start")
    if not isinstance(warm, dict):
        return config
    sources = [f"{e.get('object')}, {e.get('finger')}: {e.get('source')}" for e in
               warm.get("entries", []) if isinstance(e, dict)]  # fmt: skip
    return config | {"warm_start": "; ".join(sources) or "none"}
