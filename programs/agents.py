"""Agent policies for planning, registered by name: ``react``, ``reflact`` (LLM) and ``expert`` (scripted).

Every agent implements :meth:`Agent.begin` (episode start) and :meth:`Agent.act`
(``AgentView`` + optional foresight line -> :class:`AgentDecision`); the planning loop
(:mod:`worldevolver.programs.planning`) owns the environment and the world model.

LLM agents see the paper's prompt (:mod:`worldevolver.signatures.agents`), in-context
examples from real expert runs of *training* games (``evals/data/agent_demos_*.json``,
made by ``scripts/record_agent_demos.py``; demonstrations show ``Action:`` /
``Observation:`` turns, no thoughts, because the expert has none), and the interaction so
far. History truncation: the first observation (room and task) is always kept; the most
recent turns are kept while their approximate size (whitespace words × 1.3) fits
``history_token_budget`` (default 2,000); older turns are dropped oldest first and a line
``[... N earlier turns omitted ...]`` marks the cut. Demonstrations are capped the same
way by ``demo_token_budget`` (default 1,500): whole demos first, then a demo's tail steps.
"""

from __future__ import annotations

import json
import random
import time
from importlib import resources
from typing import Any, ClassVar

import dspy
from pydantic import BaseModel, Field

from worldevolver.lm.calls import usage_of
from worldevolver.memory.semantic import approx_tokens
from worldevolver.programs.base import FATAL_ERRORS
from worldevolver.registry import Registry
from worldevolver.signatures.agents import agent_signature, get_agent_adapter

CHECK_VALID_ACTIONS = "check valid actions"
FORESIGHT_TEMPLATE = 'Foresight: if you take "{action}", the world model predicts: {prediction}'
OMITTED_TEMPLATE = "[... {n} earlier turns omitted ...]"
DEMO_FILES = {"alfworld": "agent_demos_alfworld.json", "scienceworld": "agent_demos_scienceworld.json"}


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
    """What the policy conditions on: s_t = goal, first observation and the turns so far."""

    env: str
    task_id: str = ""
    task_type: str = ""
    goal: str
    initial_observation: str
    turns: list[Turn] = Field(default_factory=list)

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
    llm_calls: int = 0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0


class Agent(dspy.Module):
    """Base class of every policy."""

    name: ClassVar[str] = ""
    uses_llm: ClassVar[bool] = True

    def __init__(self) -> None:
        super().__init__()
        self.temperature = 0.0
        self.seed = 42

    def set_sampling(self, temperature: float, seed: int) -> None:
        """Sampling of the next episode (trial i: seed 42 + i)."""
        self.temperature, self.seed = temperature, seed

    def begin(self, env: Any, start: Any) -> None:
        """Called after ``env.reset``; ``start`` is the :class:`EnvReset`."""

    def act(self, view: AgentView, foresight: str | None = None) -> AgentDecision:
        raise NotImplementedError

    forward = act


# ---- registry ----------------------------------------------------------------------------------------------------

AGENTS: Registry[type[Agent]] = Registry("agent")
register_agent = AGENTS.register
list_agents = AGENTS.names
agent_class = AGENTS.get


def get_agent(name: str, **kwargs: Any) -> Agent:
    """An agent instance by name (``kwargs`` go to its constructor)."""
    return agent_class(name)(**kwargs)


# ---- demonstrations and history ----------------------------------------------------------------------------------


def load_demos(env: str) -> list[dict[str, Any]]:
    """The shipped expert demonstrations of ``env`` (training games only)."""
    path = resources.files("worldevolver.evals").joinpath("data", DEMO_FILES[env])
    return list(json.loads(path.read_text())["demos"])


def render_demo(demo: dict[str, Any], max_steps: int | None = None) -> str:
    """One demonstration as ``Your task is to`` / ``Observation`` / ``Action`` lines."""
    steps = demo["steps"][:max_steps] if max_steps is not None else demo["steps"]
    lines = [f"Your task is to: {demo['goal']}", f"Observation: {demo['initial_observation']}"]
    for step in steps:
        lines += [f"Action: {step['action']}", f"Observation: {step['observation']}"]
    return "\n".join(lines)


def select_demos(demos: list[dict[str, Any]], task_type: str, n: int, budget: int) -> str:
    """Up to ``n`` demos, same task type first, within ``budget`` approximate tokens."""
    ranked = sorted(demos, key=lambda d: d.get("task_type") != task_type)
    parts: list[str] = []
    used = 0
    for demo in ranked[:n]:
        steps = len(demo["steps"])
        text = render_demo(demo)
        while steps > 1 and used + approx_tokens(text) > budget:
            steps -= 1
            text = render_demo(demo, steps)
        if parts and used + approx_tokens(text) > budget:
            break
        parts.append(text)
        used += approx_tokens(text)
    return "\n\n".join(parts)


def render_turn(turn: Turn, rationale_label: str | None) -> str:
    lines = []
    if turn.foresight:
        lines.append(turn.foresight)
    if rationale_label and turn.rationale:
        lines.append(f"{rationale_label}: {turn.rationale}")
    lines += [f"Action: {turn.action}", f"Observation: {turn.observation}"]
    return "\n".join(lines)


def render_trajectory(view: AgentView, foresight: str | None, budget: int,
                      rationale_label: str | None = None) -> str:
    """The interaction so far, newest turns kept within ``budget``, ending with the foresight line if any."""
    head = f"Observation: {view.initial_observation}"
    tail = [foresight] if foresight else []
    used = approx_tokens(head) + sum(approx_tokens(t) for t in tail)
    kept: list[str] = []
    for turn in reversed(view.turns):
        text = render_turn(turn, rationale_label)
        cost = approx_tokens(text)
        if kept and used + cost > budget:
            break
        kept.append(text)
        used += cost
    omitted = len(view.turns) - len(kept)
    parts = [head, *([OMITTED_TEMPLATE.format(n=omitted)] if omitted else []), *reversed(kept), *tail]
    return "\n".join(parts)


# ---- LLM agents --------------------------------------------------------------------------------------------------


class LLMAgent(Agent):
    """A prompted policy (ReAct or ReflAct) on one signature.

    Args:
        lm: the backbone ``dspy.LM``.
        env: ``alfworld`` or ``scienceworld`` (chooses the prompt and the demonstrations).
        layout: ``paper`` (the paper's prompt) or ``completion`` (base models; ends with ``Action:``).
        demos: demonstrations (default: the shipped training-game demos of ``env``).
        n_demos: how many demonstrations to show (same task type first).
        history_token_budget: approximate token cap of the rendered interaction.
        demo_token_budget: approximate token cap of the demonstrations.
        max_tokens: completion budget of one policy call.
        top_p: nucleus mass (paper: 0.5).
    """

    style: ClassVar[str] = "react"
    rationale_label: ClassVar[str] = "Thought"

    def __init__(self, lm: Any = None, env: str = "alfworld", layout: str = "paper",
                 demos: list[dict[str, Any]] | None = None, n_demos: int = 1, history_token_budget: int = 2000,
                 demo_token_budget: int = 1500, max_tokens: int = 128, top_p: float = 0.5):
        super().__init__()
        self.lm = lm
        self.env = env
        self.layout = layout
        self.signature = agent_signature(self.style, env)
        self.predictor = dspy.Predict(self.signature)
        self.adapter = get_agent_adapter(layout)
        self.demos = load_demos(env) if demos is None else demos
        self.n_demos = n_demos
        self.history_token_budget = history_token_budget
        self.demo_token_budget = demo_token_budget
        self.max_tokens = max_tokens
        self.top_p = top_p
        self.rationale_field = next(n for n in self.signature.output_fields if n != "action")

    def inputs(self, view: AgentView, foresight: str | None) -> dict[str, str]:
        """The signature inputs for ``view`` (and the foresight line, on the second call)."""
        label = self.rationale_label if self.layout == "paper" else None
        return {"examples": select_demos(self.demos, view.task_type, self.n_demos, self.demo_token_budget),
                "goal": view.goal,
                "trajectory": render_trajectory(view, foresight, self.history_token_budget, label)}

    def act(self, view: AgentView, foresight: str | None = None) -> AgentDecision:
        """One policy call; provider and parse errors become a failed decision, never an exception."""
        start = time.perf_counter()
        config = {"temperature": self.temperature, "seed": self.seed, "top_p": self.top_p,
                  "max_tokens": self.max_tokens}
        try:
            with dspy.context(lm=self.lm, adapter=self.adapter):
                pred = self.predictor(**self.inputs(view, foresight), config=config)
        except FATAL_ERRORS:
            raise
        except Exception as exc:  # provider error or empty reply: a recorded failure step
            return AgentDecision(action="", failed=True, failure=f"{type(exc).__name__}: {exc}"[:500], llm_calls=1,
                                 raw_reply=str(getattr(exc, "lm_response", "") or "")[:2000],
                                 latency_s=time.perf_counter() - start)
        prompt_tokens, completion_tokens = usage_of(self.lm)
        action = (pred.get("action") or "").strip()
        raw = str(pred.get("raw_reply") or "")
        return AgentDecision(action=action, rationale=str(pred.get(self.rationale_field) or ""), raw_reply=raw[:2000],
                             failed=not action, failure=None if action else "unparsable reply: no action found",
                             llm_calls=1, prompt_tokens=prompt_tokens, completion_tokens=completion_tokens,
                             latency_s=time.perf_counter() - start)


@register_agent("react")
class ReActAgent(LLMAgent):
    """ReAct: ``Thought:`` then ``Action:``."""

    style = "react"
    rationale_label = "Thought"


@register_agent("reflact")
class ReflActAgent(LLMAgent):
    """ReflAct: a one-sentence goal-state ``Reflection:`` then ``Action:``."""

    style = "reflact"
    rationale_label = "Reflection"


# ---- the scripted expert -----------------------------------------------------------------------------------------


@register_agent("expert")
class ExpertPolicy(Agent):
    """The environment's expert plan, with a seeded random admissible action with probability ``p``.

    Re-plans from ``env.expert_plan()`` every step where the simulator re-plans from the
    current state (ALFWorld with ``expert="planner"``); otherwise follows the initial plan,
    advancing its cursor only when the planned action was taken (a random detour is not undone).
    When the plan is exhausted it takes ``look`` (ALFWorld) / ``look around`` (ScienceWorld).
    Randomness comes from ``random.Random(f"{seed}:{task_id}")``, reseeded at every episode start
    (so tasks get independent draws and a rerun repeats them). The expert
    ignores foresight: the second policy call of a step returns the draft unchanged.
    """

    uses_llm = False

    def __init__(self, p: float = 0.0, seed: int = 42, **_: Any):
        super().__init__()
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"expert p must be in [0, 1], got {p}")
        self.p = p
        self.seed = seed
        self.env: Any = None
        self.plan: list[str] = []
        self.cursor = 0
        self.rng = random.Random(seed)
        self.replans = False
        self._last: AgentDecision | None = None

    def begin(self, env: Any, start: Any) -> None:
        self.env = env
        self.rng = random.Random(f"{self.seed}:{start.task_id}")
        self.plan = list(env.expert_plan())
        self.cursor = 0
        self.replans = getattr(env, "expert", None) == "planner"
        self._last = None

    def _planned(self) -> str | None:
        if self.replans:
            plan = self.env.expert_plan()
            return plan[0] if plan else None
        return self.plan[self.cursor] if self.cursor < len(self.plan) else None

    def act(self, view: AgentView, foresight: str | None = None) -> AgentDecision:
        if foresight is not None and self._last is not None:
            return self._last.model_copy()
        explore = self.rng.random() < self.p
        planned = self._planned()
        if explore:
            choices = [a for a in self.env.admissible_actions() if a != CHECK_VALID_ACTIONS]
            action = self.rng.choice(choices) if choices else (planned or "look")
        else:
            action = planned or ("look around" if view.env == "scienceworld" else "look")
        if not self.replans and planned is not None and action == planned:
            self.cursor += 1
        self._last = AgentDecision(action=action, rationale="random admissible action" if explore else "expert plan")
        return self._last.model_copy()
