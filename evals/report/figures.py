"""The paper's figures that need more than a summary: the reliability diagram and the k-sweep ΔEM figure.

(The retention curves, trajectory EM in deployment order and the best-of-L curve are drawn from
summaries in :mod:`worldevolver.evals.report.render`; the oracle-study bars in
:mod:`worldevolver.evals.oracle_study.metrics`.) Every function writes one PNG with matplotlib's
Agg backend and returns its path, or None when there is nothing to draw.

* :func:`reliability_diagram`: per run (one panel each), the mean token F1 and EM of the
  predictions in each of ten equal-width confidence bins against the bin's mean q, with the
  diagonal and the run's ECE-F1 (the binning of :func:`~worldevolver.evals.scoring.metrics.ece_f1`).
* :func:`k_sweep_delta`: ΔEM of each method against its reference cell, k_MS relative to 1 and
  k_ME relative to 5 as in the paper's Figure 4 (the mean over deployment orders; a grid without
  the reference value is drawn relative to its smallest k).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from worldevolver.evals.runs.records import TransitionRecord
from worldevolver.evals.scoring.metrics import ece_f1
from worldevolver.evals.scoring.summary import SweepRow

REFERENCE_K = {"k_episodic": 5, "k_semantic": 1}
BINS = 10


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: str | Path) -> Path:
    """Lay out ``fig``, write it to ``path`` (folders made) and close it."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def reliability_bins(records: Sequence[TransitionRecord], bins: int = BINS) -> list[dict[str, float]]:
    """Per non-empty confidence bin: its range, count, mean q, mean token F1 and EM (steps without q left out)."""
    groups: dict[int, list[TransitionRecord]] = {}
    for r in records:
        if r.foresight.confidence is not None:
            groups.setdefault(min(bins - 1, int(r.foresight.confidence * bins)), []).append(r)
    rows = []
    for b in sorted(groups):
        rs = groups[b]
        rows.append({"low": b / bins, "high": (b + 1) / bins, "n": len(rs),
                     "confidence": sum(r.foresight.confidence or 0.0 for r in rs) / len(rs),
                     "token_f1": sum(r.token_f1 for r in rs) / len(rs),
                     "exact_match": sum(r.exact_match for r in rs) / len(rs)})
    return rows


def reliability_diagram(runs: Sequence[tuple[str, Sequence[TransitionRecord]]], path: str | Path,
                        bins: int = BINS) -> Path | None:
    """One reliability panel per ``(label, records)`` run with confidences; None when no run has any."""
    runs = [(label, records) for label, records in runs if any(r.foresight.confidence is not None for r in records)]
    if not runs:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(runs), figsize=(max(5.0, 3.4 * len(runs) + 0.6), 3.6), squeeze=False)
    for ax, (label, records) in zip(axes[0], runs, strict=True):
        rows = reliability_bins(records, bins)
        centers = [(r["low"] + r["high"]) / 2 for r in rows]
        ax.bar(centers, [r["token_f1"] for r in rows], width=0.9 / bins, color="#4c72b0", alpha=0.8,
               label="token F1")
        ax.plot(centers, [r["exact_match"] for r in rows], "o", color="#dd8452", label="EM")
        ax.plot([0, 1], [0, 1], "--", color="grey", linewidth=1)
        ece = ece_f1([r.foresight.confidence for r in records], [r.token_f1 for r in records], bins)
        ax.set_title(f"{label}\nECE-F1 {ece:.3f}" if ece is not None else label, fontsize=8)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_xlabel("confidence q")
    axes[0][0].set_ylabel("accuracy in bin")
    axes[0][-1].legend(fontsize=7, loc="upper left")
    fig.suptitle("Reliability diagram (equal-width confidence bins)", fontsize=10)
    return _save(plt, fig, path)


def delta_em(rows: Sequence[SweepRow], key: str) -> dict[str, list[tuple[int, float]]]:
    """Per method, ``(k, ΔEM)`` along ``key`` (``k_episodic`` or ``k_semantic``), the other k at its reference.

    The mean EM over deployment orders of each cell minus that of the reference k (5 for k_ME, 1 for
    k_MS; the smallest k of the grid when the reference was not run). Methods with one k only are left out.
    """
    other = "k_semantic" if key == "k_episodic" else "k_episodic"
    out: dict[str, list[tuple[int, float]]] = {}
    for method in sorted({r.method for r in rows}):
        mine = [r for r in rows if r.method == method]
        others = sorted({getattr(r, other) for r in mine})
        fixed = REFERENCE_K[other] if REFERENCE_K[other] in others else others[0]
        cells: dict[int, list[float]] = {}
        for r in mine:
            if getattr(r, other) == fixed:
                cells.setdefault(getattr(r, key), []).append(r.exact_match)
        if len(cells) < 2:
            continue
        ref = REFERENCE_K[key] if REFERENCE_K[key] in cells else min(cells)
        base = sum(cells[ref]) / len(cells[ref])
        out[method] = [(k, sum(v) / len(v) - base) for k, v in sorted(cells.items())]
    return out


def k_sweep_delta(rows: Sequence[SweepRow], path: str | Path) -> Path | None:
    """The ΔEM figure of a sweep: one panel per k that varies; None when neither varies."""
    panels = [(key, delta_em(rows, key)) for key in ("k_episodic", "k_semantic")]
    panels = [(key, lines) for key, lines in panels if lines]
    if not panels:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.5), squeeze=False)
    for ax, (key, lines) in zip(axes[0], panels, strict=True):
        for method, points in lines.items():
            ax.plot([k for k, _ in points], [100 * d for _, d in points], marker="o", label=method)
        ax.axhline(0, color="grey", linewidth=1)
        name = "k_ME" if key == "k_episodic" else "k_MS"
        ax.set_xlabel(f"{name} (relative to {REFERENCE_K[key]})")
        ax.set_ylabel("ΔEM (points)")
        ax.legend(fontsize=7)
    fig.suptitle("Memory hyperparameters: ΔEM")
    return _save(plt, fig, path)
