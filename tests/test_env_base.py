"""The environment interface: registry, action validation, ALFWorld command mapping."""

from __future__ import annotations

import pytest

from worldevolver.evals.envs.alfworld_commands import (
    goal_from_observation,
    task_type_from_path,
    to_engine_command,
)
from worldevolver.evals.envs.base import MAX_ACTION_CHARS, EnvStep, validate_action
from worldevolver.evals.envs.errors import InvalidActionError, UnknownEnvError
from worldevolver.evals.envs.registry import get_env, list_envs, register_env
from worldevolver.evals.envs.scienceworld_env import (
    AGENTBOARD_SIMPLIFICATIONS,
    parse_task_id,
    simplifications_for,
)


def test_registry_lists_both_envs():
    assert {"alfworld", "scienceworld"} <= set(list_envs())


def test_unknown_env_lists_registered_names():
    with pytest.raises(UnknownEnvError, match="registered: .*alfworld.*scienceworld"):
        get_env("nethack")


def test_register_custom_factory():
    sentinel = object()
    register_env("dummy-test-env", lambda **kw: (sentinel, kw))
    assert get_env("dummy-test-env", a=1) == (sentinel, {"a": 1})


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
