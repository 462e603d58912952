"""report, sweep, calibrate and memory subcommands on small real runs."""

from __future__ import annotations

import json
from pathlib import Path

from worldevolver.cli import main
from worldevolver.evals.cli.analysis import sweep_cells

DATA = str(Path(__file__).parent / "fixtures" / "alfworld_small.json")
COMMON = ["--data", DATA, "--env", "alfworld", "--embedder", "none", "--no-progress"]


def test_predict_report_memory_round_trip(tmp_path, capsys):
    out = tmp_path / "rc"
    assert main(["predict", "--method", "retrieval-copy", "--out", str(out), *COMMON]) == 0
    capsys.readouterr()
    assert main(["report", str(out), "--plots", str(tmp_path / "plots")]) == 0
    text = capsys.readouterr().out
    assert "| retrieval-copy / fast | alfworld |" in text and "## Calibration" in text
    assert "## Budgets hit" not in text  # retrieval-copy has no prompt
    assert (tmp_path / "plots" / "retention.png").stat().st_size > 1000
    assert (tmp_path / "plots" / "trajectory_em.png").stat().st_size > 1000

    assert main(["memory", "inspect", str(out / "episodic.json"), "--last", "2"]) == 0
    assert "episodic memory, 23 transition(s)" in capsys.readouterr().out
    assert main(["memory", "reset", str(out / "episodic.json")]) == 0
    assert json.loads((out / "episodic.json").read_text())["payload"]["transitions"] == []


def test_sweep_varies_only_the_k_a_method_uses():
    cells = sweep_cells(["episodic", "semantic"], [1, 5], [1, 4], [0, 1])
    assert ("episodic", 1, 1, 0) in cells and ("episodic", 5, 1, 1) in cells
    assert not any(m == "episodic" and kms == 4 for m, _, kms, _ in cells)
    assert not any(m == "semantic" and kme == 5 for m, kme, _, _ in cells)
    assert len(cells) == 2 * 2 + 2 * 2


def test_sweep_writes_one_table(tmp_path, capsys):
    assert main(["sweep", "--methods", "retrieval-copy", "--k-episodic-grid", "1,3", "--order-seeds", "0,1",
                 "--out", str(tmp_path), *COMMON]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["type"] == "sweep" and len(summary["rows"]) == 4
    assert "| retrieval-copy | 3 | 1 | 2 |" in summary["table"]


def test_calibrate_writes_tau_keyed_by_cell(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    lines = [{"index": i, "trajectory_id": "t", "step": i, "action": "a", "next_observation": "g",
              "foresight": {"method": "m", "prediction": "p", "confidence": q}, "exact_match": False, "token_f1": f1}
             for i, (q, f1) in enumerate([(0.99, 1.0), (0.95, 0.9), (0.9, 0.2), (0.5, 0.0)])]
    (run / "transitions.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    taus = tmp_path / "taus.json"
    assert main(["calibrate", str(run), "--env", "alfworld", "--agent", "react", "--target-f1", "0.9",
                 "--min-retained", "1", "--out", str(taus)]) == 0
    assert json.loads(taus.read_text())["alfworld|react|local/gemma-3-270m"]["tau"] == 0.95
    from worldevolver.evals.plan.config import PlanConfig, resolve_tau

    config = PlanConfig(env="alfworld", agent="react", world_model="worldevolver", tau_file=str(taus))
    assert resolve_tau(config) == 0.95  # plan --tau-file reads what calibrate wrote


def test_report_renders_planning_runs(tmp_path, capsys):
    run = tmp_path / "plan"
    run.mkdir()
    rates = {"n_tasks": 1.0, "success_rate": 0.5, "success_at_1": 0.5, "progress_rate": 0.75}
    summary = {"type": "plan", "env": "alfworld", "agent": "react", "world_model": "worldevolver", "model": "m",
               "n_tasks": 2, "n_trials": 4, "n_steps": 20, "success_rate": 0.5, "success_rate_ci95": [0.0, 1.0],
               "success_at_1": 0.5, "progress_rate": 0.75, "progress_rate_ci95": [0.5, 1.0],
               "progress_definition": "p", "best_of_l_curve": [0.5, 0.5], "by_task_type": {"pick": rates},
               "by_difficulty": {"": rates}, "grounding": 0.9, "exposure_rate": 0.5, "action_change_rate": 0.1,
               "agent_failures": 0, "tau": None, "log_tau": None, "config": {},
               "factorization_failures": 1, "budget_hits": {"agent_history": 3, "wm_completion": 2},
               "overhead": {"agent_steps": 20.0, "paper_wm_invocations_per_step": 2.1,
                            "wm_invocations_per_step": 1.1, "wm_llm_calls_per_step": 1.1,
                            "agent_llm_calls_per_step": 2.0, "llm_calls_per_step": 3.1, "retrieval_ms_per_call": 0.0,
                            "peak_wm_prompt_tokens": 100.0, "latency_s_per_step": 0.5}}
    (run / "summary.json").write_text(json.dumps(summary))
    from worldevolver.evals.plan.metrics import PlanSummary

    assert PlanSummary.model_validate(summary).model_dump() == summary
    assert main(["report", str(run)]) == 0
    text = capsys.readouterr().out
    # intervals: the summary's bootstrap ones; Wilson by hand: 18/20 -> [69.90, 97.21], 1/10 -> [1.79, 40.42]
    assert ("| react | worldevolver | alfworld | 2 | 20 | 50.00 [0.00, 100.00] | 50.00 | 75.00 [50.00, 100.00] "
            "| 90.00 [69.90, 97.21] | 10.00 [1.79, 40.42] (10) | 2.10 | 1.10 | 3.10 | – | – |") in text
    assert "## Budgets hit" in text
    assert "| react / worldevolver | alfworld | agent_history 3, wm_completion 2 | 0 | 1 |" in text
    assert (run / "best_of_l.png").stat().st_size > 1000


def test_report_rejects_an_invalid_summary_in_one_line(tmp_path, capsys):
    run = tmp_path / "bad"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps({"type": "plan", "env": "alfworld"}))
    assert main(["report", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {run / 'summary.json'} is not a valid run summary (") and err.count("\n") == 1
    (run / "summary.json").write_text(json.dumps({"type": "nonsense"}))
    assert main(["report", str(run)]) == 2
    assert "is not a valid run summary" in capsys.readouterr().err
    (run / "summary.json").write_text("{not json")
    assert main(["report", str(run)]) == 2
    assert "is not JSON" in capsys.readouterr().err


def test_report_renders_a_sweep(tmp_path, capsys):
    assert main(["sweep", "--methods", "retrieval-copy", "--k-episodic-grid", "1,3", "--out", str(tmp_path),
                 *COMMON]) == 0
    capsys.readouterr()
    assert main(["report", str(tmp_path)]) == 0
    assert "## Sweep" in capsys.readouterr().out and (tmp_path / "k_sweep.png").stat().st_size > 1000
