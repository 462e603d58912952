"""Every world-model program of the paper, plus two floors/variants, registered by name.

=================  ==========================================================
name               what grounds the prediction
=================  ==========================================================
``zero-shot``      nothing (task goal, current observation, action)
``episodic``       top-k_ME past transitions by action-token Jaccard (w/o M_S)
``semantic``       preservation rules with evidence > 0 (w/o M_E)
``worldevolver``   both, with selective foresight (visible iff q ≥ τ)
``rawm-phi``       top-1 transition of a fixed library by cosine of (state, action)
``itp-i``          nothing; ITP-I's imagination prompt, horizon fixed to 1
``retrieval-copy`` no LLM: the next observation of the top-1 episodic match
=================  ==========================================================

Card order in the completion layout: lowest-ranked first, best match last
(closest to the query). Cards beyond ``retrieved_token_budget`` (approximate
tokens) are dropped lowest-ranked first; history beyond ``history_token_budget``
is dropped oldest first.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, ClassVar

import dspy

from worldevolver.lm.calls import usage_of, warn_no_logprobs
from worldevolver.lm.confidence import agreement_confidence
from worldevolver.memory.episodic import EpisodicMemory, Provenance, Retrieved, Transition
from worldevolver.memory.factorizers import Factorizer, factorizer_for
from worldevolver.memory.semantic import Mismatch, SemanticMemory, approx_tokens
from worldevolver.programs.base import (
    Foresight,
    Grounding,
    Query,
    UpdateReport,
    WorldModelConfig,
    WorldModelProgram,
    confidence_of,
    register_world_model,
)
from worldevolver.signatures.adapters import get_adapter
from worldevolver.signatures.world_model import (
    EpisodicWorldModel,
    ItpWorldModel,
    RawmWorldModel,
    SemanticWorldModel,
    WorldEvolverWorldModel,
    ZeroShotWorldModel,
)


def render_history(history: list[tuple[str, str]], turns: int, budget: int) -> str:
    """The last ``turns`` (observation, action) pairs, oldest dropped first to fit ``budget``."""
    if turns <= 0 or not history:
        return ""
    chosen: list[str] = []
    used = 0
    for observation, action in reversed(history[-turns:]):
        line = f"Observation: {observation}\nAction: {action}"
        cost = approx_tokens(line)
        if chosen and used + cost > budget:
            break
        chosen.append(line)
        used += cost
    return "\n".join(reversed(chosen))


def trim_words(text: str, words: int | None) -> str:
    """The first ``words`` words of ``text`` (with "…" when cut); None keeps it whole."""
    if words is None:
        return text
    parts = text.split()
    return text if len(parts) <= words else " ".join(parts[:words]) + " …"


def fit_cards(cards: list[tuple[str, str, str]], budget: int) -> list[tuple[str, str, str]]:
    """Keep the best-ranked cards (input order) whose total approximate size fits ``budget``."""
    kept: list[tuple[str, str, str]] = []
    used = 0
    for card in cards:
        cost = approx_tokens(" ".join(card))
        if kept and used + cost > budget:
            break
        kept.append(card)
        used += cost
    return kept


def render_retrieved(cards: list[tuple[str, str, str]], layout: str) -> str:
    """The retrieved block in the given layout (``paper``: the figure's cards; else completion cards)."""
    from worldevolver.memory.episodic import render_cards

    if not cards:
        return ""
    if layout == "completion":
        return "\n\n".join(f"Current state: {s}\nAction: {a}\nNext state: {o}" for s, a, o in reversed(cards))
    return render_cards(cards)


class PromptedWorldModel(WorldModelProgram):
    """A world model that asks an LLM through one signature (subclasses choose it and the grounding)."""

    signature: ClassVar[type[dspy.Signature]] = ZeroShotWorldModel
    output_field: ClassVar[str] = "next_observation"

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None):
        super().__init__(lm, config)
        self.predictor = dspy.Predict(self.signature)
        self.adapter = get_adapter(self.config.layout)

    def _grounding(self, query: Query) -> tuple[dict[str, str], Grounding]:
        return {}, Grounding()

    def build_inputs(self, query: Query) -> tuple[dict[str, str], Grounding]:
        """The signature inputs for ``query`` and the grounding they show."""
        blocks, grounding = self._grounding(query)
        fields = self.signature.input_fields
        values = {
            "env_name": self.config.env_name,
            "task_goal": query.goal,
            "observation": query.observation,
            "action": query.action,
            "history": render_history(query.history, self.config.history_turns, self.config.history_token_budget),
            **blocks,
        }
        return {name: values.get(name, "") for name in fields}, grounding

    def _predict(self, query: Query) -> Foresight:
        inputs, grounding = self.build_inputs(query)
        with dspy.context(lm=self.lm, adapter=self.adapter):
            pred = self.predictor(**inputs, config={"logprobs": True, "max_tokens": self.config.max_tokens})
        text = getattr(pred, self.output_field) or ""
        conf = confidence_of(pred, text)
        prompt_tokens, completion_tokens = usage_of(self.lm)
        calls = 1
        if conf.q is None and text.strip() and self.config.fallback_samples > 0:
            conf, extra_calls, extra_tokens = self._agreement(inputs, text)
            calls += extra_calls
            prompt_tokens, completion_tokens = prompt_tokens + extra_tokens[0], completion_tokens + extra_tokens[1]
        return Foresight(method=self.name, prediction=text, confidence=conf.q, mean_logprob=conf.mean_logprob,
                         confidence_source=conf.source, grounding=grounding, llm_calls=calls,
                         prompt_tokens=prompt_tokens, completion_tokens=completion_tokens, extra=self._extra(pred))

    def _agreement(self, inputs: dict[str, str], text: str):
        """Fallback confidence without log-probs: agreement of sampled predictions (announced once)."""
        warn_no_logprobs(str(getattr(self.lm, "model", "the backend")))
        samples, prompt, completion = [], 0, 0
        for i in range(self.config.fallback_samples):
            with dspy.context(lm=self.lm, adapter=self.adapter):
                sample = self.predictor(**inputs, config={"temperature": self.config.fallback_temperature,
                                                          "seed": 1000 + i, "max_tokens": self.config.max_tokens})
            samples.append(getattr(sample, self.output_field) or "")
            p, c = usage_of(self.lm)
            prompt, completion = prompt + p, completion + c
        return agreement_confidence(text, samples), len(samples), (prompt, completion)

    def _extra(self, pred: dspy.Prediction) -> dict[str, Any]:
        """Signature-specific outputs kept with the prediction (none by default)."""
        return {}


@register_world_model("zero-shot")
class ZeroShot(PromptedWorldModel):
    """The Zero-Shot baseline: no memory."""

    signature = ZeroShotWorldModel


@register_world_model("itp-i")
class ImagineThenPlan(PromptedWorldModel):
    """ITP-I with the horizon fixed to one step, so every method shares the next-observation target."""

    signature = ItpWorldModel


class EpisodicMixin:
    """Retrieval from an injected :class:`EpisodicMemory` and appending after execution."""

    episodic: EpisodicMemory
    config: WorldModelConfig

    def retrieve(self, query: Query) -> tuple[str, Grounding]:
        start = time.perf_counter()
        hits: list[Retrieved] = self.episodic.retrieve(query.action, self.config.k_episodic)
        ms = (time.perf_counter() - start) * 1000.0
        cards = fit_cards([(trim_words(h.transition.observation, self.config.card_state_words), h.transition.action,
                            h.transition.next_observation) for h in hits], self.config.retrieved_token_budget)
        kept = hits[: len(cards)]
        grounding = Grounding(
            retrieved=[f"{h.transition.provenance.trajectory_id}:{h.transition.provenance.step}" for h in kept],
            retrieved_next=[h.transition.next_observation for h in kept], retrieval_ms=ms)
        return render_retrieved(cards, self.config.layout), grounding

    def remember(self, query: Query, next_observation: str) -> None:
        self.episodic.add(Transition(observation=query.observation, action=query.action,
                                     next_observation=next_observation, goal=query.goal, task_type=query.task_type,
                                     provenance=Provenance(trajectory_id=query.trajectory_id, step=query.step,
                                                           source="executed")))


class SemanticMixin:
    """Rules from an injected :class:`SemanticMemory`, credited and revised from factorized mismatches."""

    semantic: SemanticMemory
    factorizer: Factorizer
    config: WorldModelConfig
    lm: Any

    def rules_block(self) -> tuple[str, list[str]]:
        rendered = self.semantic.render(token_budget=self.config.rules_token_budget)
        return rendered.text, list(rendered.keys)

    def learn_rules(self, query: Query, foresight: Foresight, next_observation: str, report: UpdateReport) -> None:
        """Credit the shown rules (±1/|shown|) and queue a mismatch for the critic when ẑ ≠ z."""
        if foresight.failed:
            report.failures.append("prediction failed; semantic memory left unchanged")
            return
        meters = [getattr(self.factorizer, "fn", None), self.semantic.critic]
        before = [_usage(m) for m in meters]
        calls_before = _calls_of(self.factorizer)
        matched = self.factorizer.factorize(foresight.prediction) == self.factorizer.factorize(next_observation)
        report.llm_calls += _calls_of(self.factorizer) - calls_before
        report.mismatch = not matched
        self.semantic.credit(foresight.grounding.rule_keys, matched, step=query.step)
        if not matched:
            critic_calls = self.semantic.n_critic_calls
            outcome = self.semantic.add_mismatch(Mismatch(state=query.observation, action=query.action,
                                                          prediction=foresight.prediction,
                                                          gold_next=next_observation))
            report.critic_ran = outcome.ran
            report.rules_created = list(outcome.created)
            if outcome.error:
                report.failures.append(f"critic: {outcome.error}")
            if getattr(self.semantic.critic, "uses_llm", False):
                report.llm_calls += self.semantic.n_critic_calls - critic_calls
        for meter, (prompt, completion) in zip(meters, before, strict=True):
            now = _usage(meter)
            report.prompt_tokens += now[0] - prompt
            report.completion_tokens += now[1] - completion


def _usage(meter: Any) -> tuple[int, int]:
    """(prompt, completion) tokens an LLM-backed factorizer or critic has used so far."""
    return int(getattr(meter, "prompt_tokens", 0) or 0), int(getattr(meter, "completion_tokens", 0) or 0)


def _calls_of(factorizer: Any) -> int:
    stats = getattr(factorizer, "stats", None)
    return int(getattr(stats, "calls", 0) or 0)


def default_factorizer(config: WorldModelConfig) -> Factorizer:
    """The deterministic template parser of the configured environment."""
    return factorizer_for(config.env_name)


@register_world_model("episodic")
class EpisodicWorldModelProgram(EpisodicMixin, PromptedWorldModel):
    """WorldEvolver without semantic memory (w/o M_S)."""

    signature = EpisodicWorldModel

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None,
                 episodic: EpisodicMemory | None = None):
        super().__init__(lm, config)
        self.episodic = episodic if episodic is not None else EpisodicMemory()

    def _grounding(self, query: Query) -> tuple[dict[str, str], Grounding]:
        block, grounding = self.retrieve(query)
        return {"retrieved": block}, grounding

    def update(self, query: Query, foresight: Foresight, next_observation: str) -> UpdateReport:
        self.remember(query, next_observation)
        return UpdateReport()

    def reset(self) -> None:
        self.episodic.clear()


@register_world_model("semantic")
class SemanticWorldModelProgram(SemanticMixin, PromptedWorldModel):
    """WorldEvolver without episodic memory (w/o M_E)."""

    signature = SemanticWorldModel

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None,
                 semantic: SemanticMemory | None = None, factorizer: Factorizer | None = None,
                 critic: Callable | None = None):
        super().__init__(lm, config)
        self.factorizer = factorizer or default_factorizer(self.config)
        self.semantic = semantic if semantic is not None else SemanticMemory(
            critic=critic, env=self.config.env_name, k_ms=self.config.k_semantic)

    def _grounding(self, query: Query) -> tuple[dict[str, str], Grounding]:
        block, keys = self.rules_block()
        return {"rules": block}, Grounding(rule_keys=keys)

    def update(self, query: Query, foresight: Foresight, next_observation: str) -> UpdateReport:
        start = time.perf_counter()
        report = UpdateReport()
        self.learn_rules(query, foresight, next_observation, report)
        report.latency_s = time.perf_counter() - start
        return report

    def reset(self) -> None:
        self.semantic.clear()


@register_world_model("worldevolver")
class WorldEvolver(EpisodicMixin, SemanticMixin, PromptedWorldModel):
    """Episodic and semantic memory with selective foresight (the paper's full method)."""

    signature = WorldEvolverWorldModel

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None,
                 episodic: EpisodicMemory | None = None, semantic: SemanticMemory | None = None,
                 factorizer: Factorizer | None = None, critic: Callable | None = None):
        super().__init__(lm, config)
        self.episodic = episodic if episodic is not None else EpisodicMemory()
        self.factorizer = factorizer or default_factorizer(self.config)
        self.semantic = semantic if semantic is not None else SemanticMemory(
            critic=critic, env=self.config.env_name, k_ms=self.config.k_semantic)

    def _grounding(self, query: Query) -> tuple[dict[str, str], Grounding]:
        rules, keys = self.rules_block()
        retrieved, grounding = self.retrieve(query)
        grounding.rule_keys = keys
        return {"rules": rules, "retrieved": retrieved}, grounding

    def update(self, query: Query, foresight: Foresight, next_observation: str) -> UpdateReport:
        start = time.perf_counter()
        report = UpdateReport()
        self.remember(query, next_observation)
        self.learn_rules(query, foresight, next_observation, report)
        report.latency_s = time.perf_counter() - start
        return report

    def reset(self) -> None:
        self.episodic.clear()
        self.semantic.clear()


@register_world_model("rawm-phi")
class RawmPhi(PromptedWorldModel):
    """RAWM-φ: top-k (default 1) cosine retrieval of (state, action) from a fixed library.

    ``library`` is a :class:`~worldevolver.memory.rawm_library.RAWMLibrary`; ``exclude``
    maps a query to the library ids it must not see (the query's own transition and
    everything after it in its own trajectory; see :func:`exclude_own_future`).
    """

    signature = RawmWorldModel

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None, library: Any = None,
                 k: int = 1, exclude: Callable[[Query], Any] | None = None):
        super().__init__(lm, config)
        if library is None:
            raise ValueError("rawm-phi needs a library (a RAWMLibrary built from a transition file)")
        self.library = library
        self.k = k
        self.exclude = exclude or exclude_own_future

    def _grounding(self, query: Query) -> tuple[dict[str, str], Grounding]:
        start = time.perf_counter()
        hits = self.library.search(query.observation, query.action, k=self.k, exclude=self.exclude(query))
        ms = (time.perf_counter() - start) * 1000.0
        cards = [(h.transition.observation, h.transition.action, h.transition.next_observation) for h in hits]
        grounding = Grounding(
            retrieved=[f"{h.transition.provenance.trajectory_id}:{h.transition.provenance.step}" for h in hits],
            retrieved_next=[h.transition.next_observation for h in hits], retrieval_ms=ms)
        return {"retrieved": render_retrieved(cards, self.config.layout)}, grounding


def exclude_own_future(query: Query) -> Callable[[int, Transition], bool]:
    """Exclude the query's own transition and every later one of its trajectory."""

    def excluded(_: int, t: Transition) -> bool:
        return t.provenance.trajectory_id == query.trajectory_id and t.provenance.step >= query.step

    return excluded


@register_world_model("retrieval-copy")
class RetrievalCopy(EpisodicMixin, WorldModelProgram):
    """No LLM: returns the next observation of the top-1 episodic match (a floor for what the LLM adds)."""

    uses_llm = False

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None,
                 episodic: EpisodicMemory | None = None):
        super().__init__(lm, config)
        self.episodic = episodic if episodic is not None else EpisodicMemory()

    def _predict(self, query: Query) -> Foresight:
        _, grounding = self.retrieve(query)
        text = grounding.retrieved_next[0] if grounding.retrieved_next else ""
        return Foresight(method=self.name, prediction=text, grounding=grounding, llm_calls=0,
                         failed=not text, failure=None if text else "no episodic match")

    def update(self, query: Query, foresight: Foresight, next_observation: str) -> UpdateReport:
        self.remember(query, next_observation)
        return UpdateReport()

    def reset(self) -> None:
        self.episodic.clear()


@register_world_model("worldevolver-memo")
class WorldEvolverMemo(WorldEvolver):
    """WorldEvolver that answers from episodic memory, with no LLM call, when memory is decisive.

    Fires when, among the top-k_ME retrieved transitions, at least ``min_agree`` (default 2)
    have exactly the query's normalised action, all of those agree on the normalised next
    observation, and no visible rule ``<verb>.no_effect`` contradicts a memorised reply that
    is not itself a no-effect reply. The answer is that observation with confidence
    q = n / (n + 1) (rule of succession over the n agreeing records). Otherwise it calls
    the world model exactly like ``worldevolver``. Updates are identical.
    """

    min_agree: ClassVar[int] = 2

    def _predict(self, query: Query) -> Foresight:
        from worldevolver.text import normalize

        start = time.perf_counter()
        hits = self.episodic.retrieve(query.action, self.config.k_episodic)
        ms = (time.perf_counter() - start) * 1000.0
        action = normalize(query.action)
        same = [h for h in hits if normalize(h.transition.action) == action]
        answers = {normalize(h.transition.next_observation) for h in same}
        if len(same) >= self.min_agree and len(answers) == 1 and not self._contradicted(query, same[0]):
            n = len(same)
            q = n / (n + 1)
            grounding = Grounding(
                retrieved=[f"{h.transition.provenance.trajectory_id}:{h.transition.provenance.step}" for h in same],
                retrieved_next=[h.transition.next_observation for h in same], retrieval_ms=ms)
            import math

            return Foresight(method=self.name, prediction=same[0].transition.next_observation, confidence=q,
                             mean_logprob=math.log(q), confidence_source="agreement", grounding=grounding,
                             llm_calls=0, extra={"answered_from_memory": True, "n_agree": n})
        foresight = super()._predict(query)
        foresight.extra["answered_from_memory"] = False
        return foresight

    def _contradicted(self, query: Query, hit: Retrieved) -> bool:
        verb = (query.action.split() or [""])[0].lower()
        rule = self.semantic.get(f"{verb}.no_effect")
        if rule is None or not rule.visible:
            return False
        result = [t for t in self.factorizer.factorize(hit.transition.next_observation)
                  if t.subject == "action" and t.relation == "result"]
        return not result
