"""RAWM-φ library: cosine top-k, exclusion hook, rendering, persistence."""

from __future__ import annotations

import numpy as np
import pytest

from worldevolver.memory.episodic import Provenance, Transition, render_cards
from worldevolver.memory.rawm_library import RAWMLibrary, default_key, exclude_from_step
from worldevolver.memory.store import MemoryFileError
from worldevolver.text import tokens

VOCAB = ["fridge", "open", "go", "to", "desk", "take", "mug", "apple", "state", "action"]


class BagEmbedder:
    """Bag-of-words over a tiny vocabulary, L2-normalised (deterministic, offline)."""

    model_id = "fake/bag"

    def __init__(self):
        self.calls = 0

    def embed(self, texts):
        self.calls += 1
        out = np.zeros((len(texts), len(VOCAB)), dtype=np.float32)
        for i, t in enumerate(texts):
            for tok in tokens(t):
                if tok in VOCAB:
                    out[i, VOCAB.index(tok)] += 1
        out[:, VOCAB.index("state")] += 0.01
        return out / np.linalg.norm(out, axis=1, keepdims=True)


def tr(traj: str, step: int, obs: str, action: str) -> Transition:
    return Transition(observation=obs, action=action, next_observation=f"after {action}",
                      provenance=Provenance(trajectory_id=traj, step=step))


@pytest.fixture
def lib() -> RAWMLibrary:
    corpus = [tr("t1", 0, "kitchen", "open fridge"), tr("t1", 1, "kitchen", "take apple"),
              tr("t2", 0, "office", "go to desk"), tr("t2", 1, "office", "open fridge"),
              tr("t3", 0, "kitchen", "take mug")]
    return RAWMLibrary(corpus, BagEmbedder(), batch_size=2)


def test_search_order_and_ties(lib):
    hits = lib.search("kitchen", "open fridge", k=3)
    assert [h.index for h in hits][:2] == [0, 3]  # equal cosine: lower library index first
    assert hits[0].score == pytest.approx(hits[1].score) and hits[0].score > hits[2].score
    assert lib.search("x", "y", k=0) == []


def test_exclusion_hooks(lib):
    assert [h.index for h in lib.search("kitchen", "open fridge", k=2, exclude={0, 99})] == [3, 1]
    hook = exclude_from_step("t2", 1)  # the query's own transition and later ones in t2
    got = [h.index for h in lib.search("office", "open fridge", k=5, exclude=hook)]
    assert 3 not in got and 0 in got and len(got) == 4
    assert len(lib.search("office", "open fridge", k=10, exclude=lambda i, t: i % 2 == 0)) == 2


def test_render_cards(lib):
    hits = lib.search("kitchen", "open fridge", k=1)
    text = render_cards((h.transition.observation, h.transition.action, h.transition.next_observation) for h in hits)
    assert text == ("## Retrieved similar past transitions\nTransition 1:\n  State: kitchen\n"
                    "  Action: open fridge\n  Observation: after open fridge")
    assert default_key("s", "a") == "State: s\nAction: a"


def test_save_load(lib, tmp_path):
    path = lib.save(tmp_path / "rawm.json")
    loaded = RAWMLibrary.load(path, BagEmbedder())
    assert loaded.transitions == lib.transitions and np.allclose(loaded.matrix, lib.matrix)
    (tmp_path / "junk.json").write_text("[]")
    with pytest.raises(MemoryFileError, match="junk.json"):
        RAWMLibrary.load(tmp_path / "junk.json", BagEmbedder())


def test_empty_library():
    empty = RAWMLibrary([], BagEmbedder())
    assert len(empty) == 0 and empty.search("s", "a") == []
