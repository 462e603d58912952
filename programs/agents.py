"""Agent policies for planning, registered by name: ``react``, ``reflact`` (LLM) and ``expert`` (scripted).

Algorithm 1's two roles are two methods: :meth:`Agent.propose` drafts an action from the
:class:`AgentView`; :meth:`Agent.revise` receives the draft and the world model's
:class:`~worldevolver.programs.base.Foresight` and returns the final action (by default the
draft). :meth:`Agent.begin` is called once per episode. The planning loop
(:mod:`worldevolver.programs.planning`) owns the environment and the world model; agents never
see the simulator — the expert reads its plan and the admissible actions from the view.

LLM agents see the environment's prompt (injected as ``instructions``; the texts live with each
environment under ``evals/envs/``), in-context examples from real expert runs of *training*
games (injected as ``demos``; demonstrations show ``Action:`` /
``Observation:`` turns, no thoughts, because the expert has none), and the interaction so
far. History truncation: the first observation (room and task) is always kept; the most
recent turns are kept while their size (``count_tokens``: whitespace words × 1.3 by default,
or the backbone's tokenizer) fits ``history_token_budget`` (default 2,000); older turns are
dropped oldest first and a line ``[... N earlier turns omitted ...]`` marks the cut.
Demonstrations are capped the same way by ``demo_token_budget`` (default 1,500): whole demos
first, then a demo's tail steps. Every decision names the budgets its call hit (``budget_hits``).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from typing import Any, ClassVar

import dspy
from pydantic import BaseModel, Field

from worldevolver.lm.replay import FATAL_ERRORS
from worldevolver.lm.usage import Usage, measure_usage
from worldevolver.programs.base import Foresight
from worldevolver.signatures.agents import agent_signature, get_agent_adapter
from worldevolver.text import approx_tokens

CHECK_VALID_ACTIONS = "check valid actions"
FORESIGHT_TEMPLATE = 'Foresight: if you take "{action}", the world model predicts: {prediction}'
OMITTED_TEMPLATE = "[... {n} earlier turns omitted ...]"


def render_foresight(action: str, prediction: str) -> str:
    """The one form in which foresight is shown to an agent."""
    return FORESIGHT_TEMPLATE.format(action=action, prediction=" ".join(prediction.split()))


class Turn(BaseModel):
    """One completed agent step as the agent remembers it."""

    action: str
    observation: str
    rationale: str = ""
    foresight: str | None = Field(None, description="the foresight line shown before the final action, if any")
    executed: bool = Field(True, description="False for check valid actions and failed steps (nothing executed)")


class AgentView(BaseModel):
    """What the policy conditions on: s_t = goal, first observation and the turns so far.

    ``admissible_actions`` and ``expert_plan`` are what the environment last reported (the scripted
    expert reads them; the LLM agents' prompts do not show them).
    """

    env: str
    task_id: str = ""
    task_type: str = ""
    goal: str
    initial_observation: str
    turns: list[Turn] = Field(default_factory=list)
    admissible_actions: list[str] = Field(default_factory=list)
    expert_plan: list[str] = Field(default_factory=list)
    expert_replans: bool = False

    @property
    def observation(self) -> str:
        """The current observation o_t."""
        return self.turns[-1].observation if self.turns else self.initial_observation


class AgentDecision(BaseModel):
    """One policy call's outcome (an empty ``action`` with ``failed`` set is a recorded failure)."""

    action: str
    rationale: str = ""
    raw_reply: str = ""
    failed: bool = False
    failure: str | None = None
    usage: Usage = Field(default_factory=Usage)
    budget_hits: list[str] = Field(default_factory=list, description="budgets this call's prompt or reply hit")


class Agent(dspy.Module):
    """Base class of every policy: :meth:`propose` drafts, :meth:`revise` decides after foresight."""

    uses_llm: ClassVar[bool] = True

    def __init__(self) -> None:
        super().__init__()
        self.temperature = 0.0
        self.seed = 42

    def set_sampling(self, temperature: float, seed: int) -> None:
        """Sampling of the next episode (trial i: seed 42 + i)."""
        self.temperature, self.seed = temperature, seed

    def begin(self, view: AgentView) -> None:
        """Called once per episode with the start view."""

    def propose(self, view: AgentView) -> AgentDecision:
        """Draft a0 ~ π(s_t)."""
        raise NotImplementedError

    def revise(self, view: AgentView, draft: AgentDecision, foresight: Foresight) -> AgentDecision:
        """a1 ~ π(s_t, F_t) after a shown foresight (default: keep the draft)."""
        return draft


# ---- demonstrations and history ----------------------------------------------------------------------------------


def render_demo(demo: dict[str, Any], max_steps: int | None = None) -> str:
    """One demonstration as ``Your task is to`` / ``Observation`` / ``Action`` lines."""
    steps = demo["steps"][:max_steps] if max_steps is not None else demo["steps"]
    lines = [f"Your task is to: {demo['goal']}", f"Observation: {demo['initial_observation']}"]
    for step in steps:
        lines += [f"Action: {step['action']}", f"Observation: {step['observation']}"]
    return "\n".join(lines)


def select_demos(demos: list[dict[str, Any]], task_type: str, n: int, budget: int,
                 count: Callable[[str], int] = approx_tokens) -> tuple[str, bool]:
    """Up to ``n`` demos, same task type first, within ``budget`` tokens, and whether the budget cut one."""
    ranked = sorted(demos, key=lambda d: d.get("task_type") != task_type)
    parts: list[str] = []
    used, cut = 0, False
    for demo in ranked[:n]:
        steps = len(demo["steps"])
        text = render_demo(demo)
        while steps > 1 and used + count(text) > budget:
            steps, cut = steps - 1, True
            text = render_demo(demo, steps)
        if parts and used + count(text) > budget:
            cut = True
            break
        parts.append(text)
        used += count(text)
    return "\n\n".join(parts), cut


def render_turn(turn: Turn, rationale_label: str | None) -> str:
    lines = []
    if turn.foresight:
        lines.append(turn.foresight)
    if rationale_label and turn.rationale:
        lines.append(f"{rationale_label}: {turn.rationale}")
    lines += [f"Action: {turn.action}", f"Observation: {turn.observation}"]
    return "\n".join(lines)


def render_trajectory(view: AgentView, foresight: str | None, budget: int,
                      rationale_label: str | None = None, count: Callable[[str], int] = approx_tokens) -> str:
    """The interaction so far, newest turns kept within ``budget``, ending with the foresight line if any."""
    return fit_trajectory(view, foresight, budget, rationale_label, count)[0]


def fit_trajectory(view: AgentView, foresight: str | None, budget: int, rationale_label: str | None = None,
                   count: Callable[[str], int] = approx_tokens) -> tuple[str, int]:
    """:func:`render_trajectory` and the number of turns the budget omitted."""
    head = f"Observation: {view.initial_observation}"
    tail = [foresight] if foresight else []
    used = count(head) + sum(count(t) for t in tail)
    kept: list[str] = []
    for turn in reversed(view.turns):
        text = render_turn(turn, rationale_label)
        cost = count(text)
        if kept and used + cost > budget:
            break
        kept.append(text)
        used += cost
    omitted = len(view.turns) - len(kept)
    parts = [head, *([OMITTED_TEMPLATE.format(n=omitted)] if omitted else []), *reversed(kept), *tail]
    return "\n".join(parts), omitted


# ---- LLM agents --------------------------------------------------------------------------------------------------


class LLMAgent(Agent):
    """A prompted policy (ReAct or ReflAct) on one signature.

    Args:
        lm: the backbone ``dspy.LM``.
        instructions: the environment's system prompt for this agent style.
        demos: the environment's expert demonstrations (training tasks).
        layout: ``paper`` (the paper's prompt) or ``completion`` (base models; ends with ``Action:``).
        n_demos: how many demonstrations to show (same task type first).
        history_token_budget: approximate token cap of the rendered interaction.
        demo_token_budget: approximate token cap of the demonstrations.
        max_tokens: completion budget of one policy call.
        top_p: nucleus mass (paper: 0.5).
        count_tokens: the budgets' token counter (default: words × 1.3; see ``worldevolver.lm.tokens``).
    """

    style: ClassVar[str] = "react"
    rationale_label: ClassVar[str] = "Thought"

    def __init__(self, lm: Any = None, *, instructions: str, demos: list[dict[str, Any]], layout: str = "paper",
                 n_demos: int = 1, history_token_budget: int = 2000, demo_token_budget: int = 1500,
                 max_tokens: int = 128, top_p: float = 0.5, count_tokens: Callable[[str], int] = approx_tokens):
        super().__init__()
        self.lm = lm
        self.layout = layout
        self.signature = agent_signature(self.style, instructions)
        self.predictor = dspy.Predict(self.signature)
        self.adapter = get_agent_adapter(layout)
        self.demos, self.n_demos = demos, n_demos
        self.history_token_budget, self.demo_token_budget = history_token_budget, demo_token_budget
        self.max_tokens, self.top_p = max_tokens, top_p
        self.rationale_field = "reflection" if self.style == "reflact" else "thought"
        self.count_tokens = count_tokens
        self.examples, self.demos_cut, self.history_cut = "", False, False

    def begin(self, view: AgentView) -> None:
        """Pick the demonstrations for this episode's task type, once."""
        self.examples, self.demos_cut = select_demos(self.demos, view.task_type, self.n_demos, self.demo_token_budget,
                                                  self.count_tokens)

    def inputs(self, view: AgentView, foresight: str | None) -> dict[str, str]:
        """The signature inputs for ``view`` (and the foresight line, on the second call)."""
        label = self.rationale_label if self.layout == "paper" else None
        trajectory, omitted = fit_trajectory(view, foresight, self.history_token_budget, label, self.count_tokens)
        self.history_cut = omitted > 0
        return {"examples": self.examples, "goal": view.goal, "trajectory": trajectory}

    def _budget_hits(self, usage: Usage) -> list[str]:
        """The budgets the last call hit (its prompt's demos and history, its reply's ``max_tokens``)."""
        flags = {"demo_token_budget": self.demos_cut, "history_token_budget": self.history_cut,
                 "agent_max_tokens": usage.completion_tokens >= self.max_tokens}
        return [name for name, hit in flags.items() if hit]

    def propose(self, view: AgentView) -> AgentDecision:
        return self._decide(view, None)

    def revise(self, view: AgentView, draft: AgentDecision, foresight: Foresight) -> AgentDecision:
        return self._decide(view, render_foresight(draft.action, foresight.prediction))

    def _decide(self, view: AgentView, foresight: str | None) -> AgentDecision:
        """One policy call; provider and parse errors become a failed decision, never an exception."""
        config = {"temperature": self.temperature, "seed": self.seed, "top_p": self.top_p,
                  "max_tokens": self.max_tokens}
        with measure_usage() as meter:
            try:
                with dspy.context(lm=self.lm, adapter=self.adapter):
                    pred = self.predictor(**self.inputs(view, foresight), config=config)
            except FATAL_ERRORS:
                raise
            except Exception as exc:  # provider error or empty reply: a recorded failure step
                pred, failure = None, exc
        hits = self._budget_hits(meter.usage)
        if pred is None:
            return AgentDecision(action="", failed=True, failure=f"{type(failure).__name__}: {failure}"[:500],
                                 raw_reply=str(getattr(failure, "lm_response", "") or "")[:2000],
                                 usage=meter.usage.model_copy(update={"llm_calls": 1}), budget_hits=hits)
        action = (pred.get("action") or "").strip()
        return AgentDecision(action=action, rationale=str(pred.get(self.rationale_field) or ""),
                             raw_reply=str(pred.get("raw_reply") or "")[:2000], failed=not action,
                             failure=None if action else "unparsable reply: no action found", usage=meter.usage,
                             budget_hits=hits)


class ReActAgent(LLMAgent):
    """ReAct: ``Thought:`` then ``Action:``."""

    style = "react"
    rationale_label = "Thought"


class ReflActAgent(LLMAgent):
    """ReflAct: a one-sentence goal-state ``Reflection:`` then ``Action:``."""

    style = "reflact"
    rationale_label = "Reflection"


# ---- the scripted expert -----------------------------------------------------------------------------------------


class ExpertPolicy(Agent):
    """The environment's expert plan, with a seeded random admissible action with probability ``p``.

    Re-plans every step where the environment re-plans from the current state (the view's
    ``expert_replans``, e.g. ALFWorld's PDDL planner); otherwise follows the initial plan,
    advancing its cursor only when the planned action was taken (a random detour is not undone).
    When the plan is exhausted it takes ``look_action``. Randomness comes from
    ``random.Random(f"{seed}:{task_id}")``, reseeded at every episode start (so tasks get
    independent draws and a rerun repeats them). The expert ignores foresight (the default
    :meth:`Agent.revise`).
    """

    uses_llm = False

    def __init__(self, p: float = 0.0, seed: int = 42, look_action: str = "look"):
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"expert p must be in [0, 1], got {p}")
        self.p = p
        self.seed = seed
        self.look_action = look_action
        self.plan: list[str] = []
        self.cursor = 0
        self.rng = random.Random(seed)

    def begin(self, view: AgentView) -> None:
        self.rng = random.Random(f"{self.seed}:{view.task_id}")
        self.plan = list(view.expert_plan)
        self.cursor = 0

    def _planned(self, view: AgentView) -> str | None:
        if view.expert_replans:
            return view.expert_plan[0] if view.expert_plan else None
        return self.plan[self.cursor] if self.cursor < len(self.plan) else None

    def propose(self, view: AgentView) -> AgentDecision:
        explore = self.rng.random() < self.p
        planned = self._planned(view)
        if explore:
            choices = [a for a in view.admissible_actions if a != CHECK_VALID_ACTIONS]
            action = self.rng.choice(choices) if choices else (planned or "look")
        else:
            action = planned or self.look_action
        if not view.expert_replans and planned is not None and action == planned:
            self.cursor += 1
        return AgentDecision(action=action, rationale="random admissible action" if explore else "expert plan")


AGENTS: dict[str, type[Agent]] = {"react": ReActAgent, "reflact": ReflActAgent, "expert": ExpertPolicy}


def list_agents() -> list[str]:
    """Every agent name, sorted."""
    return sorted(AGENTS)


def agent_class(name: str) -> type[Agent]:
    """The agent class of ``name`` (KeyError listing the known names)."""
    if name not in AGENTS:
        raise KeyError(f"unknown agent {name!r}; registered: {', '.join(list_agents())}")
    return AGENTS[name]
