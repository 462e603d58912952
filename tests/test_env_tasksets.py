"""The shipped planning task sets and their difficulty labels."""

from __future__ import annotations

import statistics

import pytest

from worldevolver.evals.datasets.tasksets import label_difficulty, load_taskset, taskset_names
from worldevolver.evals.envs.alfworld.commands import TASK_TYPES
from worldevolver.evals.envs.alfworld.tasks import compute_valid_unseen
from worldevolver.evals.envs.errors import UnknownTaskError
from worldevolver.evals.envs.registry import ENVIRONMENTS, get_env
from worldevolver.evals.envs.scienceworld.tasks import taskset_ids as scienceworld_test_ids


@pytest.fixture(scope="module", autouse=True)
def _packaged_alfworld(packaged_alfworld):
    """Every test of this module uses the packaged ALFWorld archive."""
    return packaged_alfworld


def test_label_difficulty_uses_the_median():
    median, labels = label_difficulty([2, 4, 6, 8, 10])
    assert median == 6.0 and labels == ["easy", "easy", "easy", "hard", "hard"]


def test_alfworld_valid_unseen_set():
    tasks = load_taskset("alfworld_valid_unseen")
    assert len(tasks) == 134 and len({t.id for t in tasks}) == 134
    assert {t.task_type for t in tasks} == set(TASK_TYPES.values())
    assert all(t.expert_won for t in tasks)
    median = statistics.median(t.plan_length for t in tasks)
    assert all((t.difficulty == "easy") == (t.plan_length <= median) for t in tasks)
    live = compute_valid_unseen()
    assert [(t.id, t.plan_length, t.difficulty) for t in live] == [
        (t.id, t.plan_length, t.difficulty) for t in tasks
    ]


def test_scienceworld_test90_set():
    tasks = load_taskset("scienceworld_test90")
    assert len(tasks) == 90
    per_type = {}
    for t in tasks:
        per_type[t.task_type] = per_type.get(t.task_type, 0) + 1
        assert t.goal and t.plan_length > 0
    assert len(per_type) == 30 and set(per_type.values()) == {3}
    with get_env("scienceworld") as env:
        assert scienceworld_test_ids(env) == [t.id for t in tasks]
        for task in (tasks[0], tasks[-1]):
            start = env.reset(task.id)
            assert start.goal == task.goal and start.task_type == task.task_type
            assert env.expert_plan()  # its length varies with the JVM's history; the set fixes one


def test_unknown_taskset():
    with pytest.raises(UnknownTaskError, match="known: .*alfworld_valid_unseen"):
        load_taskset("webshop")


def test_every_registered_taskset_is_shipped():
    assert taskset_names() == sorted({spec.taskset for spec in ENVIRONMENTS.values()})
    for name in taskset_names():
        assert load_taskset(name)
