"""Closed-loop planning with a world model: Algorithm 1 of the paper, one step at a time.

Per step t (:func:`planning_step`):

1. draft a0 ~ π(s_t) (one policy call);
2-3. the world model predicts (ô, q) for a0 (it retrieves for a0 internally);
4. F_t = ô if the prediction passed the gate (``Foresight.visible``: q ≥ τ, τ None = always) else ∅;
5-6. if F_t ≠ ∅: a1 ~ π(s_t, F_t) (second policy call, the foresight line
   ``Foresight: if you take "a0", the world model predicts: ô`` appended); if F_t = ∅: a1 = a0,
   no second policy call;
7. if a1 ≠ a0: predict again for a1 (that prediction is not shown);
8. execute a1;
9-10. ``world_model.update(query(a1), prediction(a1), o_{t+1})`` (M_E gets (o_t, a1, o_{t+1}),
   M_S learns from the executed action's prediction).

Without a world model (setting ``none``) nothing is predicted or shown and each step makes
one policy call. The special action ``check valid actions`` lists the admissible actions
(at most :data:`MAX_VALID_ACTIONS_SHOWN`) as the observation: nothing is executed, nothing
predicted, memory is not updated. An agent
failure (unparsable reply) is recorded as a failed step that spends a turn: the
observation is ``Nothing happens.`` and nothing is executed.

ITP-I in planning is the registered world model ``itp-i-plan`` (:class:`ItpPlanning`): the
model picks k ∈ 0..5 and returns ``<Foresight>…</Foresight>``; a reply without the tag is a
failed (hence invisible) prediction, never a crash.
"""

from __future__ import annotations

import time
from typing import Any

import dspy
from pydantic import BaseModel, Field

from worldevolver.programs.agents import CHECK_VALID_ACTIONS, Agent, AgentDecision, AgentView, Turn, render_foresight
from worldevolver.programs.base import Foresight, Query, UpdateReport, WorldModelProgram, register_world_model
from worldevolver.programs.world_models import PromptedWorldModel
from worldevolver.signatures.adapters import PaperTemplateAdapter
from worldevolver.signatures.world_model import ItpForesight

# The two refusals the paper's environments print, plus ScienceWorld's parser refusals.
REJECTIONS = ("Nothing happens.", "No known action matches that input.", "Unknown action.", "Ambiguous request")
FAILED_STEP_OBSERVATION = "Nothing happens."
MAX_VALID_ACTIONS_SHOWN = 200  # ScienceWorld lists >1,000 action-object combinations


def valid_actions_observation(env: Any, limit: int = MAX_VALID_ACTIONS_SHOWN) -> str:
    """The observation of ``check valid actions``: the admissible actions, at most ``limit`` of them."""
    actions = env.admissible_actions()
    shown = ", ".join(actions[:limit])
    more = f" ... ({len(actions) - limit} more)" if len(actions) > limit else ""
    return f"Valid actions: {shown}{more}"


def is_rejection(observation: str) -> bool:
    """True when the simulator refused the action."""
    text = observation.strip()
    return any(text.startswith(r) for r in REJECTIONS)


class StepRecord(BaseModel):
    """One planning step (one JSON line of ``steps.jsonl``)."""

    task_id: str
    trial: int
    step: int
    observation: str = Field(description="o_t, what the agent saw before acting")
    draft_action: str
    final_action: str
    foresight_shown: str | None = None
    draft_prediction: str | None = None
    final_prediction: str | None = None
    confidence: float | None = None
    mean_logprob: float | None = None
    visible: bool = False
    exposed: bool = Field(False, description="foresight was shown to the agent (F_t non-empty)")
    action_changed: bool = False
    special: bool = Field(False, description="check valid actions: nothing executed or predicted")
    next_observation: str = ""
    score: float = 0.0
    won: bool = False
    done: bool = False
    admissible: bool = Field(False, description="the executed action was in the admissible list of s_t")
    rejected: bool = Field(False, description="the simulator answered Nothing happens / No known action")
    wm_invocations: int = 0
    wm_llm_calls: int = Field(0, description="world-model-side LLM calls: predictions plus update (g, critic)")
    agent_llm_calls: int = 0
    llm_calls: int = 0
    agent_prompt_tokens: int = 0
    agent_completion_tokens: int = 0
    wm_prompt_tokens: int = 0
    wm_completion_tokens: int = 0
    wm_peak_prompt_tokens: int = 0
    retrieval_ms: float = 0.0
    retrieval_calls: int = 0
    latency_s: float = 0.0
    failed: bool = False
    failure: str | None = None
    wm_failures: list[str] = Field(default_factory=list)
    update: UpdateReport | None = None


class EpisodeResult(BaseModel):
    """One trial of one task."""

    task_id: str
    task_type: str
    goal: str
    trial: int
    steps: int
    won: bool
    progress: float = Field(description="max score reached during the episode, in [0, 1]")
    final_score: float


def query_for(view: AgentView, action: str, trajectory_id: str, step: int) -> Query:
    """The world model's query for ``action`` in state ``view`` (history = executed turns, oldest first)."""
    history: list[tuple[str, str]] = []
    last = view.initial_observation
    for turn in view.turns:
        if turn.executed:
            history.append((last, turn.action))
            last = turn.observation
    return Query(goal=view.goal, observation=view.observation, action=action, history=history,
                 task_type=view.task_type, trajectory_id=trajectory_id, step=step)


def _count_agent(record: StepRecord, decision: AgentDecision) -> None:
    record.agent_llm_calls += decision.llm_calls
    record.agent_prompt_tokens += decision.prompt_tokens
    record.agent_completion_tokens += decision.completion_tokens


def _count_wm(record: StepRecord, foresight: Foresight) -> None:
    record.wm_invocations += 1
    record.wm_llm_calls += foresight.llm_calls
    record.wm_prompt_tokens += foresight.prompt_tokens
    record.wm_completion_tokens += foresight.completion_tokens
    record.wm_peak_prompt_tokens = max(record.wm_peak_prompt_tokens, foresight.prompt_tokens)
    if foresight.grounding.retrieval_ms or foresight.grounding.retrieved:
        record.retrieval_ms += foresight.grounding.retrieval_ms
        record.retrieval_calls += 1
    if foresight.failed and foresight.failure:
        record.wm_failures.append(foresight.failure)


def planning_step(env: Any, agent: Agent, world_model: WorldModelProgram | None, view: AgentView,
                  trajectory_id: str, trial: int, step: int) -> StepRecord:
    """Run one step of Algorithm 1 and append the executed turn to ``view.turns``."""
    start = time.perf_counter()
    observation = view.observation
    draft = agent.act(view)
    record = StepRecord(task_id=view.task_id, trial=trial, step=step, observation=observation,
                        draft_action=draft.action, final_action=draft.action)
    _count_agent(record, draft)
    if draft.failed:
        record.failed, record.failure = True, draft.failure
        record.next_observation = FAILED_STEP_OBSERVATION
        view.turns.append(Turn(action=draft.action or "(none)", observation=FAILED_STEP_OBSERVATION, executed=False))
        return _finish(record, start)
    if draft.action.lower() == CHECK_VALID_ACTIONS:
        record.special = True
        record.admissible = True
        record.next_observation = valid_actions_observation(env)
        view.turns.append(Turn(action=draft.action, observation=record.next_observation, rationale=draft.rationale,
                               executed=False))
        return _finish(record, start)

    decision, foresight_shown, final_foresight = draft, None, None
    if world_model is not None:
        draft_query = query_for(view, draft.action, trajectory_id, step)
        foresight = world_model(draft_query)
        _count_wm(record, foresight)
        record.draft_prediction = foresight.prediction
        record.confidence, record.mean_logprob, record.visible = (foresight.confidence, foresight.mean_logprob,
                                                                  foresight.visible)
        final_foresight, final_query = foresight, draft_query
        if foresight.visible and not foresight.failed and foresight.prediction.strip():
            foresight_shown = render_foresight(draft.action, foresight.prediction)
            record.exposed = True
            second = agent.act(view, foresight_shown)
            _count_agent(record, second)
            if second.failed:  # keep the draft when the second reply is unusable
                record.failure = f"second policy call: {second.failure}"
            else:
                decision = second
            if decision.action != draft.action:
                record.action_changed = True
            if record.action_changed and decision.action.lower() != CHECK_VALID_ACTIONS:
                final_query = query_for(view, decision.action, trajectory_id, step)
                final_foresight = world_model(final_query)
                _count_wm(record, final_foresight)
        record.final_prediction = final_foresight.prediction
    record.final_action = decision.action
    record.foresight_shown = foresight_shown

    if decision.action.lower() == CHECK_VALID_ACTIONS:
        record.special = True
        record.admissible = True
        record.next_observation = valid_actions_observation(env)
    else:
        admissible = env.admissible_actions()
        result = env.step(decision.action)
        record.admissible = result.action in admissible or decision.action in admissible
        record.next_observation = result.observation
        record.score, record.won, record.done = result.score, result.won, result.done
        record.rejected = is_rejection(result.observation)
        if world_model is not None and final_foresight is not None:
            report = world_model.update(final_query, final_foresight, result.observation)
            record.update = report
            record.wm_llm_calls += report.llm_calls
            record.wm_failures.extend(report.failures)
    view.turns.append(Turn(action=decision.action, observation=record.next_observation,
                           rationale=decision.rationale, foresight=foresight_shown, executed=not record.special))
    return _finish(record, start)


def _finish(record: StepRecord, start: float) -> StepRecord:
    record.llm_calls = record.agent_llm_calls + record.wm_llm_calls
    record.latency_s = time.perf_counter() - start
    return record


def run_episode(env: Any, task: str, agent: Agent, world_model: WorldModelProgram | None, *, trial: int = 0,
                max_steps: int = 30, on_step: Any = None) -> tuple[EpisodeResult, list[StepRecord]]:
    """Play one trial of ``task`` for at most ``max_steps`` agent steps.

    Args:
        on_step: optional callback receiving each :class:`StepRecord` as soon as it is made.
    """
    start = env.reset(task)
    agent.begin(env, start)
    view = AgentView(env=start.env, task_id=start.task_id, task_type=start.task_type, goal=start.goal,
                     initial_observation=start.observation)
    trajectory_id = f"{start.task_id}#{trial}"
    records: list[StepRecord] = []
    progress, score, won = 0.0, 0.0, False
    for step in range(max_steps):
        record = planning_step(env, agent, world_model, view, trajectory_id, trial, step)
        records.append(record)
        if on_step is not None:
            on_step(record)
        if not record.special and not record.failed:
            score = record.score
            progress = max(progress, record.score)
            won = won or record.won
        if record.done or won:
            break
    result = EpisodeResult(task_id=start.task_id, task_type=start.task_type, goal=start.goal, trial=trial,
                           steps=len(records), won=won, progress=1.0 if won else progress, final_score=score)
    return result, records


@register_world_model("itp-i-plan")
class ItpPlanning(PromptedWorldModel):
    """ITP-I for planning: the model chooses k ∈ 0..5 and returns a k-step imagined future in ``<Foresight>`` tags.

    Always uses the paper layout (the completion adapter has no ITP-I form). A missing tag
    makes the prediction failed and invisible.
    """

    signature = ItpForesight
    output_field = "foresight"

    def __init__(self, lm: Any = None, config: Any = None, **_: Any):
        super().__init__(lm, config)
        self.adapter = PaperTemplateAdapter()

    def _extra(self, pred: dspy.Prediction) -> dict[str, Any]:
        return {"horizon": pred.horizon}
