"""Shared helpers of the benchmarks: shipped data paths and Markdown tables."""

from __future__ import annotations

from pathlib import Path

from worldevolver.evals.predict import resolve_data


def shipped_dataset(env: str) -> Path:
    """Path of the transition set shipped inside the package for ``env``."""
    return Path(resolve_data(f"{env}-small"))


def table(header: list[str], rows: list[list[object]]) -> str:
    """A Markdown table."""
    def cell(value: object) -> str:
        return f"{value:.3f}" if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)
