"""ScienceWorld through the typed interface (one env object for the whole module; a JVM per episode)."""

from __future__ import annotations

import pytest

from worldevolver.evals.envs.errors import (
    EnvNotResetError,
    InvalidActionError,
    JavaNotFoundError,
    UnknownTaskError,
    UnknownVariationError,
)
from worldevolver.evals.envs.expert import replay_expert
from worldevolver.evals.envs.registry import get_env
from worldevolver.evals.envs.scienceworld.env import ScienceWorldTextEnv


@pytest.fixture(scope="module")
def env():
    with get_env("scienceworld", step_limit=1000) as e:
        yield e


def test_task_catalogue(env):
    names = env.task_names()
    assert len(names) == 30 and "boil" in names
    train, dev, test = (env.variations("find-non-living-thing", s) for s in ("train", "dev", "test"))
    assert train and dev and test
    assert not (set(train) & set(dev)) and not (set(dev) & set(test))


def test_reset_and_gold_path_wins(env):
    tid = f"find-non-living-thing:{env.variations('find-non-living-thing', 'test')[0]}"
    rep = replay_expert(env, tid)
    assert rep.won and rep.score == 1.0, rep.last_observation
    assert rep.task_type == "find-non-living-thing"
    assert rep.goal.startswith("Your task is to")


def test_step_fields(env):
    start = env.reset("use-thermometer:" + str(env.variations("use-thermometer", "dev")[0]))
    assert start.admissible_actions and start.observation
    assert env.expert_plan() and start.expert_plan == env.expert_plan() and not start.expert_replans
    assert env.inventory().startswith("In your inventory")
    result = env.step("xyzzy")
    assert result.observation == "No known action matches that input."
    assert 0.0 <= result.score <= 1.0 and not result.won and result.admissible_actions
    with pytest.raises(InvalidActionError):
        env.step("")
    with pytest.raises(InvalidActionError):
        env.step("look at " + "a" * 300)


def test_unknown_task_and_variation(env):
    with pytest.raises(UnknownTaskError, match="boil"):
        env.reset("boil-the-ocean:0")
    with pytest.raises(UnknownVariationError):
        env.reset("boil:9999")
    with pytest.raises(UnknownTaskError):
        env.reset("boil")
    with pytest.raises(UnknownTaskError):
        env.variations("boil", "validation")


def test_gold_path_is_a_function_of_the_task(env):
    tid = f"boil:{env.variations('boil', 'dev')[0]}"
    env.reset(tid)
    plan = env.expert_plan()
    env.reset("find-plant:0")
    env.reset(tid)
    assert env.expert_plan() == plan


THERMOMETER_TASK = "use-thermometer:1"
THERMOMETER_ACTIONS = [  # the start of its gold path
    "open door to hallway", "go to hallway", "open door to kitchen", "go to kitchen", "look around",
    "pick up thermometer", "focus on thermometer in inventory", "open door to hallway", "go to hallway",
    "open door to living room", "go to living room", "look around", "pick up unknown substance B",
]


def _episode(env, task, actions):
    start = env.reset(task)
    return [start.observation, *(env.step(a).observation for a in actions)]


def test_an_episode_does_not_depend_on_earlier_episodes():
    """Object order in observations follows the JVM's history; every episode gets a fresh JVM."""
    with get_env("scienceworld", step_limit=200) as env:
        first = _episode(env, THERMOMETER_TASK, THERMOMETER_ACTIONS)
        _episode(env, "boil:24", ["open door to kitchen", "go to kitchen", "look around"])
        again = _episode(env, THERMOMETER_TASK, THERMOMETER_ACTIONS)
    with get_env("scienceworld", step_limit=200) as other:
        assert other.variations("boil", "test")  # catalogue work in this object's JVM
        elsewhere = _episode(other, THERMOMETER_TASK, THERMOMETER_ACTIONS)
        assert other.expert_plan()[: len(THERMOMETER_ACTIONS)] == THERMOMETER_ACTIONS
    assert again == first and elsewhere == first
    assert "unknown substance B" in first[-1] or "You move" in first[-1]


def test_agentboard_simplifications_on_electrical_task():
    with get_env("scienceworld", simplifications="agentboard", step_limit=1000) as env:
        assert isinstance(env, ScienceWorldTextEnv)
        with pytest.raises(EnvNotResetError):
            env.admissible_actions()
        start = env.reset("power-component:0")  # the simulator refuses noElectricalAction here
        assert "noElectricalAction" not in env.info()["simplifications"]
        assert start.goal
        env.reset("boil:0")
        assert "noElectricalAction" in env.info()["simplifications"]


def test_missing_java(monkeypatch):
    monkeypatch.setattr("shutil.which", lambda name: None)
    with pytest.raises(JavaNotFoundError):
        get_env("scienceworld")
