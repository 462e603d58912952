"""Assembly: the environment's spec injected into world models and agents, for every runner.

This is the one place where an environment's knowledge (display name, triple parser, agent
prompts, demonstrations, shadow simulators) meets the programs, which never name an environment.
"""

from __future__ import annotations

from typing import Any

from worldevolver.evals.datasets.word2world import Trajectory
from worldevolver.evals.envs.spec import EnvOptions, EnvSpec
from worldevolver.memory.episodic import Provenance, Transition
from worldevolver.programs.agents import Agent, ExpertPolicy, agent_class
from worldevolver.programs.base import WorldModelConfig, WorldModelProgram
from worldevolver.programs.methods import build_world_model, method_of


def make_embedder(name: str | None) -> Any:
    """The embedder for the cosine metric and RAWM-φ (None or ``none`` disables cosine)."""
    if not name or name == "none":
        return None
    from worldevolver.lm.factory import DEFAULT_CACHE_DIR
    from worldevolver.memory.embeddings import make_embedder as build

    return build(name, cache_dir=DEFAULT_CACHE_DIR.parent / "embeddings")


def build_rawm_library(trajectories: list[Trajectory], embedder: Any) -> Any:
    """RAWM-φ's fixed library: every transition of a transition set, embedded once."""
    from worldevolver.memory.rawm_library import RAWMLibrary

    transitions = [Transition(observation=s.observation, action=s.action, next_observation=s.next_observation,
                              goal=s.task, task_type=s.task_type,
                              provenance=Provenance(trajectory_id=s.trajectory_id, step=s.step, source="library"))
                   for t in trajectories for s in t.steps()]
    return RAWMLibrary(transitions, embedder)


def world_model_for(method: str, lm: Any, spec: EnvSpec, *, preset: str, settings: dict[str, Any],
                    library: Any = None, options: EnvOptions | None = None,
                    corruption_rate: float = 0.3) -> WorldModelProgram:
    """A world model of ``method`` on environment ``spec``.

    Args:
        settings: :class:`WorldModelConfig` fields the caller sets explicitly (the rest come from the
            preset or the config's defaults).
        options: how the oracles' shadow simulator is built (planning options of the run).
    """
    config = WorldModelConfig(env_name=spec.display_name, **settings)
    wanted = method_of(method).options
    extra: dict[str, Any] = {}
    if "make_env" in wanted:
        kwargs = spec.planning_kwargs(options or EnvOptions(), False)
        extra["make_env"] = lambda: spec.make(**kwargs)
    if "corruption_rate" in wanted:
        extra["corruption_rate"] = corruption_rate
    return build_world_model(method, lm, config, preset=preset, parser=spec.factorizer, library=library, **extra)


def agent_for(name: str, lm: Any, spec: EnvSpec, *, layout: str, expert_p: float = 0.0,
              **settings: Any) -> Agent:
    """An agent on ``spec``: the prompt and demos for LLM agents, the look action for the expert."""
    cls = agent_class(name)
    if cls is ExpertPolicy:
        return ExpertPolicy(p=expert_p, look_action=spec.look_action)
    return cls(lm, instructions=spec.agent_prompts[cls.style], demos=spec.load_demos(), layout=layout, **settings)
