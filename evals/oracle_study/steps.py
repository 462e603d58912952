"""The oracle study (the paper's Figure 2): does foresight change a fixed agent's next action?

Protocol, per step t of each trajectory of a transition file (file order, the first ``limit``
steps), for each world model of ``world_models``:

1. the agent sees the goal (the loader's ``task``), the first observation and the teacher's
   prefix ``(a_0, o_1, ..., a_{t-1}, o_t)`` as executed turns, and drafts a0 (one policy call;
   the draft is drawn once per step and shared by every world model of the run, so the
   comparison is paired);
2. the world model predicts the next observation for a0 in the environment's canonical command form
   (what the simulator executes; ALFWorld's ``put X in/on Y`` is asked as ``move X to Y``, so the
   noisy oracle never "corrupts" into the same command) (``none``: nothing); ``oracle`` replays
   the teacher's prefix in a second simulator and steps a0 (the real reply), ``noisy-oracle``
   corrupts it as documented in :mod:`worldevolver.programs.oracle`; the shadow simulator is built
   as the transition set was (the spec's ``builder_kwargs``), and the oracle's task is the record's
   ``task_id``;
3. if the prediction passes the gate (``visible``; τ: ``--tau``, else the paper's τ for the gated
   methods unless ``--foresight always``, else always), the agent revises (second policy call,
   :meth:`~worldevolver.programs.agents.Agent.revise`), else a1 = a0;
4. a1 and a0 are scored against the teacher's a_t: normalised exact match after the environment's
   canonical command form (:attr:`~worldevolver.evals.envs.spec.EnvSpec.canonical_action`; strict
   string equality is kept too);
5. memory world models evolve along the *teacher's* transitions: the world model predicts for
   a_t (the draft's prediction when a0 = a_t; else one more call, never shown) and is updated with
   the real o_{t+1} of the file, as in ``predict``. Nothing is executed: the next step starts from
   the teacher's prefix again, so Algorithm 1's step 7 (re-predicting a changed action) is skipped.

Files: ``DIR/<world model>/`` is one resumable run (:class:`~worldevolver.evals.runs.folder.RunDir`:
``steps.jsonl`` of :class:`OracleStepRecord`, checkpoint after every step, its ``summary.json``);
``DIR/summary.json`` (:class:`~worldevolver.evals.oracle_study.metrics.OracleStudySummary`) holds
``action_accuracy`` per world model, and ``DIR/oracle_study.png`` the bar chart.
"""

from __future__ import annotations

import time
from typing import Any

from pydantic import BaseModel, Field

from worldevolver.evals.datasets.word2world import Trajectory, TransitionStep
from worldevolver.evals.envs.spec import EnvSpec
from worldevolver.lm.usage import Usage
from worldevolver.programs.agents import CHECK_VALID_ACTIONS, AgentDecision, AgentView, Turn
from worldevolver.programs.base import Foresight, Query, UpdateReport
from worldevolver.programs.oracle import OracleWorldModel
from worldevolver.text import normalize, same_command

STEPS = "steps.jsonl"


class OracleStepRecord(BaseModel):
    """One step of one world model's cell (one JSON line of ``<world model>/steps.jsonl``)."""

    index: int = Field(description="position in the file's step order")
    trajectory_id: str
    task_id: str = ""
    step: int
    task_type: str = ""
    world_model: str
    teacher_action: str
    draft_action: str
    final_action: str
    draft_correct: bool = Field(description="a0 matches the teacher's action (canonical normalised form)")
    final_correct: bool = Field(description="a1 matches the teacher's action (canonical normalised form)")
    final_strict: bool = Field(description="a1 equals the teacher's action (whitespace and case only)")
    prediction: str | None = Field(None, description="the foresight for a0 (None: no world model or none asked)")
    confidence: float | None = None
    visible: bool = False
    exposed: bool = Field(False, description="the foresight was shown to the agent")
    action_changed: bool = False
    corrupted: bool | None = Field(None, description="noisy-oracle: this foresight was corrupted")
    off_plan: str | None = Field(None, description="the kind of off-plan teacher action the file marks here "
                                                   "(typo, absent object, go-and-back, ...), None: on-plan")
    prediction_matches_teacher_reply: bool | None = Field(
        None, description="when a0 = a_t: the foresight equals the file's o_{t+1} (for the oracle: a replay check)")
    agent_usage: Usage = Field(default_factory=Usage)
    wm_usage: Usage = Field(default_factory=Usage, description="predictions of this step (update: ``update``)")
    update: UpdateReport | None = None
    failed: bool = Field(False, description="the draft policy call failed (the step scores wrong)")
    failure: str | None = None
    wm_failures: list[str] = Field(default_factory=list)
    latency_s: float = 0.0


def off_plan_kind(trajectory: Trajectory, step: int) -> str | None:
    """The kind of off-plan action the file marks at ``step`` of ``trajectory`` (None: the teacher's plan)."""
    marks = trajectory.extra.get("off_plan") or []
    return next((str(m.get("kind") or "off_plan") for m in marks if isinstance(m, dict) and m.get("step") == step),
                None)


def study_steps(trajectories: list[Trajectory], limit: int | None) -> list[tuple[Trajectory, TransitionStep]]:
    """The steps of the study, in file order, the first ``limit``."""
    steps = [(t, s) for t in trajectories for s in t.steps()]
    return steps[:limit] if limit else steps


def view_of(spec: EnvSpec, trajectory: Trajectory, step: TransitionStep) -> AgentView:
    """The agent's state s_t: goal, first observation and the teacher's prefix as executed turns."""
    nexts = [h.observation for h in step.history[1:]] + [step.observation] if step.history else []
    turns = [Turn(action=h.action, observation=o) for h, o in zip(step.history, nexts, strict=True)]
    return AgentView(env=spec.key, task_id=str(trajectory.extra.get("task_id", "")), task_type=step.task_type,
                     goal=step.goal, initial_observation=trajectory.initial_observation, turns=turns)


def same_action(spec: EnvSpec, a: str, b: str) -> bool:
    """Normalised exact match of two commands in the environment's canonical form."""
    return same_command(a, b, spec.canonical_action)


def query_of(step: TransitionStep, action: str, trajectory_id: str) -> Query:
    return Query(goal=step.goal, observation=step.observation, action=action, task_type=step.task_type,
                 history=[(h.observation, h.action) for h in step.history], trajectory_id=trajectory_id,
                 step=step.step)


def study_step(spec: EnvSpec, agent: Any, world_model: Any, name: str, index: int, trajectory: Trajectory,
               step: TransitionStep, draft: AgentDecision) -> OracleStepRecord:
    """Steps 2-5 of the protocol (module docstring) for one world model, given the shared draft."""
    start = time.perf_counter()
    task_id = str(trajectory.extra.get("task_id", ""))
    # The oracles read the task from the query's trajectory id up to '#'; the others keep the record id,
    # which is what RAWM-φ's library excludes from the current step on.
    qid = f"{task_id}#{trajectory.id}" if isinstance(world_model, OracleWorldModel) else trajectory.id
    fields: dict[str, Any] = {}
    predictions: list[Foresight] = []
    decisions = [draft]
    final = draft
    foresight: Foresight | None = None
    if world_model is not None and not draft.failed and draft.action.lower() != CHECK_VALID_ACTIONS:
        foresight = world_model(query_of(step, spec.canonical_action(draft.action), qid))
        predictions.append(foresight)
        fields.update(prediction=foresight.prediction, confidence=foresight.confidence, visible=foresight.visible,
                      corrupted=foresight.extra.get("corrupted"))
        if same_action(spec, draft.action, step.action) and not foresight.failed:
            fields["prediction_matches_teacher_reply"] = normalize(foresight.prediction) == normalize(
                step.next_observation)
        if foresight.visible and not foresight.failed and foresight.prediction.strip():
            view = view_of(spec, trajectory, step)
            agent.begin(view)
            revised = agent.revise(view, draft, foresight)
            decisions.append(revised)
            if revised.failed:
                fields["failure"] = f"second policy call: {revised.failure}"
            else:
                final = revised
            fields.update(exposed=True, action_changed=final.action != draft.action)
    update = None
    if world_model is not None and world_model.memory_names():  # memory evolves along the teacher's transitions
        teacher_query = query_of(step, step.action, qid)
        asked_teacher = foresight is not None and spec.canonical_action(draft.action) == step.action
        teacher = foresight if asked_teacher else None
        if teacher is None:
            teacher = world_model(teacher_query)
            predictions.append(teacher)
        update = world_model.update(teacher_query, teacher, step.next_observation)
    failures = [f.failure for f in predictions if f.failed and f.failure] + (update.failures if update else [])
    return OracleStepRecord(
        index=index, trajectory_id=trajectory.id, task_id=task_id, step=step.step, task_type=step.task_type,
        world_model=name, teacher_action=step.action, draft_action=draft.action, final_action=final.action,
        draft_correct=not draft.failed and same_action(spec, draft.action, step.action),
        final_correct=not final.failed and same_action(spec, final.action, step.action),
        final_strict=not final.failed and normalize(final.action) == normalize(step.action),
        off_plan=off_plan_kind(trajectory, step.step),
        agent_usage=sum((d.usage for d in decisions), Usage()), wm_usage=sum((f.usage for f in predictions), Usage()),
        update=update, failed=draft.failed, failure=fields.pop("failure", draft.failure), wm_failures=failures,
        latency_s=time.perf_counter() - start + draft.usage.latency_s, **fields)
