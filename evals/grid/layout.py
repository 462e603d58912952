"""Markdown tables in the paper's layout: methods as rows, one column block per environment."""

from __future__ import annotations

import statistics
from collections.abc import Sequence


def mean_std(values: Sequence[float | None], scale: float = 100.0, digits: int = 2) -> str:
    """``mean ± std`` of the non-missing values (sample std; 0 for one value), scaled; ``–`` when none."""
    vals = [v for v in values if v is not None]
    if not vals:
        return "–"
    sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
    return f"{scale * statistics.mean(vals):.{digits}f} ± {scale * sd:.{digits}f}"


def num(value: float | None, digits: int = 2, scale: float = 1.0) -> str:
    """A number, or ``–`` when missing."""
    return "–" if value is None else f"{scale * value:.{digits}f}"


def markdown(header: Sequence[str], rows: Sequence[Sequence[str]], groups: Sequence[tuple[str, int]] = ()) -> str:
    """A markdown table; ``groups`` (label, width) adds a first row naming each column block (environments)."""
    lines = []
    if groups:
        spans = [""] * (len(header) - sum(w for _, w in groups))
        for label, width in groups:
            spans += [label] + [""] * (width - 1)
        lines.append("| " + " | ".join(spans) + " |")
        lines.append("|" + "---|" * len(header))
        lines.append("| " + " | ".join(header) + " |")
    else:
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * len(header))
    lines.extend("| " + " | ".join(row) + " |" for row in rows)
    return "\n".join(lines)


def render(tables: dict[str, str]) -> str:
    """All tables of a grid, each under its title (``tables.md``)."""
    return "\n\n".join(f"## {title}\n\n{body}" for title, body in tables.items()) + "\n"
