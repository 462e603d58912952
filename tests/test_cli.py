"""The console script: help on every subcommand, doctor, and ask replayed byte for byte offline."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from worldevolver.cli import build_parser, main
from worldevolver.lm.replay import ReplayStore

FIXTURES = Path(__file__).parent / "fixtures" / "replay"


def subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_every_subcommand_has_help(capsys):
    names = subcommands()
    assert {"doctor", "ask"} <= set(names)
    for name in names:
        with pytest.raises(SystemExit) as exit_info:
            main([name, "--help"])
        assert exit_info.value.code == 0
        assert "usage: worldevolver" in capsys.readouterr().out


def test_ask_replays_recorded_fixture_byte_for_byte(tmp_path, capsys, monkeypatch):
    def refuse(*args, **kwargs):
        raise OSError("network disabled in this test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    store = tmp_path / "store"
    recorded = ReplayStore(store, "record")  # rebuilt from the readable fixture (scripts/record_fixtures.py)
    assert recorded.import_records(json.loads((FIXTURES / "calls.json").read_text())) >= 1
    recorded.close()
    expected = json.loads((FIXTURES / "expected.json").read_text())["ask"]
    for case in expected:
        assert main([*case["args"], "--cache-mode", "replay", "--cache-dir", str(store)]) == 0
        assert capsys.readouterr().out == case["stdout"]


def test_console_script_doctor_passes_on_an_installed_machine():
    """scripts/install.sh installs everything doctor checks: on such a machine (CI) it must exit 0."""
    out = subprocess.run([sys.executable, "-m", "worldevolver.cli", "doctor"], capture_output=True, text=True,
                         timeout=300)
    assert "java" in out.stdout and "local model" in out.stdout
    assert out.returncode == 0, out.stdout
    assert "FAIL" not in out.stdout


def test_doctor_exit_code_follows_the_required_checks(monkeypatch, capsys):
    from worldevolver import doctor

    ok, bad = doctor.Check("a", True, "fine"), doctor.Check("b", False, "broken")
    optional = doctor.Check("c", False, "missing", required=False)
    monkeypatch.setattr(doctor, "CHECKS", (lambda: ok, lambda: optional))
    assert doctor.run_doctor() == 0 and "[warn] c" in capsys.readouterr().out
    monkeypatch.setattr(doctor, "CHECKS", (lambda: ok, lambda: bad, lambda: optional))
    assert doctor.run_doctor() == 1
    out = capsys.readouterr().out
    assert "[FAIL] b" in out and "1 required check(s) failed" in out


def test_bad_input_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "error: no summary.json in" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["predict", "--data", str(bad), "--env", "alfworld", "--method", "retrieval-copy",
                 "--out", str(tmp_path / "run"), "--embedder", "none", "--no-progress"]) == 2
    assert "error:" in capsys.readouterr().err
    assert main(["predict", "--data", "alfworld-small", "--env", "alfworld", "--method", "no-such-method",
                 "--out", str(tmp_path / "run2"), "--embedder", "none", "--no-progress"]) == 2
    assert "unknown world model 'no-such-method'; registered:" in capsys.readouterr().err


def test_list_methods_and_agents_need_no_other_option(capsys):
    from worldevolver.programs.agents import list_agents
    from worldevolver.programs.methods import list_world_models

    assert main(["predict", "--list-methods"]) == 0
    assert capsys.readouterr().out.splitlines() == list_world_models()
    assert "worldevolver" in list_world_models()
    assert main(["plan", "--list-agents"]) == 0
    assert capsys.readouterr().out.splitlines() == list_agents()


def test_missing_data_or_env_is_a_one_line_error(capsys):
    assert main(["predict", "--method", "retrieval-copy"]) == 2
    err = capsys.readouterr().err
    assert err == "error: missing required options: --data, --env\n"
    assert main(["plan", "--agent", "expert"]) == 2
    assert capsys.readouterr().err == "error: missing required option: --env\n"


def test_predict_and_plan_options_keep_their_defaults():
    parser = build_parser()
    predict = parser.parse_args(["predict", "--data", "d", "--env", "alfworld"])
    assert (predict.method, predict.preset, predict.layout, predict.k_episodic, predict.k_semantic, predict.tau,
            predict.history_turns, predict.order_seed, predict.reset, predict.limit, predict.max_tokens,
            predict.embedder, predict.progress, predict.temperature, predict.top_p, predict.seed,
            predict.cache_mode) == ("worldevolver", "auto", None, None, 1, None, 0, None, "none", None, None, "minilm",
                                    "auto", 0.0, 0.5, 42, "live")  # max_tokens, k_episodic None: the preset's
    # k_ME, the rules order, card words and memo agreement: the preset's, under fast the environment's (on purpose)
    assert (predict.rules_order, predict.card_state_words, predict.memo_min_agree) == (None, None, None)
    plan = parser.parse_args(["plan", "--env", "alfworld", "--no-progress"])
    assert (plan.agent, plan.world_model, plan.trials, plan.max_steps, plan.foresight, plan.agent_max_tokens,
            plan.retry_temperature, plan.simplifications, plan.progress) == (
        "react", "none", 5, 30, "gated", None, 0.7, "agentboard", "none")
    from worldevolver.evals.plan.config import PlanConfig
    from worldevolver.evals.predict.config import PredictConfig
    from worldevolver.options import model_from_args

    assert model_from_args(PredictConfig, predict).max_tokens == 160  # auto -> fast on the embedded model
    assert model_from_args(PredictConfig, predict).k_episodic == 1  # ALFWorld's own fast k_ME
    assert model_from_args(PlanConfig, plan).agent_max_tokens == 128
    with pytest.raises(SystemExit):
        parser.parse_args(["predict", "--data", "d", "--env", "alfworld", "--layout", "nope"])


def test_subcommand_modules_never_import_the_cli():
    import ast

    for path in sorted((Path(__file__).parents[1] / "evals").glob("cli_*.py")):
        tree = ast.parse(path.read_text())
        names = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
        names |= {a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names}
        assert "worldevolver.cli" not in names, path
        assert "__main__" not in path.read_text(), path


@pytest.mark.parametrize(("argv", "hint"), [
    (["predcit"], "did you mean predict?"),
    (["predict", "--data", "d", "--env", "alfworld", "--limt", "3"], "did you mean --limit?"),
    (["plan", "--env", "alfwrld"], "did you mean alfworld?"),
])
def test_a_typo_gets_a_suggestion(argv, hint, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2 and hint in capsys.readouterr().err
