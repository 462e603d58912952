"""The environment interface: registry and specs, action validation, ALFWorld command mapping."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from worldevolver.evals.envs.alfworld.commands import (
    goal_from_observation,
    task_type_from_path,
    to_engine_command,
)
from worldevolver.evals.envs.base import MAX_ACTION_CHARS, EnvStep, validate_action
from worldevolver.evals.envs.errors import InvalidActionError, UnknownEnvError
from worldevolver.evals.envs.registry import ENVIRONMENTS, get_env, get_spec, list_envs, resolve_shipped_set
from worldevolver.evals.envs.scienceworld.env import (
    AGENTBOARD_SIMPLIFICATIONS,
    parse_task_id,
    simplifications_for,
)
from worldevolver.evals.envs.spec import EnvOptions, EnvSpec


def test_registry_lists_both_envs():
    assert {"alfworld", "scienceworld"} <= set(list_envs())
    assert all(isinstance(spec, EnvSpec) and spec.key == name for name, spec in ENVIRONMENTS.items())


def test_unknown_env_lists_registered_names():
    with pytest.raises(UnknownEnvError, match="registered: .*alfworld.*scienceworld"):
        get_env("nethack")
    with pytest.raises(UnknownEnvError, match="registered: .*alfworld"):
        get_spec("nethack")


def test_specs_say_what_the_runners_used_to_hard_code():
    alf, sw = get_spec("alfworld"), get_spec("scienceworld")
    assert (alf.display_name, sw.display_name) == ("ALFWorld", "ScienceWorld")
    assert (alf.look_action, sw.look_action) == ("look", "look around")
    assert (alf.default_split, sw.default_split) == ("valid_seen", "dev")
    assert alf.default_split in alf.splits and sw.default_split in sw.splits
    assert (alf.strict_admissible, sw.strict_admissible) == (True, False)
    assert (alf.taskset, sw.taskset) == ("alfworld_valid_unseen", "scienceworld_test90")
    assert alf.builder_kwargs == {} and sw.builder_kwargs == {"step_limit": 2000}
    assert alf.rejections == sw.rejections and alf.is_rejection("Nothing happens.")
    assert sw.is_rejection("No known action matches that input.") and not sw.is_rejection("You open the door.")
    assert set(alf.agent_prompts) == set(sw.agent_prompts) == {"react", "reflact"}
    assert "virtual household simulator" in alf.agent_prompts["react"]
    assert "virtual science school" in sw.agent_prompts["reflact"]
    assert all(spec.load_demos() for spec in (alf, sw))
    assert type(alf.factorizer()).__name__ == "ALFWorldParser"
    assert type(sw.factorizer()).__name__ == "ScienceWorldParser"


def test_planning_kwargs():
    alf, sw = get_spec("alfworld"), get_spec("scienceworld")
    assert alf.planning_kwargs(EnvOptions(), False) == {"expert": "walkthrough"}
    assert alf.planning_kwargs(EnvOptions(), True) == {"expert": "planner"}
    assert alf.planning_kwargs(EnvOptions(alfworld_expert="walkthrough"), True) == {"expert": "walkthrough"}
    assert sw.planning_kwargs(EnvOptions(), True) == {"simplifications": "agentboard"}
    assert sw.planning_kwargs(EnvOptions(simplifications=""), False) == {"simplifications": ""}


def test_shipped_sets_resolve_to_packaged_files():
    for alias in ("alfworld-small", "scienceworld-small"):
        path = resolve_shipped_set(alias)
        assert path is not None and Path(path).is_file()
    assert resolve_shipped_set("data/mine.json") is None


def test_importing_the_registry_loads_no_simulator_and_no_dspy():
    code = ("import sys; import worldevolver.evals.envs.registry as r; r.get_spec('alfworld').agent_prompts; "
            "print(sorted(m for m in ('dspy', 'textworld', 'alfworld', 'scienceworld') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("bad", ["", "   ", "x" * (MAX_ACTION_CHARS + 1), None, 3])
def test_invalid_actions_rejected(bad):
    with pytest.raises(InvalidActionError):
        validate_action(bad)


def test_valid_action_stripped():
    assert validate_action("  look  ") == "look"
    assert validate_action("x" * MAX_ACTION_CHARS) == "x" * MAX_ACTION_CHARS


@pytest.mark.parametrize(
    ("prompt_form", "engine_form"),
    [
        ("put apple 1 in fridge 1", "move apple 1 to fridge 1"),
        ("put mug 2 on countertop 1", "move mug 2 to countertop 1"),
        ("put alarmclock 2 in/on dresser 1", "move alarmclock 2 to dresser 1"),
        ("put  pen 1  in / on  desk 1", "move pen 1 to desk 1"),
        ("move alarmclock 2 to dresser 1", "move alarmclock 2 to dresser 1"),
        ("go to desk 1", "go to desk 1"),
    ],
)
def test_put_maps_to_move(prompt_form, engine_form):
    assert to_engine_command(prompt_form) == engine_form


def test_task_type_and_goal_parsing():
    assert task_type_from_path("valid_seen/pick_two_obj_and_place-Pen-None-Desk-1/trial_T1") == "pick2"
    assert task_type_from_path("x/look_at_obj_in_light-Bowl-None-DeskLamp-301/trial") == "look"
    with pytest.raises(ValueError):
        task_type_from_path("nowhere/trial")
    assert goal_from_observation("room.\n\nYour task is to: put a mug in sink.") == "put a mug in sink."


def test_scienceworld_ids_and_simplifications():
    assert parse_task_id("power-component:3") == ("power-component", 3)
    assert "noElectricalAction" not in simplifications_for("power-component", AGENTBOARD_SIMPLIFICATIONS)
    assert "noElectricalAction" not in simplifications_for("test-conductivity", AGENTBOARD_SIMPLIFICATIONS)
    assert simplifications_for("boil", AGENTBOARD_SIMPLIFICATIONS) == AGENTBOARD_SIMPLIFICATIONS


def test_step_record_bounds():
    with pytest.raises(ValueError):
        EnvStep(action="a", observation="o", score=1.5, reward=0, done=False, won=False)
