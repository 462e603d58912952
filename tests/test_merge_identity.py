"""``merge`` and the table rows key on a chain's whole identity: shards run with other options are refused.

Before, table2 rows were grouped by (model, env, method, k_ME, k_MS) and table3 rows by (model, env, agent,
setting, reset), so two shards that differed in the preset or the temperature were pooled into one row as
extra orders or extra tasks. Chains use retrieval-copy and the scripted expert (no model call).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from worldevolver.cli import main
from worldevolver.evals.grid.merge import load_chains
from worldevolver.evals.grid.output import GridFile

PREDICT = ["table2", "--env", "alfworld", "--methods", "retrieval-copy", "--limit", "4", "--embedder", "none",
           "--progress", "none"]
PLAN = ["table3", "--env", "alfworld", "--agent", "expert", "--expert-p", "0.2", "--world-models", "none",
        "--tasks", "1", "--trials", "1", "--max-steps", "3", "--progress", "none"]


def shards(tmp_path: Path, base: list[str], first: list[str], second: list[str]) -> tuple[Path, Path]:
    a, b = tmp_path / "a", tmp_path / "b"
    assert main([*base, *first, "--out", str(a)]) == 0
    assert main([*base, *second, "--out", str(b)]) == 0
    return a, b


@pytest.mark.parametrize(("first", "second", "field"), [
    (["--orders", "0", "--preset", "fast"], ["--orders", "1", "--preset", "paper"], "preset"),
    (["--orders", "0"], ["--orders", "1", "--temperature", "0.3"], "temperature"),
    # an environment's own fast default against an explicit other value, in the same environment
    (["--orders", "0"], ["--orders", "1", "--rules-order", "ranked"], "rules_order"),
])
def test_merge_refuses_prediction_shards_run_with_other_options(tmp_path, capsys, first, second, field):
    a, b = shards(tmp_path, PREDICT, first, second)
    assert main(["merge", str(a), str(b), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert "runs with other options" in err and f"{field}:" in err
    assert not (tmp_path / "m" / "grid.json").exists()


def test_merge_refuses_planning_shards_run_with_other_options(tmp_path, capsys):
    a, b = shards(tmp_path, PLAN, [], ["--temperature", "0.3"])
    assert main(["merge", str(a), str(b), "--out", str(tmp_path / "m")]) == 2
    assert "temperature: 0.0 -> 0.3" in capsys.readouterr().err


def test_shards_differing_only_in_their_axes_still_merge_into_one_row(tmp_path):
    a, b = shards(tmp_path, PREDICT, ["--orders", "0"], ["--orders", "1"])
    assert main(["merge", str(a), str(b), "--out", str(tmp_path / "m")]) == 0
    grid = GridFile.model_validate_json((tmp_path / "m" / "grid.json").read_text())
    assert len(grid.table2) == 1 and grid.table2[0].orders == [0, 1]


def test_an_edited_chain_is_refused_by_merge(tmp_path, capsys):
    a, _ = shards(tmp_path, PREDICT, ["--orders", "0"], ["--orders", "1"])
    records = next((a / "chains").glob("*/transitions.jsonl"))
    lines = records.read_text().splitlines()
    edited = json.loads(lines[0]) | {"exact_match": not json.loads(lines[0])["exact_match"]}
    records.write_text("\n".join([json.dumps(edited), *lines[1:]]) + "\n")
    with pytest.raises(ValueError, match="does not match its checkpoint"):
        load_chains([a])
    assert main(["merge", str(a), "--out", str(tmp_path / "m")]) == 2
    assert str(records) in capsys.readouterr().err
