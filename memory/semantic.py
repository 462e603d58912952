"""Semantic memory M_S: mismatch-derived rules ranked by an evidence score.

Paper Sec. 3.2, "Semantic Memory". When a factorized prediction differs from the
factorized observation (``ẑ ≠ z``) the caller records a :class:`Mismatch`. Mismatches
accumulate into batches of ``k_ms`` (default 1); each full batch is handed to the
injected LLM critic, which returns :class:`RuleProposal` items ``(key, text)``.

Merge by key: a new key creates a rule with evidence 1.0. Re-emitting an existing key
keeps the first text, counts the re-emission and records the batch as extra sources;
its evidence is reset to 1.0 only if the rule was hidden (``e ≤ 0``). A hidden rule is
never rendered, so it can only return through a later critic emitting the same key.

Evidence update (the authors' implementation, a per-prompt reading of the paper's
``±1/|M_S|``): after each prediction, every rule that was *shown* in that prediction's
prompt gets ``+1/|shown|`` when the factorized prediction equals the factorized
observation (``ẑ = z``) and ``-1/|shown|`` otherwise; rules not shown are untouched.

Rendering keeps rules with ``e > 0`` ranked by evidence (desc), then recency
(``updated_step`` desc: the last step a rule was emitted or credited), then key, and adds the
rule lines that fit the token budget: one that does not fit is skipped and the next tried (the
authors' code; ``overflow="stop"`` ends the list there instead, as this project did before).
``order="stable"`` renders them in creation order without scores: the block then changes only when
a rule appears or hides, not with every credit, so a stable-first prompt reuses its KV cache.

Per step: :meth:`~SemanticMemory.render` (keeping the shown keys), then, with the real
observation, :meth:`~SemanticMemory.credit` and, when ``g(ô) ≠ g(o)``, :meth:`~SemanticMemory.add_mismatch`.

Critic failures (an exception, or a non-empty reply none of whose proposals has a valid
key and a non-empty text) leave the rules unchanged, consume the batch and are counted.
An empty reply is the critic's "no reusable rule" answer, not a failure.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from worldevolver.memory.store import load_json, save_json, validate_payload
from worldevolver.text import approx_tokens

SEMANTIC_FORMAT = "worldevolver.semantic"
RULES_HEADER = "## Frame Axioms and Persistence Rules"
MAX_SOURCES = 8
_KEY_RE = re.compile(r"^[a-z0-9_]+(\.[a-z0-9_]+)*$")
_KEY_SPACE_RE = re.compile(r"[\s\-]+")


class Mismatch(BaseModel):
    """A prediction that disagreed with the realized observation after factorization."""

    model_config = ConfigDict(frozen=True)

    state: str
    action: str
    prediction: str
    gold_next: str


class RuleProposal(BaseModel):
    """One rule emitted by the critic."""

    key: str
    text: str


Critic = Callable[[str, list[Mismatch]], list[RuleProposal]]
"""``critic(env_name, mismatches) -> proposals`` (an LLM program or a deterministic critic)."""


class Rule(BaseModel):
    """A persistent heuristic rule with its evidence score and history."""

    key: str
    text: str
    evidence: float = 1.0
    created_step: int = 0
    updated_step: int = 0
    n_support: int = 0
    n_contradict: int = 0
    n_emitted: int = 1
    source_mismatches: list[Mismatch] = Field(default_factory=list)

    @property
    def visible(self) -> bool:
        """Rules with ``e > 0`` are rendered; others are hidden."""
        return self.evidence > 0.0


class CriticOutcome(BaseModel):
    """What :meth:`SemanticMemory.add_mismatch` did."""

    ran: bool
    created: list[str] = Field(default_factory=list)
    updated: list[str] = Field(default_factory=list)
    error: str | None = None


class RenderedRules(BaseModel):
    """A rendered rule block and the keys it shows (needed for crediting)."""

    text: str
    keys: list[str]
    skipped: int = Field(0, description="visible rules left out by the token budget")


def normalize_key(raw: object) -> str:
    """Normalise a critic key: lowercase, whitespace/hyphens -> ``_``, dot-separated.

    Raises:
        ValueError: The key is empty or contains characters outside ``[a-z0-9_.]``.
    """
    if not isinstance(raw, str):
        raise ValueError(f"rule key must be a string, got {type(raw).__name__}")
    key = _KEY_SPACE_RE.sub("_", raw.strip().lower())
    key = re.sub(r"\.+", ".", key).strip(".")
    if not _KEY_RE.match(key):
        raise ValueError(f"invalid rule key {raw!r}")
    return key


def _normalize_proposals(proposals: list[RuleProposal]) -> list[RuleProposal]:
    """Normalise keys (:func:`normalize_key`) and collapse whitespace in texts.

    Proposals with an invalid key or an empty text are dropped. An empty list is a valid
    answer (the paper's critic outputs ``[]`` when a batch shows no reusable rule).

    Raises:
        ValueError: ``proposals`` is non-empty but none of them is usable.
    """
    usable: list[RuleProposal] = []
    for prop in proposals:
        text = " ".join(prop.text.split())
        if not text:
            continue
        try:
            usable.append(RuleProposal(key=normalize_key(prop.key), text=text))
        except ValueError:
            continue
    if proposals and not usable:
        raise ValueError("critic produced no valid rule")
    return usable


class _SemanticPayload(BaseModel):
    env: str
    k_ms: int
    clock: int
    rules: list[Rule]
    pending: list[Mismatch]
    n_critic_calls: int
    n_critic_failures: int


class SemanticMemory:
    """Evidence-scored rule store fed by an injected critic.

    Args:
        critic: ``critic(env, mismatches) -> list[RuleProposal]``; ``None`` disables revision.
        env: Environment name passed to the critic.
        k_ms: Mismatches per critic batch.
        token_budget: Default token budget of :meth:`render` (``None`` = unlimited).
        count_tokens: Token counter; defaults to :func:`approx_tokens`.
    """

    def __init__(self, critic: Critic | None = None, env: str = "", k_ms: int = 1, token_budget: int | None = None,
                 count_tokens: Callable[[str], int] = approx_tokens) -> None:
        if k_ms < 1:
            raise ValueError("k_ms must be >= 1")
        self.critic = critic
        self.env = env
        self.k_ms = k_ms
        self.token_budget = token_budget
        self.count_tokens = count_tokens
        self.clock = 0
        self.n_critic_calls = 0
        self.n_critic_failures = 0
        self._rules: dict[str, Rule] = {}
        self._pending: list[Mismatch] = []

    def __len__(self) -> int:
        return len(self._rules)

    @property
    def rules(self) -> list[Rule]:
        """All rules (visible and hidden), in creation order (copies)."""
        return [r.model_copy(deep=True) for r in self._rules.values()]

    @property
    def pending(self) -> list[Mismatch]:
        """Mismatches waiting for a full batch."""
        return list(self._pending)

    def get(self, key: str) -> Rule | None:
        """A copy of the rule stored under ``key``, if any."""
        rule = self._rules.get(key)
        return rule.model_copy(deep=True) if rule else None

    def _tick(self, step: int | None) -> int:
        now = self.clock if step is None else step
        self.clock = max(self.clock, now) + 1
        return now

    def add_mismatch(self, mismatch: Mismatch, step: int | None = None) -> CriticOutcome:
        """Queue a mismatch; run the critic when ``k_ms`` are pending.

        Args:
            mismatch: The failure case.
            step: Caller's step clock (defaults to the memory's internal counter).

        Returns:
            Whether the critic ran and which rule keys it created or re-emitted.
        """
        now = self._tick(step)
        self._pending.append(mismatch)
        if len(self._pending) < self.k_ms:
            return CriticOutcome(ran=False)
        return self._revise(now)

    def _revise(self, now: int) -> CriticOutcome:
        batch, self._pending = self._pending, []
        self.n_critic_calls += 1
        if self.critic is None:
            return self._fail("no critic configured")
        try:
            proposals = _normalize_proposals(self.critic(self.env, list(batch)))
        except Exception as exc:  # noqa: BLE001 - any critic failure must leave memory intact
            return self._fail(f"{type(exc).__name__}: {exc}")
        outcome = CriticOutcome(ran=True)
        for prop in proposals:
            rule = self._rules.get(prop.key)
            if rule is None:
                self._rules[prop.key] = Rule(
                    key=prop.key, text=prop.text, created_step=now, updated_step=now,
                    source_mismatches=batch[-MAX_SOURCES:],
                )
                if prop.key not in outcome.created:
                    outcome.created.append(prop.key)
                continue
            if prop.key in outcome.created or prop.key in outcome.updated:
                continue
            rule.n_emitted += 1
            rule.updated_step = now
            if rule.evidence <= 0.0:
                rule.evidence = 1.0
            rule.source_mismatches = (rule.source_mismatches + batch)[-MAX_SOURCES:]
            outcome.updated.append(prop.key)
        return outcome

    def _fail(self, error: str) -> CriticOutcome:
        self.n_critic_failures += 1
        return CriticOutcome(ran=True, error=error)

    def credit(self, shown_keys: Sequence[str], matched: bool, step: int | None = None) -> int:
        """Update the evidence of the rules shown in one prediction's prompt.

        Each shown rule gets ``+1/|shown|`` if ``matched`` (``ẑ = z``) else ``-1/|shown|``.
        Unknown keys are ignored.

        Returns:
            The number of rules credited.
        """
        keys = list(dict.fromkeys(shown_keys))
        if not keys:
            return 0
        now = self._tick(step)
        delta = (1.0 if matched else -1.0) / len(keys)
        n = 0
        for key in keys:
            rule = self._rules.get(key)
            if rule is None:
                continue
            rule.evidence += delta
            rule.updated_step = now
            if matched:
                rule.n_support += 1
            else:
                rule.n_contradict += 1
            n += 1
        return n

    def ranked(self) -> list[Rule]:
        """Visible rules (``e > 0``) by evidence desc, updated_step desc, key."""
        visible = [r for r in self._rules.values() if r.visible]
        return sorted(visible, key=lambda r: (-r.evidence, -r.updated_step, r.key))

    def render(self, token_budget: int | None = None, overflow: str = "skip",
               order: str = "ranked") -> RenderedRules:
        """Render the ``## Frame Axioms and Persistence Rules`` block (``text=''`` when nothing is shown).

        Rule lines are added in rank order (``order="stable"``: creation order, no scores) while they
        fit the budget (header included); a line that does not fit is skipped (``overflow="stop"``: it
        ends the list). ``skipped`` counts those left out.
        """
        if order not in ("ranked", "stable"):
            raise ValueError(f"order must be ranked or stable, got {order!r}")
        budget = self.token_budget if token_budget is None else token_budget
        used, lines, keys = self.count_tokens(RULES_HEADER), [], []
        rules = self.ranked() if order == "ranked" else [r for r in self._rules.values() if r.visible]
        for index, rule in enumerate(rules):
            score = f" (evidence {rule.evidence:.2f})" if order == "ranked" else ""
            line = f"Rule {len(keys) + 1}: {rule.text}{score}"
            cost = self.count_tokens(line)
            if budget is not None and used + cost > budget:
                if overflow == "stop":
                    return self._block(lines, keys, len(rules) - index)
                continue
            used += cost
            lines.append(line)
            keys.append(rule.key)
        return self._block(lines, keys, len(rules) - len(keys))

    @staticmethod
    def _block(lines: list[str], keys: list[str], skipped: int) -> RenderedRules:
        text = "\n".join([RULES_HEADER, *lines]) if lines else ""
        return RenderedRules(text=text, keys=keys, skipped=skipped)

    def clear(self) -> None:
        """Drop all rules, pending mismatches and counters."""
        self.__init__(self.critic, self.env, self.k_ms, self.token_budget, self.count_tokens)  # type: ignore[misc]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write rules, pending batch and counters to indented JSON, atomically."""
        payload = _SemanticPayload(
            env=self.env, k_ms=self.k_ms, clock=self.clock, rules=list(self._rules.values()),
            pending=self._pending, n_critic_calls=self.n_critic_calls,
            n_critic_failures=self.n_critic_failures,
        )
        return save_json(path, SEMANTIC_FORMAT, payload.model_dump(mode="json"))

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        critic: Critic | None = None,
        token_budget: int | None = None,
        count_tokens: Callable[[str], int] = approx_tokens,
    ) -> SemanticMemory:
        """Rebuild a memory from a file written by :meth:`save`; the critic is re-injected."""
        data = validate_payload(_SemanticPayload, load_json(path, SEMANTIC_FORMAT), path)
        mem = cls(critic, data.env, data.k_ms, token_budget, count_tokens)
        mem.clock = data.clock
        mem.n_critic_calls = data.n_critic_calls
        mem.n_critic_failures = data.n_critic_failures
        mem._rules = {r.key: r for r in data.rules}
        mem._pending = list(data.pending)
        return mem
