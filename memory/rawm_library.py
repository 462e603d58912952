"""RAWM-φ transition library: a fixed corpus retrieved by embedding cosine similarity.

The baseline of the paper's Table 2 (RAWM-φ): every transition of the deployment
corpus is embedded once under a "(state, action)" key text; a live query
``(s_t, a_t)`` is embedded the same way and the top-``k`` transitions by cosine are
returned (the world model renders them as ``State / Action / Observation`` cards, see
:func:`worldevolver.memory.episodic.render_cards`).

Ranking: higher cosine first, ties broken by lower library index (stable sort).
The ``exclude`` hook lets the caller drop records, e.g. the query's own transition and
everything after it in its own trajectory (:func:`exclude_from_step`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Collection, Sequence
from pathlib import Path

import numpy as np
from pydantic import BaseModel

from worldevolver.memory.embeddings import Embedder
from worldevolver.memory.episodic import Retrieved, Transition
from worldevolver.memory.store import load_json, save_json, validate_payload

RAWM_FORMAT = "worldevolver.rawm_library"
Exclude = Callable[[int, Transition], bool] | Collection[int] | None


def default_key(state: str, action: str) -> str:
    """Key text embedded for a ``(state, action)`` pair."""
    return f"State: {state}\nAction: {action}"


def next_state_key(state: str, action: str, next_state: str) -> str:
    """Key text of a library record under the authors' (state, action, next state) key."""
    return f"{default_key(state, action)}\nObservation: {next_state}"


def exclude_from_step(trajectory_id: str, step: int) -> Callable[[int, Transition], bool]:
    """Exclusion hook: records of ``trajectory_id`` at ``step`` or later."""

    def _exclude(_: int, t: Transition) -> bool:
        return t.provenance.trajectory_id == trajectory_id and t.provenance.step >= step

    return _exclude


class _RAWMPayload(BaseModel):
    model_id: str
    transitions: list[Transition]


class RAWMLibrary:
    """Fixed, embedded-once transition library with cosine top-k search.

    Args:
        transitions: The corpus, in a fixed order (a record's id is its index).
        embedder: Embeds key texts (rows must be L2-normalised).
        key_fn: ``(state, action) -> text`` used for records and queries alike.
        batch_size: Texts per embedding call when building.
        include_next: embed records by (state, action, next state) (:func:`next_state_key`, the
            authors' code); queries stay (state, action).
    """

    def __init__(self, transitions: Sequence[Transition], embedder: Embedder,
                 key_fn: Callable[[str, str], str] = default_key, batch_size: int = 256,
                 include_next: bool = False) -> None:
        self.transitions = list(transitions)
        self.embedder = embedder
        self.key_fn = key_fn
        keys = [next_state_key(t.observation, t.action, t.next_observation) if include_next
                else key_fn(t.observation, t.action) for t in self.transitions]
        chunks = [embedder.embed(keys[s : s + batch_size]) for s in range(0, len(keys), batch_size)]
        self.matrix = np.vstack(chunks).astype(np.float32) if chunks else np.zeros((0, 0), np.float32)

    def __len__(self) -> int:
        return len(self.transitions)

    def search(
        self, query_state: str, query_action: str, k: int = 1, exclude: Exclude = None
    ) -> list[Retrieved]:
        """Top-``k`` records by cosine to the query key text, skipping excluded ids.

        Args:
            query_state: Current state text ``s_t`` (or observation).
            query_action: Candidate action ``a_t``.
            k: Number of results.
            exclude: A set of record ids, or ``(id, transition) -> bool``; excluded
                records are never returned.
        """
        if k <= 0 or not self.transitions:
            return []
        q = self.embedder.embed([self.key_fn(query_state, query_action)])[0]
        scores = self.matrix @ q
        if exclude is not None and not callable(exclude):
            ids = np.fromiter((i for i in exclude if 0 <= i < len(scores)), dtype=np.int64)
            scores = scores.copy()
            scores[ids] = -np.inf
        order = np.argsort(-scores, kind="stable")
        out: list[Retrieved] = []
        for idx in order:
            i = int(idx)
            if not np.isfinite(scores[i]):
                break
            if callable(exclude) and exclude(i, self.transitions[i]):
                continue
            out.append(Retrieved(transition=self.transitions[i], score=float(scores[i]), index=i))
            if len(out) == k:
                break
        return out

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the corpus (not the vectors) as indented JSON, atomically."""
        payload = _RAWMPayload(model_id=self.embedder.model_id, transitions=self.transitions)
        return save_json(path, RAWM_FORMAT, payload.model_dump(mode="json"))

    @classmethod
    def load(cls, path: str | os.PathLike[str], embedder: Embedder,
             key_fn: Callable[[str, str], str] = default_key) -> RAWMLibrary:
        """Rebuild from :meth:`save` output, re-embedding with ``embedder`` (use a cached one)."""
        data = validate_payload(_RAWMPayload, load_json(path, RAWM_FORMAT), path)
        return cls(data.transitions, embedder, key_fn)
