"""The Word2World format: loading, steps, privileged section, malformed records, round trip."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from worldevolver.evals.datasets.word2world import (
    PRIVILEGED_HEADER,
    USER_HEADER,
    Trajectory,
    Word2WorldError,
    dump_word2world,
    load_word2world,
    write_word2world,
)

FIXTURE = Path(__file__).parent / "fixtures" / "word2world_sample.json"


def test_malformed_records_counted_not_fatal():
    result = load_word2world(FIXTURE)
    assert [t.id for t in result.trajectories] == ["w2w-0", "w2w-1"]
    assert [i for i, _ in result.skipped] == [2, 3, 4, 5, 6, 7, 8]
    reasons = dict(result.skipped)
    assert "not an object" in reasons[2]
    assert "empty" in reasons[3]
    assert "header" in reasons[4]
    assert "no assistant turn" in reasons[5]
    assert "role" in reasons[6]
    assert "id" in reasons[7]
    assert "content" in reasons[8]


def test_steps_are_typed_and_privileged_text_stripped():
    result = load_word2world(FIXTURE)
    steps = list(result.steps())
    assert result.n_steps == len(steps) == 3
    first, second = steps[0], steps[1]
    assert first.trajectory_id == "w2w-0" and first.step == 0
    assert first.env == "alfworld" and first.task_type == "cool"
    assert first.goal == "put a cool apple in microwave."
    assert first.observation.startswith("You are in the middle of a room.")
    assert first.action == "go to fridge 1" and first.history == []
    assert first.next_observation.startswith("You arrive at fridge 1")
    assert second.observation == first.next_observation
    assert [(h.observation, h.action) for h in second.history] == [(first.observation, "go to fridge 1")]
    for step in steps:
        dumped = step.model_dump_json()
        assert "The apple is in fridge 1" not in dumped
        assert PRIVILEGED_HEADER not in dumped and USER_HEADER not in dumped
    assert result.trajectories[0].privileged == "The apple is in fridge 1."
    assert result.trajectories[1].privileged is None
    assert steps[2].env == "" and steps[2].goal == ""


def test_round_trip_is_lossless(tmp_path):
    result = load_word2world(FIXTURE)
    out = write_word2world(tmp_path / "rt.json", result.trajectories)
    again = load_word2world(out)
    assert again.trajectories == result.trajectories and again.skipped == []
    raw = [
        r
        for r in json.loads(FIXTURE.read_text())
        if isinstance(r, dict) and r.get("id") in ("w2w-0", "w2w-1")
    ]
    assert json.loads(out.read_text()) == raw
    assert dump_word2world(again.trajectories) == out.read_text()


def test_from_turns_builds_the_schema(tmp_path):
    traj = Trajectory.from_turns(
        "t-1",
        "obs 0",
        [("a0", "obs 1"), ("a1", "obs 2")],
        env="scienceworld",
        task="boil water",
        task_type="boil",
        privileged="secret",
        won=True,
    )
    record = traj.to_record()
    assert list(record)[:2] == ["id", "messages"]
    assert [m["role"] for m in record["messages"]] == ["system", "user", "assistant", "user", "assistant"]
    assert record["messages"][0]["content"].index(PRIVILEGED_HEADER) < record["messages"][0]["content"].index(
        USER_HEADER
    )
    assert record["task"] == "boil water" and record["task_type"] == "boil" and record["won"] is True
    assert traj.observations == ["obs 0", "obs 1", "obs 2"] and traj.actions == ["a0", "a1"]
    back = load_word2world(write_word2world(tmp_path / "t.json", [traj]))
    assert back.trajectories == [traj]
    assert [s.next_observation for s in back.steps()] == ["obs 1", "obs 2"]


def test_missing_and_non_json_files(tmp_path):
    with pytest.raises(Word2WorldError, match="not found"):
        load_word2world(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(Word2WorldError, match="not valid JSON"):
        load_word2world(bad)
    obj = tmp_path / "obj.json"
    obj.write_text('{"id": "x"}')
    with pytest.raises(Word2WorldError, match="list"):
        load_word2world(obj)


def test_empty_all_malformed_and_duplicate_ids_are_refused(tmp_path):
    empty = tmp_path / "empty.json"
    empty.write_text("[]")
    with pytest.raises(Word2WorldError, match="holds no records"):
        load_word2world(empty)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"id": "x"}, 3]))
    with pytest.raises(Word2WorldError, match=r"none of its 2 record\(s\) is well-formed \(record 0: .*record 1"):
        load_word2world(bad)
    traj = Trajectory.from_turns("t-1", "obs 0", [("a0", "obs 1")])
    dup = write_word2world(tmp_path / "dup.json", [traj, traj])
    with pytest.raises(Word2WorldError, match=r"trajectory id 't-1' is used by records 0 and 1"):
        load_word2world(dup)


def test_a_privileged_section_holding_the_user_header_never_leaks():
    secret = f"the key is in drawer 3.\n{USER_HEADER}\nthe safe code is 4711."
    traj = Trajectory.from_turns("t", "You are in a room.", [("open safe", "The safe is locked.")], privileged=secret)
    assert traj.initial_observation == "You are in a room."
    assert traj.privileged.endswith("the safe code is 4711.")
    for step in traj.steps():
        assert "4711" not in step.model_dump_json() and "drawer 3" not in step.model_dump_json()
    plain = Trajectory.from_turns("p", f"a sign reads {USER_HEADER}", [("read sign", "ok")])
    assert plain.initial_observation == f"a sign reads {USER_HEADER}" and plain.privileged is None


SECRET = "the safe code is 4711."
MISPLACED = {
    # the privileged section after the user section: today's loader showed it to every world model
    "after-user": f"{USER_HEADER}\nYou are in a room.\n\n{PRIVILEGED_HEADER}\n{SECRET}",
    # a privileged section first, and a second privileged header inside the user section
    "inside-user": f"{PRIVILEGED_HEADER}\nthe key is in drawer 3.\n{USER_HEADER}\nYou are in a room.\n"
                   f"{PRIVILEGED_HEADER}\n{SECRET}",
}


@pytest.mark.parametrize("case", sorted(MISPLACED))
def test_a_privileged_section_out_of_place_is_refused_naming_the_record(tmp_path, case):
    good = Trajectory.from_turns("good", "You are in a hall.", [("look", "You see a door.")]).to_record()
    bad = {"id": f"bad-{case}", "messages": [{"role": "system", "content": MISPLACED[case]},
                                            {"role": "user", "content": "open safe"},
                                            {"role": "assistant", "content": "The safe is locked."}]}
    path = tmp_path / "w2w.json"
    path.write_text(json.dumps([good, bad]))
    result = load_word2world(path)
    assert [t.id for t in result.trajectories] == ["good"]
    ((index, reason),) = result.skipped
    assert index == 1 and f"'bad-{case}'" in reason and "\n" not in reason
    assert ("out of order" if case == "after-user" else "user section holds") in reason
    assert all("4711" not in step.model_dump_json() for step in result.steps())
    with pytest.raises(ValueError, match="out of order|user section holds"):
        _ = Trajectory.model_validate({"id": "x", "messages": bad["messages"]}).initial_observation
    path.write_text(json.dumps([bad]))
    with pytest.raises(Word2WorldError, match=rf"record 0: trajectory 'bad-{case}'"):
        load_word2world(path)
