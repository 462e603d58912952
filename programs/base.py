"""The shared interface of every world-model program, its typed records, and the registry.

A world model is a ``dspy.Module`` with ``predict(query) -> Foresight`` (its
``forward``) and ``update(query, foresight, next_observation) -> UpdateReport``.
Memories are injected objects, so a caller can share, reset, save or load them.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar, Literal

import dspy
from pydantic import BaseModel, ConfigDict, Field

from worldevolver.lm.confidence import Confidence, field_confidence
from worldevolver.lm.replay import CorruptCacheError, ReplayMissError
from worldevolver.registry import Registry

Layout = Literal["paper", "completion", "chat", "json"]
# Errors that must stop a run instead of being recorded as a failed prediction.
FATAL_ERRORS: tuple[type[BaseException], ...] = (ReplayMissError, CorruptCacheError, KeyboardInterrupt)


class WorldModelConfig(BaseModel):
    """Hyperparameters of a world-model program (typed, never magic numbers).

    Attributes:
        env_name: environment name shown in prompts (``ALFWorld``, ``ScienceWorld``).
        k_episodic: k_ME, retrieved transitions per prediction (paper: 5).
        k_semantic: k_MS, mismatches per critic batch (paper: 1).
        tau: selective-foresight threshold; None disables gating (always visible).
        layout: prompt layout (``paper`` = the paper's templates, ``completion`` = base-model form).
        history_turns: h, how many past (observation, action) turns the world model sees (paper: 0).
        history_token_budget: approximate token cap of that history, oldest turns dropped first.
        rules_token_budget: approximate token cap of the rules block.
        retrieved_token_budget: approximate token cap of the retrieved block; lowest-ranked cards dropped first.
        card_state_words: keep only the first N words of each retrieved card's state (None: the full state,
            as in the paper). The next observation of a card is never cut.
        max_tokens: completion budget of one prediction.
        fallback_samples: when the backend returns no log-probs, q is the agreement (mean token F1) of this
            many predictions sampled at ``fallback_temperature`` with the greedy one (0 disables: q stays None).
    """

    model_config = ConfigDict(extra="forbid")

    env_name: str = "ALFWorld"
    k_episodic: int = Field(5, ge=0)
    k_semantic: int = Field(1, ge=1)
    tau: float | None = None
    layout: Layout = "paper"
    history_turns: int = Field(0, ge=0)
    history_token_budget: int = 600
    rules_token_budget: int = 400
    retrieved_token_budget: int = 1500
    card_state_words: int | None = Field(None, ge=0)
    max_tokens: int = 160
    fallback_samples: int = Field(2, ge=0)
    fallback_temperature: float = 0.7


class Query(BaseModel):
    """What a world model is asked: the state and a candidate action."""

    goal: str = ""
    observation: str
    action: str
    history: list[tuple[str, str]] = Field(default_factory=list, description="past (observation, action) turns")
    task_type: str = ""
    trajectory_id: str = ""
    step: int = 0


class Grounding(BaseModel):
    """The memory context that was shown with a prediction."""

    rule_keys: list[str] = Field(default_factory=list)
    retrieved: list[str] = Field(default_factory=list, description="provenance ids of the retrieved transitions")
    retrieved_next: list[str] = Field(default_factory=list, description="their next observations, top first")
    retrieval_ms: float = 0.0


class Foresight(BaseModel):
    """One prediction: text, confidence, visibility, grounding and cost."""

    method: str
    prediction: str
    confidence: float | None = None
    mean_logprob: float | None = None
    confidence_source: str = "unavailable"
    visible: bool = True
    grounding: Grounding = Field(default_factory=Grounding)
    llm_calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    failed: bool = False
    failure: str | None = None
    extra: dict[str, Any] = Field(default_factory=dict)


class UpdateReport(BaseModel):
    """What one memory update did and cost."""

    llm_calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    mismatch: bool | None = None
    critic_ran: bool = False
    rules_created: list[str] = Field(default_factory=list)
    failures: list[str] = Field(default_factory=list)


def confidence_of(prediction: dspy.Prediction, value: str) -> Confidence:
    """q over the prediction text, from the log-probs the adapter attached."""
    raw = prediction.get("logprobs") if hasattr(prediction, "get") else None
    return field_confidence(raw, value) if raw else Confidence.unavailable()


class WorldModelProgram(dspy.Module):
    """Base class: subclasses implement :meth:`_predict` and optionally :meth:`update`."""

    name: ClassVar[str] = ""
    uses_llm: ClassVar[bool] = True

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None):
        super().__init__()
        self.lm = lm
        self.config = config or WorldModelConfig()
        self.n_failures = 0

    def forward(self, query: Query) -> Foresight:
        """Predict the next observation for ``query`` (never raises for model errors)."""
        start = time.perf_counter()
        try:
            foresight = self._predict(query)
        except FATAL_ERRORS:
            raise
        except Exception as exc:  # any provider/parse error becomes a recorded failure
            self.n_failures += 1
            foresight = Foresight(method=self.name, prediction="", failed=True, visible=False,
                                  failure=f"{type(exc).__name__}: {exc}"[:500], llm_calls=1 if self.uses_llm else 0)
        foresight.latency_s = time.perf_counter() - start
        if not foresight.failed:
            foresight.visible = self.gate(foresight)
        return foresight

    predict = forward

    def gate(self, foresight: Foresight) -> bool:
        """Selective foresight: visible iff ℓ ≥ log τ (τ None: always visible)."""
        conf = Confidence(q=foresight.confidence, mean_logprob=foresight.mean_logprob, n_tokens=1,
                          source=foresight.confidence_source)  # type: ignore[arg-type]
        return conf.passes(self.config.tau)

    def _predict(self, query: Query) -> Foresight:
        raise NotImplementedError

    def update(self, query: Query, foresight: Foresight, next_observation: str) -> UpdateReport:
        """Learn from the realized next observation (no-op for memoryless programs)."""
        return UpdateReport()

    def reset(self) -> None:
        """Clear every memory this program owns."""


def _load_builtin_world_models() -> None:
    import worldevolver.programs.oracle  # noqa: F401
    import worldevolver.programs.planning  # noqa: F401  (itp-i-plan)
    import worldevolver.programs.world_models  # noqa: F401


WORLD_MODELS: Registry[type[WorldModelProgram]] = Registry("world model", _load_builtin_world_models)
register_world_model = WORLD_MODELS.register
list_world_models = WORLD_MODELS.names
world_model_class = WORLD_MODELS.get
