"""The one assembly: a :class:`~worldevolver.evals.runs.spec.RunSpec` in, the run's parts out.

This is the one place where an environment's knowledge (display name, triple parser, agent prompts,
demonstrations, shadow simulators) meets the programs, which never name an environment, and the one
place that builds a backbone: every runner (prediction, planning, the oracle study, optimize, a grid
chain) calls :func:`assemble` and keeps only its loop. What a world model needs (a backbone, a library,
a shadow simulator) is read from its ``METHODS`` row.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from worldevolver.evals.assembly.dspy_bridge import load_compiled
from worldevolver.evals.datasets.word2world import Trajectory, load_word2world
from worldevolver.evals.envs.base import TextEnv
from worldevolver.evals.envs.registry import get_spec
from worldevolver.evals.envs.spec import EnvOptions, EnvSpec
from worldevolver.evals.runs.spec import AgentSpec, LibrarySpec, RawmKey, RunSpec, WorldModelSpec
from worldevolver.lm import factory
from worldevolver.lm.concurrency import configure_connections
from worldevolver.lm.factory import DEFAULT_TIMEOUT_S, LMConfig, configure_cache, make_lm
from worldevolver.lm.tokens import token_counter
from worldevolver.memory.episodic import Provenance, Transition
from worldevolver.programs.agents import Agent, ExpertPolicy, agent_class
from worldevolver.programs.base import WorldModelProgram
from worldevolver.programs.config import WorldModelConfig
from worldevolver.programs.methods import build_world_model, method_of

OFFLINE_EMBEDDERS = ("none", "minilm", "local")
EMBEDDING_BATCH = 64
"""Texts per request of an HTTP embedder when ``--embedder-batch-size`` is not given (its default)."""
UNCAPPED = 10**9
"""The agent's history budget when a spec says no cap (None)."""


def make_embedder(name: str | None, api_base: str | None = None, *, timeout: float | None = None,
                  batch_size: int | None = None) -> Any:
    """The embedder for the cosine metric and RAWM-φ (None or ``none`` disables cosine).

    Args:
        name: ``minilm`` (offline, numpy), ``none``, or a litellm embedding model string
            (``openai/<served>``, ``hosted_vllm/Qwen/Qwen3-Embedding-8B``, ``openai/text-embedding-3-small``).
        api_base: the endpoint of a self-hosted embedding server (litellm models only). HTTP calls get
            the LM layer's retries; vectors are cached on disk per (model, endpoint, text).
        timeout: seconds one embedding request may take (litellm models; default 30).
        batch_size: texts per request (or per MiniLM forward pass); None: the embedder's default.
    """
    if not name or name.lower() == "none":
        return None
    from worldevolver.memory.embeddings import make_embedder as build

    options: dict[str, Any] = {"batch_size": batch_size}
    if name.lower() not in OFFLINE_EMBEDDERS and batch_size is None:
        options["batch_size"] = EMBEDDING_BATCH
    if name.lower() not in OFFLINE_EMBEDDERS:
        # a batch of texts takes ~1 s per text on a CPU embedding server (64 texts: 61 s measured): without an
        # explicit timeout, 1.5 s per text of the batch, never under the LM layer's 30 s
        per_batch = max(DEFAULT_TIMEOUT_S, 1.5 * (batch_size or EMBEDDING_BATCH))
        options |= {"api_base": api_base, "timeout": timeout or per_batch, "num_retries": 2}
    elif api_base:
        raise ValueError(f"an embedding endpoint ({api_base}) needs a litellm embedding model, not {name!r}")
    # read at call time: the cache root is the LLM cache's parent, as configured now (tests point it elsewhere)
    return build(name, cache_dir=factory.DEFAULT_CACHE_DIR.parent / "embeddings", **options)


def build_rawm_library(trajectories: Sequence[Trajectory], embedder: Any, env: str = "",
                       key: RawmKey = "state-action") -> Any:
    """RAWM-φ's fixed library: every transition of a transition set, embedded once (``env``: for the goals).

    ``key``: what a library record is embedded by; ``state-action-next`` adds the next state (the authors'
    code); queries are always embedded by (state, action).
    """
    from worldevolver.memory.rawm_library import RAWMLibrary

    transitions = [Transition(observation=s.observation, action=s.action, next_observation=s.next_observation,
                              goal=s.goal, task_type=s.task_type,
                              provenance=Provenance(trajectory_id=s.trajectory_id, step=s.step, source="library"))
                   for t in trajectories for s in t.steps(env)]
    return RAWMLibrary(transitions, embedder, include_next=key == "state-action-next")


def library_of(spec: LibrarySpec) -> Any:
    """The library a :class:`LibrarySpec` names (RAWM-φ always needs an embedding space: MiniLM without one)."""
    embedder = make_embedder(spec.embedder, api_base=spec.embedder_api_base, timeout=spec.embedder_timeout,
                             batch_size=spec.embedder_batch_size) or make_embedder("minilm")
    return build_rawm_library(load_word2world(spec.data).trajectories, embedder, env=spec.env, key=spec.key)


def world_model_of(spec: WorldModelSpec, lm: Any, env: EnvSpec, env_options: EnvOptions | None = None,
                   make_shadow: Callable[[], Any] | None = None) -> WorldModelProgram:
    """The world model a :class:`WorldModelSpec` describes, on environment ``env``.

    Args:
        lm: the backbone (unused by the rows that call no LLM).
        env_options: how a planning run's simulators are built (the oracles' shadow).
        make_shadow: builds the oracles' shadow simulator instead (tests).
    """
    row = method_of(spec.method)
    extra: dict[str, Any] = {}
    if row.needs_shadow:
        if make_shadow is None:
            kwargs = (dict(env.builder_kwargs) if spec.shadow == "builder"
                      else env.planning_kwargs(env_options or EnvOptions(), False))
            make_shadow = lambda: env.make(**kwargs)  # noqa: E731
        extra["make_env"] = make_shadow
    if "corruption_rate" in row.options:
        extra["corruption_rate"] = spec.corruption_rate
    if "seed" in row.options:
        extra["seed"] = spec.seed
    if "canonical" in row.options:
        extra["canonical"] = env.canonical_action
    library = library_of(spec.library) if row.needs_library and spec.library is not None else None
    config = spec.config.model_copy(update={"env_name": env.display_name})
    program = build_world_model(spec.method, lm if row.uses_llm else None, config, preset=spec.preset,
                                parser=env.factorizer, library=library, **extra)
    for path in spec.programs:
        load_compiled(program, path, kind="world_model", name=spec.method, env=env.key)
    return program


def agent_of(spec: AgentSpec, lm: Any, env: EnvSpec) -> Agent:
    """The agent an :class:`AgentSpec` describes, on environment ``env`` (the expert needs no backbone)."""
    cls = agent_class(spec.name)
    if cls is ExpertPolicy:
        agent: Agent = ExpertPolicy(p=spec.expert_p, look_action=env.look_action)
    else:
        if spec.demos == "agentboard":
            from worldevolver.evals.datasets.agentboard_examples import load_agentboard_demos

            demos = load_agentboard_demos(env.key)
        else:
            demos = env.load_demos()
        agent = cls(lm, instructions=env.agent_prompts[cls.style], demos=demos, layout=spec.layout,
                    max_tokens=spec.max_tokens, top_p=spec.top_p,
                    history_token_budget=UNCAPPED if spec.history_token_budget is None else spec.history_token_budget,
                    count_tokens=token_counter(lm, spec.token_counter))
        for path in spec.programs:
            load_compiled(agent, path, kind="agent", name=spec.name, env=env.key)
    agent.set_sampling(spec.temperature, spec.seed)
    return agent


@dataclass
class Components:
    """A run's parts, built once by :func:`assemble`.

    Attributes:
        spec: what they were built from.
        env: the environment's spec.
        lm: the backbone (None when nothing in the run asks an LLM).
        world_model: the world model (None: the ``none`` setting).
        agent: the agent (None for prediction).
    """

    spec: RunSpec
    env: EnvSpec
    lm: Any = None
    world_model: WorldModelProgram | None = None
    agent: Agent | None = None
    _simulators: list[TextEnv] = field(default_factory=list, repr=False)

    def make_env(self) -> TextEnv:
        """A new simulator the agent acts in, as a planning run of this spec builds it (closed by :meth:`close`)."""
        expert = self.agent is not None and isinstance(self.agent, ExpertPolicy)
        simulator = self.env.make(**self.env.planning_kwargs(self.spec.env_options, expert))
        self._simulators.append(simulator)
        return simulator

    def close(self) -> None:
        """Close the world model's shadow simulator and every simulator :meth:`make_env` built."""
        close = getattr(self.world_model, "close", None)
        if callable(close):
            close()
        while self._simulators:
            self._simulators.pop().close()


def build_lm(config: LMConfig) -> Any:
    """The backbone of a run: the one place that builds an LM from a spec.

    The embedded model's prompt cache is emptied first
    (:meth:`~worldevolver.lm.llama_engine.LocalEngine.forget_prefix`): a run's records must not depend on
    the run the process served before it.
    """
    from worldevolver.lm.llama_engine import get_engine
    from worldevolver.lm.local_name import is_local_model

    if is_local_model(config.model):
        get_engine(config.model.split("/", 1)[-1]).forget_prefix()
    return make_lm(config)


def assemble(spec: RunSpec, *, lm: Any = None, make_shadow: Callable[[], Any] | None = None) -> Components:
    """Build every part ``spec`` describes.

    Args:
        lm: a pre-built backbone (tests, or an optimizer's own); built from ``spec.lm`` when None and needed.
        make_shadow: builds the oracles' shadow simulator (tests); default the environment's.
    """
    env = get_spec(spec.env)
    configure_cache(spec.cache_mode, spec.cache_dir)  # the one place a run routes its LLM calls
    configure_connections(spec.max_connections)  # and bounds the requests it keeps in flight
    needs_lm = (spec.agent is not None and spec.agent.uses_llm) or (
        spec.world_model is not None and method_of(spec.world_model.method).uses_llm)
    if lm is None and needs_lm:
        if spec.lm is None:
            raise ValueError("this run asks an LLM but its spec names no backbone")
        lm = build_lm(spec.lm)
    world_model = (world_model_of(spec.world_model, lm, env, spec.env_options, make_shadow)
                   if spec.world_model is not None else None)
    agent = agent_of(spec.agent, lm, env) if spec.agent is not None else None
    return Components(spec=spec, env=env, lm=lm, world_model=world_model, agent=agent)


def world_model(method: str, lm: Any, *, env: str, preset: str = "auto", **options: Any) -> WorldModelProgram:
    """A world model of ``method`` on environment ``env`` (the Python face: ``worldevolver.world_model``).

    Args:
        lm: the backbone ``dspy.LM`` (None for the methods that call no LLM).
        preset: ``auto``, ``fast`` or ``paper`` (resolved on ``lm``).
        **options: :class:`~worldevolver.programs.config.WorldModelConfig` fields (``tau=0.9``, ``k_episodic=3``),
            and for RAWM-φ ``library=`` a built library.

    Raises:
        pydantic.ValidationError: an option that is not a config field, or a bad value.
    """
    from worldevolver.programs.config import preset_config, resolve_preset

    library = options.pop("library", None)
    spec = get_spec(env)
    config = WorldModelConfig(env_name=spec.display_name, **options)
    row = method_of(method)
    extra: dict[str, Any] = {}
    if row.needs_shadow:
        extra["make_env"] = lambda: spec.make(**spec.planning_kwargs(EnvOptions(), False))
    if "canonical" in row.options:
        extra["canonical"] = spec.canonical_action
    config = preset_config(config, preset, lm, spec.fast_preset)
    return build_world_model(method, lm, config, preset=resolve_preset(preset, lm), parser=spec.factorizer,
                             library=library, **extra)


def agent(name: str, lm: Any, *, env: str, **options: Any) -> Agent:
    """An agent ``name`` on environment ``env`` (the Python face: ``worldevolver.agent``).

    Args:
        lm: the backbone ``dspy.LM`` (None for the scripted expert).
        **options: :class:`~worldevolver.evals.runs.spec.AgentSpec` fields (``layout="completion"``, ``max_tokens``).
    """
    return agent_of(AgentSpec(name=name, **options), lm, get_spec(env))
