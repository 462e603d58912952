"""Episodic memory M_E: Jaccard retrieval, tie-break, rendering, persistence."""

from __future__ import annotations

import json
import random

import pytest

from worldevolver.memory.episodic import (
    EpisodicMemory,
    Provenance,
    Transition,
    jaccard,
    render_cards,
)
from worldevolver.memory.store import MemoryFileError
from worldevolver.text import tokens


def tr(action: str, obs: str = "o", nxt: str = "n", step: int = 0) -> Transition:
    return Transition(observation=obs, action=action, next_observation=nxt,
                      provenance=Provenance(trajectory_id="t", step=step, source="test"))


@pytest.fixture
def mem() -> EpisodicMemory:
    m = EpisodicMemory()
    for a in ["go to countertop 1", "go to countertop 2", "go to countertop 1",
              "take apple 1 from countertop 1", "open fridge 1", "look"]:
        m.add(tr(a, nxt=f"after {a}"))
    return m


def test_order_scores_and_zero_similarity_excluded(mem):
    hits = mem.retrieve("go to countertop 1", k=10)
    assert [h.index for h in hits] == [2, 0, 1, 3, 4]  # "look" (index 5) shares no token
    assert [round(h.score, 6) for h in hits] == [1.0, 1.0, 0.6, round(2 / 7, 6), round(1 / 6, 6)]
    assert mem.retrieve("go to countertop 1", k=2)[1].index == 0


def test_tie_break_prefers_most_recent_across_groups():
    m = EpisodicMemory()
    m.add(tr("go to desk 2"))
    m.add(tr("go to desk 3"))
    m.add(tr("go to desk 2"))
    m.add(tr("go to desk 4"))
    hits = m.retrieve("go to desk 1", k=3)
    assert all(h.score == pytest.approx(0.6) for h in hits)
    assert [h.index for h in hits] == [3, 2, 1]


def test_empty_and_unknown_queries():
    m = EpisodicMemory()
    assert m.retrieve("go to desk 1") == []
    m.add(tr("go to desk 1"))
    assert m.retrieve("") == []
    assert m.retrieve("xyzzy") == []
    assert m.retrieve("go to desk 1", k=0) == []
    assert m.retrieve("xyzzy", k=1) == []
    m.add(tr("!!!"))  # no tokens: stored but never retrievable
    assert len(m) == 2 and m.n_groups == 1


def test_top1_hit_is_the_best_match(mem):
    (hit,) = mem.retrieve("open the fridge 1", k=1)
    assert hit.transition.next_observation == "after open fridge 1"


def _scan(actions: list[str], query: str, k: int) -> list[tuple[float, int]]:
    q = frozenset(tokens(query))
    scored = [(jaccard(q, frozenset(tokens(a))), i) for i, a in enumerate(actions)]
    return sorted([s for s in scored if s[0] > 0], reverse=True)[:k]


@pytest.mark.parametrize("full_scan_max", [0, 8192])
def test_matches_naive_scan_on_random_store(full_scan_max):
    rng = random.Random(3)
    objs, receps = ["apple", "mug", "knife", "egg"], ["fridge", "desk", "shelf", "countertop"]

    def action() -> str:
        o, r, n = rng.choice(objs), rng.choice(receps), rng.randint(1, 3)
        return rng.choice([f"go to {r} {n}", f"take {o} {n} from {r} {rng.randint(1, 3)}",
                           f"open {r} {n}", f"heat {o} {n} with microwave 1", "inventory"])

    m = EpisodicMemory(bitmap_min_df=4, full_scan_max=full_scan_max)
    actions = [action() for _ in range(3000)]
    m.extend(tr(a) for a in actions)
    for _ in range(200):
        q = action() if rng.random() < 0.8 else "take mug from the fridge"
        k = rng.choice([1, 5, 12])
        got = [(h.score, h.index) for h in m.retrieve(q, k)]
        want = _scan(actions, q, k)
        assert [(round(s, 12), i) for s, i in got] == [(round(s, 12), i) for s, i in want]


def test_render_paper_block(mem):
    hits = mem.retrieve("open fridge 1", k=1)
    cards = [(h.transition.observation, h.transition.action, h.transition.next_observation) for h in hits]
    assert render_cards(cards) == (
        "## Retrieved similar past transitions\n"
        "Transition 1:\n"
        "  State: o\n"
        "  Action: open fridge 1\n"
        "  Observation: after open fridge 1"
    )
    assert render_cards([]) == ""


def test_clear(mem):
    mem.clear()
    assert len(mem) == 0 and mem.retrieve("go to countertop 1") == []


def test_save_load_round_trip(mem, tmp_path):
    path = mem.save(tmp_path / "m_e.json")
    data = json.loads(path.read_text())
    assert data["format"] == "worldevolver.episodic" and data["version"] == 1
    assert data["payload"]["transitions"][0]["provenance"]["source"] == "test"
    loaded = EpisodicMemory.load(path)
    assert loaded.records == mem.records
    assert [(h.score, h.index) for h in loaded.retrieve("go to countertop 1")] == [
        (h.score, h.index) for h in mem.retrieve("go to countertop 1")]
    assert [p.name for p in tmp_path.iterdir()] == ["m_e.json"]  # no temp file left


def test_load_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(MemoryFileError, match="bad.json"):
        EpisodicMemory.load(bad)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"format": "worldevolver.semantic", "version": 1, "payload": {}}))
    with pytest.raises(MemoryFileError, match="wrong.json"):
        EpisodicMemory.load(wrong)
    invalid = tmp_path / "invalid.json"
    invalid.write_text(json.dumps({"format": "worldevolver.episodic", "version": 1,
                                   "payload": {"transitions": [{"action": 3}]}}))
    with pytest.raises(MemoryFileError, match="invalid.json"):
        EpisodicMemory.load(invalid)
    with pytest.raises(MemoryFileError, match="missing.json"):
        EpisodicMemory.load(tmp_path / "missing.json")
