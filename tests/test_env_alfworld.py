"""ALFWorld on the packaged archive (no /work/shared, no download)."""

from __future__ import annotations

import json
import shutil

import pytest

from worldevolver.evals.envs.alfworld import data as alfworld_data
from worldevolver.evals.envs.alfworld.commands import TASK_TYPES
from worldevolver.evals.envs.errors import (
    DataRootError,
    EnvNotResetError,
    InvalidActionError,
    UnknownTaskError,
)
from worldevolver.evals.envs.expert import replay_expert
from worldevolver.evals.envs.registry import get_env


@pytest.fixture(scope="module")
def cache(packaged_alfworld):
    """A private cache root and no ALFWORLD_DATA: the packaged archive is used."""
    return packaged_alfworld


@pytest.fixture(scope="module")
def env(cache):
    with get_env("alfworld") as e:
        yield e


def test_packaged_archive_is_used(env, cache):
    assert env.games.source == "packaged"
    assert str(env.games.root).startswith(str(cache))
    assert "/work/shared" not in str(env.games.root)


def test_split_sizes(env):
    assert len(env.list_tasks("valid_unseen")) == 134
    assert len(env.list_tasks("valid_seen")) == 140
    assert len(env.list_tasks("train")) == 120


def _one_per_type(env, split="valid_unseen"):
    seen = {}
    for tid in env.list_tasks(split):
        prefix = tid.split("/")[1].split("-")[0]
        seen.setdefault(TASK_TYPES[prefix], tid)
    return seen


def test_walkthrough_wins_one_game_of_each_type(env):
    games = _one_per_type(env)
    assert set(games) == {"pick", "look", "clean", "heat", "cool", "pick2"}
    for task_type, tid in games.items():
        rep = replay_expert(env, tid)
        assert rep.task_type == task_type
        assert rep.won and rep.score == 1.0, (tid, rep.last_observation)
        assert rep.goal


def test_goal_progress_along_the_walkthrough(env):
    env.reset(_one_per_type(env)["pick2"])
    scores = [env.step(action).score for action in env.expert_plan()]
    assert scores[-1] == 1.0 and all(s < 1.0 for s in scores[:-1])
    assert 0.5 in scores  # one of the two objects placed
    env.reset(_one_per_type(env)["pick2"])
    assert env.progress() == 0.0
    with get_env("alfworld", progress="binary") as binary:
        binary.reset(_one_per_type(binary)["pick2"])
        assert {binary.step(a).score for a in binary.expert_plan()} == {0.0, 1.0}


def test_reset_fields_and_put_form(env):
    tid = _one_per_type(env)["pick"]
    start = env.reset(tid)
    assert start.env == "alfworld" and start.task_id == tid and start.task_type == "pick"
    assert "Your task is to: " in start.observation and start.goal in start.observation
    assert not start.observation.startswith("-=")
    assert start.admissible_actions and "look" in start.admissible_actions
    plan = env.expert_plan()
    assert start.expert_plan == plan and not start.expert_replans
    for action in plan[:-1]:
        assert not env.step(action).done
    last = plan[-1]
    assert last.startswith("move ")
    obj, recep = last[len("move ") :].split(" to ")
    result = env.step(f"put {obj} in/on {recep}")
    assert result.action == last
    assert result.won and result.done and result.score == 1.0


def test_inventory_and_offplan_replies(env):
    start = env.reset(_one_per_type(env)["pick2"])
    assert env.inventory() == "You are not carrying anything."
    assert env.step("xyzzy").observation == "Nothing happens."
    plan = env.expert_plan()
    env.step(plan[0])
    env.step(plan[1])  # take X from Y
    held = plan[1].split(" from ")[0][len("take ") :]
    assert env.inventory() == f"You are carrying: a {held}."
    assert env.step("inventory").observation == env.inventory()
    assert start.admissible_actions


def test_planner_expert(cache):
    with get_env("alfworld", expert="planner") as env:
        tid = env.list_tasks("valid_seen")[0]
        start = env.reset(tid)
        assert env.expert_plan() and start.expert_plan == env.expert_plan() and start.expert_replans
        for _ in range(30):
            result = env.step(env.expert_plan()[0])
            assert result.expert_plan == env.expert_plan()
            if result.done:
                break
        assert result.won


def test_planner_plans_are_alfworlds_and_memoised(cache, monkeypatch):
    """The memoised plans equal ALFWorld's own planner expert's, on and off the plan; a state
    seen before (a second trial, a repeated look) is not planned again."""
    import textworld
    from alfworld.agents.environment.alfred_tw_env import (
        AlfredDemangler,
        AlfredExpert,
        AlfredExpertType,
        AlfredInfos,
    )

    from worldevolver.evals.envs.alfworld import env as alfworld_env
    from worldevolver.evals.envs.alfworld.commands import to_engine_command

    monkeypatch.setattr(alfworld_env, "PLANS", alfworld_env.PlanMemo(size=64))
    with get_env("alfworld", expert="planner") as env:
        tid = env.list_tasks("valid_seen")[0]
        start = env.reset(tid)
        infos = textworld.EnvInfos(won=True, admissible_commands=True, facts=True)
        wrappers = [AlfredDemangler(shuffle=False), AlfredInfos, AlfredExpert(expert_type=AlfredExpertType.PLANNER)]
        reference = textworld.start(str(env.games.game_file(tid)), infos, wrappers=wrappers)
        try:
            assert start.expert_plan == reference.reset()["extra.expert_plan"]
            off_plan = [a for a in start.admissible_actions if a not in (start.expert_plan[0], "look")][0]
            for action in ["look", off_plan, "look", "look", *start.expert_plan]:
                ours = env.step(action)
                theirs, _, _ = reference.step(to_engine_command(action))
                assert ours.expert_plan == theirs["extra.expert_plan"]
                if ours.done:
                    break
        finally:
            reference.close()
        planned = len(alfworld_env.PLANS._plans)
        pddl_state = type(env._env.unwrapped._pddl_state)
        monkeypatch.setattr(pddl_state, "replan", lambda *_: pytest.fail("replanned a known state"))
        assert env.reset(tid).expert_plan == start.expert_plan
        env.step("look")
        env.step("look")
        assert len(alfworld_env.PLANS._plans) == planned


def test_errors(env, cache, tmp_path, monkeypatch):
    with get_env("alfworld") as fresh, pytest.raises(EnvNotResetError):
        fresh.step("look")
    with pytest.raises(UnknownTaskError):
        env.reset("valid_seen/no-such-game/trial_T0")
    with pytest.raises(UnknownTaskError):
        env.reset("../../etc")
    with pytest.raises(UnknownTaskError):
        env.list_tasks("test")
    env.reset(env.list_tasks("valid_seen")[0])
    with pytest.raises(InvalidActionError):
        env.step("")
    with pytest.raises(InvalidActionError):
        env.step("go to " + "x" * 400)
    monkeypatch.setenv("ALFWORLD_DATA", str(tmp_path / "missing"))
    with pytest.raises(DataRootError):
        get_env("alfworld")
    with pytest.raises(ValueError, match="expert"):
        get_env("alfworld", expert="handcoded")


def test_alfworld_data_tree_used_unchanged(env, tmp_path, monkeypatch):
    src = env.games.root
    tid = env.list_tasks("valid_seen")[0]
    dst = tmp_path / "alfworld-download" / "json_2.1.1" / tid
    shutil.copytree(src / tid, dst)
    monkeypatch.setenv("ALFWORLD_DATA", str(tmp_path / "alfworld-download"))
    with get_env("alfworld") as other:
        assert other.games.source == "ALFWORLD_DATA"
        assert other.list_tasks("valid_seen") == [tid]
        assert replay_expert(other, tid).won


def test_corrupt_extraction_is_redone(cache, monkeypatch):
    root = alfworld_data.ensure_packaged_games()
    manifest = alfworld_data.load_manifest()
    victim = root / next(iter(manifest["files"]))
    victim.write_text("corrupted")
    (root / "valid_seen.txt").unlink()
    monkeypatch.setattr(alfworld_data, "_VERIFIED", set())
    again = alfworld_data.ensure_packaged_games()
    assert again == root
    assert alfworld_data.sha256_file(victim) == manifest["files"][victim.relative_to(root).as_posix()]
    assert (root / "valid_seen.txt").is_file()


def test_manifest_matches_archive():
    manifest = alfworld_data.load_manifest()
    archive = alfworld_data._data_file(manifest["archive"])
    assert alfworld_data.sha256_file(archive) == manifest["archive_sha256"]
    assert archive.stat().st_size < 2_000_000
    assert manifest["splits"] == {"valid_unseen": 134, "valid_seen": 140, "train": 120}
    assert len(manifest["files"]) == 2 * 394 + 3
    json.dumps(manifest)
