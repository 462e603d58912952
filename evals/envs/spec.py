"""Everything the runners need to know about one environment, in one typed value.

Each environment package (``evals/envs/alfworld/``, ``evals/envs/scienceworld/``, …)
exports one :class:`EnvSpec` named ``SPEC``; :mod:`worldevolver.evals.envs.registry` lists
them in one table. Runners read the spec and *inject* what the lower layers need (the display
name, the triple parser, the agent prompt, the demonstrations, a shadow-simulator factory), so
``programs/`` and ``memory/`` never name an environment.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from typing import TYPE_CHECKING, Any, Protocol

from pydantic import BaseModel, ConfigDict, Field

from worldevolver.evals.envs.base import REJECTIONS, EnvReset, EnvStep, TextEnv

if TYPE_CHECKING:  # the CLI reads specs while building its parser: no json_repair, no LM layer
    from worldevolver.memory.factorizers import Factorizer


class EnvOptions(BaseModel):
    """Run options that some environments read when a simulator is built (others ignore them)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    simplifications: str = Field("agentboard", description="ScienceWorld simplifications (agentboard = on)")
    alfworld_expert: str | None = Field(
        None, description="ALFWorld expert: walkthrough or planner (default planner for the expert agent)")


class Recorder(Protocol):
    """What an episode player drives while building a transition set (see ``evals/datasets/builder.py``)."""

    last: EnvStep | None

    @property
    def full(self) -> bool: ...

    def step(self, action: str, kind: str | None = None) -> EnvStep: ...


def no_planning_kwargs(options: EnvOptions, expert_agent: bool) -> dict[str, Any]:
    """Planning runs build the simulator with its defaults."""
    return {}


@dataclass(frozen=True)
class EnvSpec:
    """One environment, as the runners see it.

    Attributes:
        key: the registry name (``alfworld``); also the ``env`` field of records.
        display_name: the name shown in prompts (``ALFWorld``).
        make: builds a simulator from keyword arguments.
        planning_kwargs: ``(options, expert_agent) -> kwargs`` for :attr:`make` in planning runs.
        builder_kwargs: kwargs for :attr:`make` when building transition sets.
        factorizer: builds the deterministic triple parser g of this environment.
        agent_prompts: agent style (``react``, ``reflact``) -> the system prompt text.
        demos_file: file name, under the package's ``evals/data``, of the agents' in-context demos.
        look_action: what the expert does when its plan is exhausted.
        rejections: observation prefixes with which the simulator refuses an action (default: the refusals the
            paper's environments print, plus ScienceWorld's parser refusals).
        strict_admissible: grounding counts only actions in the admissible list (else any accepted action).
        default_split: the split ``build-transitions`` uses when none is given.
        splits: the splits ``build-transitions`` accepts.
        taskset: name of the planning task set (``evals/data/<name>_tasks.json``).
        shipped_sets: transition sets shipped in the package, alias -> file under ``evals/data``.
        progress_definition: one line on what ``progress`` means here (written into plan summaries).
        paper_tau: the paper's selective-foresight thresholds, backbone family (``gemma``, ``gpt``) -> agent
            style -> τ (empty where the paper has none).
        select_tasks: ``(env, split, n, seed) -> task ids`` for ``build-transitions``.
        play_episode: ``(env, start, rng, off_plan_rate, recorder)``: play the expert plan with off-plan
            insertions through ``recorder`` (``build-transitions``).
        canonical_action: the command's canonical form, for comparing an agent's action with a teacher's
            (ALFWorld: ``put X in/on Y`` is ``move X to Y``); default: unchanged.
        fast_preset: the :class:`~worldevolver.programs.config.WorldModelConfig` fields the ``fast`` preset
            sets here, over its own (chosen on this environment's training split by the rule of
            ``docs/results.md``, "Fast-preset settings on training data"); a field set explicitly wins.
    """

    key: str
    display_name: str
    make: Callable[..., TextEnv]
    factorizer: Callable[[], Factorizer]
    agent_prompts: Mapping[str, str]
    demos_file: str
    default_split: str
    splits: tuple[str, ...]
    taskset: str
    progress_definition: str
    select_tasks: Callable[[TextEnv, str, int, int], list[str]]
    play_episode: Callable[[TextEnv, EnvReset, random.Random, float, Recorder], None]
    planning_kwargs: Callable[[EnvOptions, bool], dict[str, Any]] = no_planning_kwargs
    look_action: str = "look"
    rejections: tuple[str, ...] = REJECTIONS
    strict_admissible: bool = True
    builder_kwargs: Mapping[str, Any] = field(default_factory=dict)
    shipped_sets: Mapping[str, str] = field(default_factory=dict)
    paper_tau: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    canonical_action: Callable[[str], str] = str.strip
    fast_preset: Mapping[str, Any] = field(default_factory=dict)

    def load_demos(self) -> list[dict[str, Any]]:
        """The shipped expert demonstrations (training tasks only)."""
        path = resources.files("worldevolver.evals").joinpath("data", self.demos_file)
        return list(json.loads(path.read_text())["demos"])

    def is_rejection(self, observation: str) -> bool:
        """True when the simulator refused the action."""
        text = observation.strip()
        return any(text.startswith(r) for r in self.rejections)
