"""The paper's figures from records and sweeps: the reliability diagram and the k-sweep ΔEM figure."""

from __future__ import annotations

import pytest

from worldevolver.evals.report.figures import delta_em, k_sweep_delta, reliability_bins, reliability_diagram
from worldevolver.evals.runs.records import TransitionRecord
from worldevolver.evals.scoring.summary import SweepRow
from worldevolver.programs.base import Foresight

PNG = b"\x89PNG\r\n\x1a\n"


def record(q: float | None, f1: float, em: bool = False) -> TransitionRecord:
    return TransitionRecord(index=0, trajectory_id="t", step=0, action="a", next_observation="g",
                            foresight=Foresight(method="m", prediction="p", confidence=q), exact_match=em, token_f1=f1)


def test_reliability_bins_average_each_confidence_bin():
    rows = reliability_bins([record(0.91, 1.0, True), record(0.99, 0.5), record(0.15, 0.2), record(None, 0.0),
                             record(1.0, 0.0)])
    assert [(r["low"], r["n"]) for r in rows] == [(0.1, 1), (0.9, 3)]  # q = 1.0 falls in the top bin
    top = rows[1]
    assert top["confidence"] == pytest.approx((0.91 + 0.99 + 1.0) / 3)
    assert top["token_f1"] == pytest.approx(0.5) and top["exact_match"] == pytest.approx(1 / 3)


def test_reliability_diagram_draws_runs_with_confidences_only(tmp_path):
    assert reliability_diagram([("no q", [record(None, 0.5)])], tmp_path / "r.png") is None
    path = reliability_diagram([("a", [record(0.8, 0.7), record(0.3, 0.1)]), ("no q", [record(None, 0.5)]),
                                ("b", [record(0.95, 0.9)])], tmp_path / "r.png")
    assert path.read_bytes().startswith(PNG)


def rows(method: str, em: dict[tuple[int, int], list[float]]) -> list[SweepRow]:
    return [SweepRow(method=method, k_episodic=kme, k_semantic=kms, order_seed=seed, n=10, exact_match=value,
                     token_f1_mean=value, seconds_per_transition=None)
            for (kme, kms), values in em.items() for seed, value in enumerate(values)]


def test_delta_em_is_relative_to_the_papers_reference_k():
    sweep = rows("worldevolver", {(1, 1): [0.2, 0.4], (5, 1): [0.5, 0.5], (5, 4): [0.6], (1, 4): [0.9]})
    assert delta_em(sweep, "k_episodic") == {"worldevolver": [(1, pytest.approx(-0.2)), (5, 0.0)]}  # at k_MS = 1
    assert delta_em(sweep, "k_semantic") == {"worldevolver": [(1, 0.0), (4, pytest.approx(0.1))]}  # at k_ME = 5
    # no k_ME = 5 in the grid: relative to the smallest k, the other k at its smallest too
    episodic = rows("episodic", {(1, 1): [0.1], (3, 1): [0.4]})
    assert delta_em(episodic, "k_episodic") == {"episodic": [(1, 0.0), (3, pytest.approx(0.3))]}
    assert delta_em(episodic, "k_semantic") == {}


def test_k_sweep_delta_writes_a_png_only_when_a_k_varies(tmp_path):
    assert k_sweep_delta(rows("semantic", {(5, 1): [0.3]}), tmp_path / "d.png") is None
    path = k_sweep_delta(rows("episodic", {(1, 1): [0.1], (5, 1): [0.4]}), tmp_path / "d.png")
    assert path.read_bytes().startswith(PNG)
