"""The options every run config shares: failure policy, the preset resolved once, the world model's knobs.

:class:`RunConfigBase` is what ``predict``, ``plan`` and ``oracle-study`` share (how failures end a run,
the HTTP timeout, ``preset`` resolved at validation); :class:`WorldModelOptions` the world-model options
``predict`` and ``plan`` share, with budgets resolved by preset. Each runner turns its config into a
:class:`~worldevolver.evals.runs.spec.RunSpec` for the assembly.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, Field, PrivateAttr, model_validator
from pydantic.fields import FieldInfo

from worldevolver.evals.envs.registry import get_spec
from worldevolver.evals.runs.spec import RawmKey
from worldevolver.programs.config import (
    PRESET_BUDGETS,
    WorldModelConfig,
    is_local,
    preset_config,
    preset_line,
    resolve_preset,
)

OFFLINE_EMBEDDERS = ("none", "minilm", "local")


class RunConfigBase(BaseModel):
    """What the run configs (``PredictConfig``, ``PlanConfig``, ``OracleStudyConfig``) share: how failures end a
    run, requests in flight, and ``preset`` resolved at validation.

    ``auto`` becomes the preset it stands for on the config's ``model``
    (:func:`~worldevolver.programs.config.resolve_preset`), so the run config, the checkpoint and
    the summary hold ``fast`` or ``paper``; :meth:`announce_preset` prints the resolution once,
    when the runner builds its components. ``--embedder-api-base`` is refused without a litellm
    ``--embedder``, ``--max-connections`` above 1 on the embedded ``local/`` model (single-threaded,
    in-process). ``max_connections`` changes no record, so it is not part of a run's identity.
    """

    force_new: bool = Field(False, description="delete this run folder's records, checkpoint and summary, start over")
    allow_failures: bool = Field(False, description="exit 0 even when predictions or agent steps failed (the count "
                                                    "is printed)")
    max_consecutive_failures: int = Field(
        5, ge=0, description="stop after N failed predictions or agent steps in a row (0: never)")
    timeout: float | None = Field(None, gt=0, description="seconds before one HTTP call to the model is abandoned "
                                                          "(transient: retried, then a failure); default: from the "
                                                          "call's max_tokens and prompt, at least 30")
    max_connections: int = Field(
        1, ge=1, description="LLM requests in flight at once from this process (a served backbone): independent "
                             "calls of a chain overlap, and a grid runs up to N chains at once; records are those "
                             "of a serial run")

    _requested_preset: str = PrivateAttr("")

    @model_validator(mode="after")
    def _resolve_preset(self) -> Any:
        self._requested_preset = self.preset
        self.preset = resolve_preset(self.preset, self.model)
        if self.embedder_api_base and (self.embedder or "none").lower() in OFFLINE_EMBEDDERS:
            raise ValueError(f"--embedder-api-base needs a litellm embedding model (--embedder {self.embedder!r})")
        if self.max_connections > 1 and is_local(self.model):
            raise ValueError(f"--max-connections {self.max_connections} needs a served backbone: {self.model} runs "
                             "in-process, one request at a time (use --workers N for parallel chains)")
        return self

    def announce_preset(self) -> None:
        """Print ``preset auto -> <preset> (backbone <model>)`` to stderr when the preset asked was ``auto``."""
        line = preset_line(self._requested_preset, self.model)
        if line:
            print(line, file=sys.stderr)


ENV_TUNED = ("k_episodic", "rules_order", "card_state_words", "memo_min_agree")
"""The options whose default under ``fast`` is the environment's (``EnvSpec.fast_preset``), resolved at validation."""


def env_fast_preset(env: str) -> Mapping[str, Any]:
    """The ``fast`` settings of environment ``env`` (its ``EnvSpec.fast_preset``).

    Raises:
        ValueError: an unknown environment (one line listing the known ones).
    """
    try:
        return get_spec(env).fast_preset
    except KeyError as exc:
        raise ValueError(str(exc)) from None


RUN_SEED_STRIDE = 1000
WORLD_MODEL_OPTIONS = ("k_episodic", "k_semantic", "history_turns", "card_state_words", "card_observation_words",
                       "memo_min_agree", "retrieved_token_budget", "rules_token_budget", "rules_overflow",
                       "rules_order", "token_counter", "paragraph_stop")
"""The :class:`WorldModelConfig` fields that :class:`WorldModelOptions` sets (each defined once, there)."""


def wm_option(name: str, default: Any = ..., description: str | None = None) -> Any:
    """The :class:`WorldModelConfig` field ``name`` as a run option: its type constraints, default and help,
    optionally with its own default (None: the preset's) or help."""
    overrides: dict[str, Any] = {} if default is ... else {"default": default}
    if description:
        overrides["description"] = description
    return FieldInfo.merge_field_infos(WorldModelConfig.model_fields[name], **overrides)


class WorldModelOptions(RunConfigBase):
    """The world-model options ``predict`` and ``plan`` share (one option set), budgets resolved by preset.

    A budget left unset takes the resolved preset's value (``programs.config.PRESET_BUDGETS``), and an
    option of :data:`ENV_TUNED` left unset the preset's for this config's environment (under ``fast``
    its ``EnvSpec.fast_preset``), so the run config, the checkpoint and the summary hold the number
    used; ``0`` means no cap.
    Subclasses name their own budget fields in ``preset_fields`` (field -> ``PRESET_BUDGETS`` key).
    ``run_seed`` r shifts every sampling seed by ``RUN_SEED_STRIDE`` × r and the task order (see
    ``docs/protocol.md``): three runs with seeds 0, 1, 2 are three different complete runs.
    """

    preset_fields: ClassVar[dict[str, str]] = {}

    k_episodic: int | None = wm_option(
        "k_episodic", None, "k_ME, retrieved transitions per prediction (default: paper 5; fast: the environment's)")
    k_semantic: int = wm_option("k_semantic")
    history_turns: int = wm_option("history_turns")
    card_state_words: int | None = wm_option(
        "card_state_words", description="words kept of each retrieved card's state (default: paper whole; fast: the "
                                        "environment's, 6 or 12)")
    card_observation_words: int | None = wm_option("card_observation_words")
    memo_min_agree: int | None = wm_option(
        "memo_min_agree", None, "worldevolver-memo: exact-action records that must agree to answer from memory "
                                "(default: paper 2; fast: the environment's)")
    decoder: Literal["plain", "lookup"] = Field(
        "plain", description="embedded model's decoder: plain, or lookup (prompt-lookup drafts; the same output, "
                             "on a flash-attention context)")
    embedder: str | None = Field(
        "minilm", description="cosine metric and RAWM-phi embeddings: minilm (offline), none, or a litellm "
                              "embedding model (openai/..., hosted_vllm/...)")
    embedder_api_base: str | None = Field(
        None, description="endpoint of a self-hosted embedding server (with a litellm --embedder)")
    embedder_batch_size: int | None = Field(
        None, ge=1, description="texts per embedding request (a litellm --embedder; each request gets --timeout)")
    rawm_key: RawmKey = Field(
        "state-action", description="RAWM-phi library key: (state, action), or the authors' (state, action, next "
                                    "state) for the library side (queries: state, action)")
    retrieved_token_budget: int | None = Field(
        None, ge=0, description="token cap of the retrieved cards (0: none; default: paper none, fast 1500)")
    rules_token_budget: int | None = Field(
        None, ge=0, description="token cap of the rules block (0: none; default: paper none, fast 400)")
    rules_overflow: Literal["skip", "stop"] = wm_option("rules_overflow")
    rules_order: Literal["ranked", "stable"] | None = wm_option(
        "rules_order", None, "rules by evidence with their scores (ranked, the paper) or in creation order without "
                             "scores (stable) (default: paper ranked; fast: the environment's)")
    token_counter: Literal["approx", "backbone"] | None = Field(
        None, description="budget token counts: approx (words x 1.3) or backbone (its tokenizer; litellm's "
                          "token_counter); default: paper backbone, fast approx")
    paragraph_stop: bool = wm_option("paragraph_stop")
    run_seed: int = Field(0, ge=0, description="shift every sampling seed and the task order (three complete "
                                               "runs: 0, 1, 2)")

    @model_validator(mode="after")
    def _resolve_budgets(self) -> Any:
        preset = resolve_preset(self.preset, self.model)
        budgets = PRESET_BUDGETS[preset]
        names = {"retrieved_token_budget": "retrieved_token_budget", "rules_token_budget": "rules_token_budget",
                 "token_counter": "token_counter", **self.preset_fields}
        for field, key in names.items():
            if getattr(self, field) is None:
                value = budgets[key]
                setattr(self, field, 0 if value is None else value)
        tuned = preset_config(WorldModelConfig(), preset, self.model, env_fast_preset(self.env))
        for field in ENV_TUNED:
            if getattr(self, field) is None:
                setattr(self, field, getattr(tuned, field))
        return self

    def world_model_settings(self) -> dict[str, Any]:
        """The :class:`WorldModelConfig` fields these options set (0 budgets: no cap)."""
        settings: dict[str, Any] = {name: getattr(self, name) for name in WORLD_MODEL_OPTIONS}
        for name in ("retrieved_token_budget", "rules_token_budget"):  # 0 on the command line: no cap
            settings[name] = settings[name] or None
        for name in ("card_state_words", "card_observation_words"):  # unset: the preset's
            if settings[name] is None:
                del settings[name]
        return settings

    def shifted_seed(self, seed: int) -> int:
        """``seed`` shifted by this run's ``run_seed``."""
        return seed + RUN_SEED_STRIDE * self.run_seed


    def world_model_config(self, **explicit: Any) -> WorldModelConfig:
        """The world model's config: these options, then ``explicit`` fields (None values skipped), then
        the resolved preset's layout and card words for every field still unset (on this config's model)."""
        settings = {**self.world_model_settings(), **{k: v for k, v in explicit.items() if v is not None}}
        return preset_config(WorldModelConfig(**settings), self.preset, self.model)
