"""Small HTML building blocks of the report: tables, sections, numbers with units and σ.

Plain string templates (no template engine dependency). Cells and values are inserted as
given: callers escape every piece of text that comes from the data with :func:`esc`.
"""

from __future__ import annotations

import html
from typing import Any

import numpy as np

from camlidar.report.model import REPORT_UNITS, fmt_sigma, fmt_value

esc = html.escape


def table(header: list[str], rows: list[list[str] | str], cls: str = "", row_classes: list[str] | None = None) -> str:
    """Cells are inserted as given (callers escape text); numbers are right-aligned via CSS.
    A row given as one string spans the whole table (a group heading)."""
    th = "".join(f"<th>{h}</th>" for h in header)
    body = []
    for i, r in enumerate(rows):
        rc = f' class="{row_classes[i]}"' if row_classes and row_classes[i] else ""
        if isinstance(r, str):
            body.append(f'<tr{rc}><td colspan="{len(header)}">{r}</td></tr>')
        else:
            body.append(f"<tr{rc}>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>")
    return f'<table class="{cls}"><thead><tr>{th}</tr></thead><tbody>{"".join(body)}</tbody></table>'


def num(x: Any, fmt: str = "{:.3g}") -> str:
    """A number formatted, "—" for None or NaN, "∞" for +inf; other values as escaped text."""
    if x is None:
        return "—"
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return esc(str(x))
    if not np.isfinite(xf):
        return "∞" if xf > 0 else "—"
    return fmt.format(xf)


def unit(name: str) -> str:
    u = REPORT_UNITS.get(name, "")
    return f' <span class="unit">{u}</span>' if u else ""


def sigma_text(name: str, sigma: float | None) -> str:
    if sigma is None:
        return ""
    # The joint solve reports σ = 0 for parameters it held fixed.
    return "(fixed)" if sigma == 0.0 else f"± {fmt_sigma(name, sigma)}"


def value_pm(name: str, value: float, sigma: float | None) -> str:
    """A parameter's value with its ± 1σ (or "(fixed)") in muted type."""
    s = fmt_value(name, value)
    if sigma == 0.0:
        # The joint solve reports σ = 0 for parameters it held fixed.
        s += ' <span class="pm">(fixed)</span>'
    elif sigma is not None:
        s += f' <span class="pm">± {fmt_sigma(name, sigma)}</span>'
    return s


def section(anchor: str, title: str, body: str, note: str = "") -> str:
    note_html = f'<p class="note">{note}</p>' if note else ""
    return f'<section id="{anchor}"><h2>{esc(title)}</h2>{note_html}{body}</section>'


def duration(s: float) -> str:
    if s < 60:
        return f"{s:.1f} s"
    if s < 3600:
        return f"{int(s // 60)} min {s % 60:.0f} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60)} min"
