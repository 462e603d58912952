"""Known-value tests of the tables' statistics: chains built by hand, every number computed on paper here.

The prediction chains: one method at one k setting, two deployment orders that disagree (so std ≠ 0),
and a Zero-Shot chain for the runtime ratio. Token F1 of (prediction, gold): overlap o, predicted p,
reference r tokens; F1 = 2·o / (p + r).

    order 0: "a b"/"a b" (o2 p2 r2, F1 1, EM, q .9)   "a d"/"a b c" (o1 p2 r3, F1 .4, q .2)
    order 1: "x"/"y" (o0 p1 r1, F1 0, q .6)   "p q"/"p q" (o2 p2 r2, F1 1, EM, q .6)   "z"/"w" (o0 p1 r1, F1 0, q .3)
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from worldevolver.evals.grid.merge import ChainData
from worldevolver.evals.grid.table2 import table2_rows
from worldevolver.evals.grid.table2_tables import table2_tables
from worldevolver.evals.plan import metrics as pm
from worldevolver.evals.plan.trials import TrialRecord
from worldevolver.evals.runs.records import TransitionRecord
from worldevolver.evals.scoring.stats import mean_std, wilson
from worldevolver.lm.usage import Usage
from worldevolver.programs.base import Foresight
from worldevolver.text import token_f1

ORDER0 = [("a b", "a b", 0.9), ("a d", "a b c", 0.2)]
ORDER1 = [("x", "y", 0.6), ("p q", "p q", 0.6), ("z", "w", 0.3)]


def chain(method: str, order: int, rows: list[tuple[str, str, float | None]], seconds: float) -> ChainData:
    config = {"model": "m", "env": "alfworld", "method": method, "k_episodic": 5, "k_semantic": 1,
              "order_seed": order, "preset": "fast", "embedder": None}
    records = [TransitionRecord(index=i, trajectory_id=f"t{order}", step=i, action="act", next_observation=g,
                                foresight=Foresight(method=method, prediction=p, confidence=q,
                                                    usage=Usage(latency_s=seconds)),
                                exact_match=p == g, token_f1=token_f1(p, g)) for i, (p, g, q) in enumerate(rows)]
    return ChainData("predict", f"{method}-{order}", Path("."), config, identity=dict(config), transitions=records)


@pytest.fixture
def tables() -> dict[str, str]:
    chains = [chain("episodic", 0, ORDER0, 2.0), chain("episodic", 1, ORDER1, 2.0),
              chain("zero-shot", 0, [("a b", "a b", None)], 0.5)]
    return table2_tables(table2_rows(chains))


def test_the_per_example_f1_of_the_fixture_is_what_the_docstring_says():
    assert [token_f1(p, g) for p, g, _ in ORDER0 + ORDER1] == [1.0, 0.4, 0.0, 1.0, 0.0]


def test_prediction_table_em_micro_f1_and_intervals_by_hand(tables):
    row = next(line for line in tables[next(t for t in tables if t.startswith("Prediction"))].splitlines()
               if line.startswith("| episodic"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # EM per order: 1/2, 1/3 -> mean 5/12 = 41.67 %, sample std |1/2 - 1/3| / sqrt(2) = 11.79 %
    assert cells[1] == "41.67 ± 11.79"
    # pooled: 2 exact matches of 5 -> 40 %; Wilson: centre (.4 + z²/10) / (1 + z²/5), half-width
    # z·sqrt(.4·.6/5 + z²/100) / (1 + z²/5) with z = 1.959964: [11.76, 76.93] %
    assert cells[2] == "40.0 [11.8, 76.9] n=5"
    # micro F1 per order: order 0 pools o3 p4 r5 -> 6/9; order 1 o2 p4 r4 -> 4/8 -> mean 58.33, std 11.79
    assert cells[3] == "58.33 ± 11.79"
    # mean of per-example F1: (1 + .4) / 2 = .7 and (0 + 1 + 0) / 3 -> 51.67 ± 25.93
    assert cells[4] == "51.67 ± 25.93"
    assert cells[5] == "–"  # no embedder


def test_calibration_table_by_hand(tables):
    row = next(line for line in tables["Calibration (pooled over orders)"].splitlines() if line.startswith("| epis"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # ECE over 10 bins: bin 9 |.9-1|, bin 2 |.2-.4|, bin 6 (two) |.6-.5|, bin 3 |.3-0| -> (.1+.2+2·.1+.3)/5 = .16
    assert cells[1] == "0.160"
    # C-index over the 8 pairs with different F1: 5 concordant, 1 tie in q (1/2) -> 5.5 / 8 = 0.6875
    assert cells[2] == "0.688"
    # mean F1 2.4 / 5 = 48 %, mean q (.9 + .2 + .6 + .6 + .3) / 5 = 52 %, over 5 predictions with a q
    assert cells[3:6] == ["48.0", "52.0", "5"]


def test_runtime_ratio_to_zero_shot(tables):
    title = next(t for t in tables if t.startswith("Runtime"))
    row = next(line for line in tables[title].splitlines() if line.startswith("| episodic"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:3] == ["2.00", "4.00×"]  # 2.0 s against Zero-Shot's 0.5 s


def test_wilson_and_mean_std_by_hand():
    lo, hi = wilson(2, 5)
    z2 = 1.959964 ** 2
    centre, half = (0.4 + z2 / 10) / (1 + z2 / 5), 1.959964 * math.sqrt(0.048 + z2 / 100) / (1 + z2 / 5)
    assert (lo, hi) == pytest.approx((centre - half, centre + half), abs=1e-12)
    assert (round(lo, 4), round(hi, 4)) == (0.1176, 0.7693)
    assert wilson(0, 0) == (0.0, 0.0) and wilson(5, 5)[1] == 1.0
    assert mean_std([0.5, 1 / 3]) == pytest.approx((5 / 12, (1 / 6) / math.sqrt(2)))
    assert mean_std([0.7]) == (0.7, 0.0)


def trial(task: str, index: int, won: bool, progress: float) -> TrialRecord:
    return TrialRecord(task_id=task, task_type="x", trial=index, seed=42 + index, temperature=0.0, won=won,
                       progress=progress, final_score=progress, steps=3)


def test_best_of_l_and_success_at_1_by_hand():
    # task A wins on trial 1 only, B on trial 0, C never (best progress .5): best-of-2 2/3, S@1 1/3
    trials = [trial("A", 0, False, 0.2), trial("A", 1, True, 1.0), trial("B", 0, True, 1.0),
              trial("B", 1, False, 0.1), trial("C", 0, False, 0.5), trial("C", 1, False, 0.25)]
    assert pm.success_best_of_l(trials) == pytest.approx(2 / 3)
    assert pm.success_at_1(trials) == pytest.approx(1 / 3)
    assert pm.best_of_l_curve(trials, 2) == pytest.approx([1 / 3, 2 / 3])
    assert pm.progress_max(trials) == pytest.approx((1.0 + 1.0 + 0.5) / 3)


def test_report_prints_a_proportion_with_its_wilson_interval():
    """``report``'s EM and retrieval cells: 2 of 5 -> 40.00 [11.76, 76.93] (by hand: centre 0.4434, half 0.3258)."""
    from worldevolver.evals.report.render import _share

    assert _share(0.4, 5) == "40.00 [11.76, 76.93]"
    assert _share(None, 5) == "–" and _share(0.5, 0) == "50.00"
