"""``worldevolver optimize``'s settings (:class:`OptimizeConfig`), importable without DSPy or numpy.

The command line's parser is built from this model alone; the compile itself is
:func:`~worldevolver.evals.optimize.compile.compile_program`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from worldevolver.evals.envs.registry import list_envs
from worldevolver.evals.runs.options import env_fast_preset
from worldevolver.evals.runs.spec import AgentSpec, RunSpec, WorldModelSpec
from worldevolver.lm.factory import LMConfig
from worldevolver.lm.replay import CacheMode
from worldevolver.options import Cli, lm_option
from worldevolver.programs.config import PresetChoice, WorldModelConfig, preset_config, resolve_preset


class OptimizeConfig(BaseModel):
    """Settings of one compile (``worldevolver optimize``'s options); stored in the state file."""

    model_config = ConfigDict(extra="forbid")

    env: Annotated[str, Cli(choices=list_envs)] = Field(description="a registered environment")
    method: str = Field("zero-shot", description="the world model to compile (a registered method)")
    agent: Literal["react", "reflact"] | None = Field(
        None, description="compile this agent instead of a world model (on expert demonstrations)")
    optimizer: Literal["labeled", "bootstrap-rs", "mipro", "gepa"] = Field(
        "labeled", description="labeled, bootstrap-rs, mipro or gepa")
    train: str = Field(description="training data: a Word2World file or shipped set, optionally sliced by "
                                   "trajectory (alfworld-small[:15]); agents: demos or demos[a:b]")
    dev: str | None = Field(None, description="validation data (same forms, apart from --train); bootstrap-rs, mipro "
                                              "and gepa score on it (default: the last fifth of --train's "
                                              "trajectories, held apart from training)")
    limit_train: int | None = Field(None, ge=1, description="at most N training examples")
    limit_dev: int | None = Field(None, ge=1, description="at most N validation examples")
    model: str = lm_option("model")
    api_base: str | None = lm_option("api_base")
    reflection_model: str | None = Field(
        None, description="litellm model string of the LM that proposes instructions (mipro, gepa)")
    reflection_api_base: str | None = Field(None, description="its endpoint")
    reflection_max_tokens: int = Field(1024, ge=1, description="the reflection model's completion budget per call")
    preset: PresetChoice = Field("auto", description="auto, fast or paper, as for predict (stored resolved)")
    layout: Literal["paper", "completion"] | None = Field(None, description="override the preset's prompt layout")
    max_demos: int = Field(4, ge=0, description="k, demos per predictor (labeled and bootstrapped alike)")
    candidates: int = Field(4, ge=1, description="bootstrap-rs: random candidate programs; mipro: candidates")
    trials: int = Field(6, ge=1, description="mipro: search trials")
    max_metric_calls: int = Field(40, ge=1, description="gepa: budget of metric calls")
    threshold: float = Field(0.5, ge=0.0, le=1.0, description="bootstrap: token F1 a demo must reach")
    seed: int = Field(0, description="seed of the optimizers' sampling")
    max_tokens: int = lm_option("max_tokens", 160)
    out: str = Field(description="the compiled program's DSPy JSON state (a .json file)")
    force_new: bool = Field(False, description="overwrite a state file compiled with other settings")
    cache_mode: CacheMode = lm_option("cache_mode")
    cache_dir: str | None = lm_option("cache_dir")
    progress: bool = Field(True, description="show DSPy's progress bars")

    def identity(self) -> dict[str, Any]:
        """What makes two compiles the same (everything but output and display options)."""
        return self.model_dump(exclude={"out", "force_new", "progress", "cache_mode", "cache_dir"})

    def run_spec(self) -> RunSpec:
        """What the assembly builds for this compile: the backbone and the agent or the world model."""
        lm = LMConfig(model=self.model, api_base=self.api_base, max_tokens=self.max_tokens)
        common = {"env": self.env, "lm": lm, "cache_mode": self.cache_mode, "cache_dir": self.cache_dir}
        preset = resolve_preset(self.preset, self.model)
        explicit = {"max_tokens": self.max_tokens, **({"layout": self.layout} if self.layout else {})}
        config = preset_config(WorldModelConfig(**explicit), preset, self.model, env_fast_preset(self.env))
        if self.agent:
            return RunSpec(**common, agent=AgentSpec(name=self.agent, layout=config.layout, max_tokens=128))
        return RunSpec(**common, world_model=WorldModelSpec(method=self.method, preset=preset, config=config))
