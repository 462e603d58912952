"""TextWorld on seeded generated games: ids, the cache, the adapter, off-plan play, parser, shipped data.

Games are generated on first use into the cache (``$WORLDEVOLVER_CACHE``); a cold cache costs
about 2 s per game (about a minute for this file), a warm one a few seconds.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from importlib import resources

import pytest

from worldevolver.evals.envs.errors import EnvNotResetError, InvalidActionError, UnknownTaskError
from worldevolver.evals.envs.expert import replay_expert
from worldevolver.evals.envs.textworld import SPEC, TextWorldEnv, clean_feedback, strip_banner
from worldevolver.evals.envs.textworld.games import SPLIT_SEEDS, ensure_game, parse_task_id, prefetch
from worldevolver.memory.factorizers import Triple

TRAIN = [f"tw-s5-o10-q{3 + s % 5}-seed{s}" for s in range(5)]


@pytest.fixture(scope="module")
def taskset():
    path = resources.files("worldevolver.evals").joinpath("data", "textworld_test30_tasks.json")
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def env(taskset):
    prefetch(TRAIN + [t["id"] for t in taskset["tasks"]])
    with TextWorldEnv() as e:
        yield e


class _Recorder:
    def __init__(self, env):
        self.env, self.last, self.kinds = env, None, []

    @property
    def full(self):
        return False

    def step(self, action, kind=None):
        self.last = self.env.step(action)
        self.kinds.append(kind)
        return self.last


def test_task_ids_and_splits():
    spec = parse_task_id("tw-s5-o10-q5-seed123")
    assert (spec.rooms, spec.objects, spec.quest_length, spec.seed) == (5, 10, 5, 123)
    assert spec.task_id == "tw-s5-o10-q5-seed123"
    env = TextWorldEnv()
    splits = {name: env.list_tasks(name) for name in SPEC.splits}
    assert [len(v) for v in splits.values()] == [len(r) for r in SPLIT_SEEDS.values()]
    seeds = [{parse_task_id(t).seed for t in ids} for ids in splits.values()]
    assert not (seeds[0] & seeds[1] or seeds[0] & seeds[2] or seeds[1] & seeds[2])
    assert {parse_task_id(t).quest_length for t in splits["valid"]} == {3, 4, 5, 6, 7}
    assert env.list_tasks("test")[:2] == env.list_tasks("test")[:2]  # fixed order
    with pytest.raises(UnknownTaskError):
        env.list_tasks("valid_seen")


@pytest.mark.parametrize("bad", ["tw-5-10-5-1", "boil:14", "tw-s0-o10-q5-seed1", "tw-s5-o10-q99-seed1", ""])
def test_unknown_task_ids_raise(bad):
    with pytest.raises(UnknownTaskError):
        TextWorldEnv().reset(bad)


def test_errors_before_reset_and_after_the_end(env):
    fresh = TextWorldEnv()
    with pytest.raises(EnvNotResetError):
        fresh.step("look")
    with pytest.raises(EnvNotResetError):
        fresh.admissible_actions()
    env.reset(TRAIN[0])
    with pytest.raises(InvalidActionError):
        env.step("  ")
    for action in env.expert_plan():
        last = env.step(action)
    assert last.done and last.won
    with pytest.raises(EnvNotResetError):
        env.step("restart")


def _generate(args):
    task, root = args
    return ensure_game(task, root).read_bytes()


def test_cache_is_atomic_and_deterministic(env, tmp_path):
    task = "tw-s3-o4-q3-seed7"
    again = ensure_game(task, tmp_path / "again").read_bytes()  # also warms the generator up before the fork
    with ProcessPoolExecutor(2) as pool:  # two processes race for the same game
        first, second = pool.map(_generate, [(task, tmp_path)] * 2)
    assert first == second == again  # byte-identical per seed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again", task]  # no temporary folder left
    assert {p.name for p in (tmp_path / task).iterdir()} >= {"game.z8", "game.json"}
    path = env.game_file(TRAIN[0])
    assert path == env.game_file(TRAIN[0]) and path.parent.name == TRAIN[0]


def test_reset_strips_banner_and_reports_goal(env):
    start = env.reset(TRAIN[2])
    assert start.env == "textworld" and start.task_id == TRAIN[2] and start.task_type == "quest-5"
    assert start.observation.startswith(start.goal) and "TextWorld" in start.goal
    assert "$$" not in start.observation and "\n>" not in start.observation and "-= " in start.observation
    assert {"look", "inventory"} <= set(start.admissible_actions)
    assert env.expert_plan() == env.walkthrough() and env.expert_plan()
    raw = "\n\n   ___  \n  | $$ \\\n\nWelcome!\n\n>  -= Room =-0/1"
    assert strip_banner(raw).startswith("Welcome!") and clean_feedback(raw) == "Welcome!"


def test_walkthrough_scores_and_wins(env):
    start = env.reset(TRAIN[1])
    plan = env.expert_plan()
    assert getattr(start, "expert_plan", plan) == plan
    steps = [env.step(a) for a in plan]
    assert all(s.score == 0.0 and not s.done for s in steps[:-1])
    assert steps[-1].won and steps[-1].done and steps[-1].score == 1.0 and steps[-1].reward == 1.0
    assert "*** The End ***" in steps[-1].observation and "RESTART" not in steps[-1].observation


def test_free_inventory_look_and_replanning(env):
    env.reset(TRAIN[3])
    inventory, description = env.inventory(), env.description()
    assert env.step("inventory").observation == inventory
    assert env.step("look").observation == description
    plan = env.expert_plan()
    env.step(plan[0])
    assert env.expert_plan() == plan[1:]  # the winning policy, from the current state
    env.reset(TRAIN[2])
    assert "go south" in env.admissible_actions() and env.expert_plan()[0] != "go north"
    env.step("go south")
    assert env.expert_plan()[0] == "go north"  # ... which leads back after a detour


def test_rejections_are_measured(env):
    env.reset(TRAIN[0])
    blocked = next(f"go {d}" for d in ("north", "south", "east", "west")
                   if f"go {d}" not in env.admissible_actions())
    for action in ("xyzzy", "take unicorn", blocked, "go", "eat north"):
        reply = env.step(action).observation
        assert SPEC.is_rejection(reply), (action, reply)
    assert not SPEC.is_rejection(env.step("look").observation)


def test_parser_on_real_observations(env):
    g = SPEC.factorizer()
    start = env.reset(TRAIN[2])
    triples = g.factorize(start.observation)
    room = next(t.object for t in triples if t[:2] == ("agent", "at"))
    assert any(t.subject == "task" for t in triples) and any(t.relation == "has exit" for t in triples)
    assert not any(t.relation == "says" for t in triples)  # room flavour is dropped
    assert Triple("action", "result", "can't see any such thing") in g.factorize(env.step("take unicorn").observation)
    assert Triple("action", "result", "not a verb") in g.factorize(env.step("xyzzy").observation)
    carried = {t.object for t in g.factorize(env.step("inventory").observation) if t[:2] == ("agent", "carries")}
    assert carried and carried == {t.object for t in g.factorize(env.inventory())}
    first = env.expert_plan()[0]
    assert first.startswith("take ")
    reply = g.factorize(env.step(first).observation)
    assert Triple("agent", "carries", first[5:].split(" from ")[0].lower()) in reply
    assert room
    checked = 0
    for tid in TRAIN:  # every object in view is named in the parsed room description, all along the walkthrough
        env.reset(tid)
        for action in [*env.expert_plan()[:-1], None]:
            named = {t.subject for t in g.factorize(env.description()) if t.relation in ("in", "on", "leads")}
            held = {t.object for t in g.factorize(env.inventory())}
            visible = {a[8:].lower() for a in env.admissible_actions() if a.startswith("examine ")} - held
            assert visible <= named, (tid, visible - named)
            checked += len(visible)
            if action:
                env.step(action)
    assert checked >= 30


def test_off_plan_play_keeps_the_walkthrough_valid(env):
    kinds = set()
    for i, tid in enumerate(TRAIN):
        start = env.reset(tid)
        rec = _Recorder(env)
        SPEC.play_episode(env, start, random.Random(i), 0.8, rec)  # raises if an insertion changed the state
        assert rec.last.won, tid
        kinds |= {k for k in rec.kinds if k}
    assert len(kinds) >= 3
    assert SPEC.select_tasks(env, "valid", 4, 0) == SPEC.select_tasks(env, "valid", 4, 0)
    assert set(SPEC.select_tasks(env, "valid", 4, 0)) <= set(env.list_tasks("valid"))


def test_taskset_walkthroughs_win_all_30(env, taskset):
    tasks = taskset["tasks"]
    assert len(tasks) == 30 and {t["env"] for t in tasks} == {"textworld"}
    assert {t["difficulty"] for t in tasks} == {"easy", "hard"}
    assert {t["task_type"] for t in tasks} == {f"quest-{n}" for n in range(3, 8)}
    assert {t["id"] for t in tasks} <= set(env.list_tasks("test"))
    for task in tasks:
        rep = replay_expert(env, task["id"])
        assert rep.won and rep.score == 1.0, (task["id"], rep.last_observation)
        assert rep.plan_length == task["plan_length"] and rep.goal == task["goal"]


def test_shipped_demos_replay(env):
    demos = SPEC.load_demos()
    assert len(demos) == 3 and all(d["won"] for d in demos)
    train = set(env.list_tasks("train"))
    for demo in demos:
        assert demo["task_id"] in train
        start = env.reset(demo["task_id"])
        assert start.observation == demo["initial_observation"] and start.goal == demo["goal"]
        assert [env.step(s["action"]).observation for s in demo["steps"]] == [s["observation"] for s in demo["steps"]]


def test_spec_and_light_import():
    assert SPEC.key == "textworld" and SPEC.taskset == "textworld_test30" and SPEC.default_split in SPEC.splits
    assert set(SPEC.agent_prompts) == {"react", "reflact"}
    from worldevolver.signatures.agents import REACT_FORMAT, REFLACT_TURN

    assert REACT_FORMAT in SPEC.agent_prompts["react"] and REFLACT_TURN in SPEC.agent_prompts["reflact"]
    assert "unlock" in SPEC.agent_prompts["react"] and "insert" in SPEC.agent_prompts["reflact"]
    code = ("import sys; from worldevolver.evals.envs.textworld import SPEC; "
            "print('textworld' in sys.modules, 'dspy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
