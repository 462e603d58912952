"""Command-line options generated from pydantic models, and the LM options every LLM-calling subcommand takes.

A config model is the single source of an option: its field name gives the flag (``k_episodic`` →
``--k-episodic``), its type the parser (``Literal`` → ``choices``, ``bool`` → a flag), its default the
default and ``Field(description=...)`` the help. :func:`add_model_options` adds the options to an
``argparse`` parser and :func:`model_from_args` builds the model back from the parsed namespace.
Per-field hints that a type cannot say go in ``Annotated[T, Cli(...)]``::

    class RunConfig(BaseModel):
        data: str = Field(description="input file")
        limit: int | None = Field(None, ge=1, description="at most N items")
        task_ids: Annotated[list[str] | None, Cli(flag="--task-id")] = Field(None, description="repeatable")
        progress: bool = Field(True, description="show a progress bar")

    add_model_options(parser, RunConfig)       # --data, --limit, --task-id (append), --progress/--no-progress
    config = model_from_args(RunConfig, parser.parse_args(argv))

A field without a default is not ``required`` at the argparse level (so that flags like
``--list-methods`` work alone); :func:`model_from_args` reports it missing in one line instead.
"""

from __future__ import annotations

import argparse
import types
import typing
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, Field
from pydantic.fields import FieldInfo

from worldevolver.lm.factory import DEFAULT_CACHE_DIR, DEFAULT_MODEL, LMConfig
from worldevolver.lm.replay import CacheMode


@dataclass(frozen=True)
class Cli:
    """Command-line hints of one field, given as ``Annotated[T, Cli(...)]``.

    Attributes:
        flag: the option string, when it is not ``--<field-name>`` (``"--task-id"`` for ``task_ids``).
        group: fields naming the same group are mutually exclusive on the command line.
        choices: the allowed values of a field typed wider than a ``Literal``, or a function returning
            them when the parser is built (a registry's ``list_envs``).
    """

    flag: str | None = None
    group: str | None = None
    choices: Sequence[Any] | Callable[[], Sequence[Any]] | None = None


class MissingOptionError(ValueError):
    """A required option was not given (one line, for the CLI's error handler)."""


def option_flag(name: str, field: FieldInfo, prefix: str = "") -> str:
    """The option string of a field: its :class:`Cli` flag, else ``--<prefix><name>`` in kebab case."""
    hint = _hint(field)
    return hint.flag if hint.flag else "--" + f"{prefix}{name}".replace("_", "-")


def add_model_options(parser: argparse.ArgumentParser, model: type[BaseModel], *, exclude: Collection[str] = (),
                      prefix: str = "") -> None:
    """Add one option per field of ``model`` (except ``exclude``) to ``parser``.

    Args:
        parser: the parser (or subcommand parser) to extend.
        model: the pydantic model whose fields become options.
        exclude: field names that get no option.
        prefix: prepended to every flag and destination (``prefix="lm_"``: ``--lm-model`` → ``args.lm_model``).
    """
    groups: dict[str, Any] = {}
    for name, field in model.model_fields.items():
        if name in exclude:
            continue
        hint = _hint(field)
        target: Any = parser
        if hint.group is not None:
            if hint.group not in groups:
                groups[hint.group] = parser.add_mutually_exclusive_group()
            target = groups[hint.group]
        default = None if field.is_required() else field.get_default(call_default_factory=True)
        help_text = field.description.replace("%", "%%") if field.description else None  # argparse formats help
        kwargs: dict[str, Any] = {"dest": f"{prefix}{name}", "default": default, "help": help_text}
        base = _without_none(field.annotation)
        if base is bool:
            kwargs["action"] = argparse.BooleanOptionalAction if default else "store_true"
            kwargs["default"] = bool(default)
        elif typing.get_origin(base) is list:
            (item,) = typing.get_args(base)
            kwargs.update(action="append", type=_scalar(item))
        elif typing.get_origin(base) is Literal:
            choices = typing.get_args(base)
            kwargs.update(choices=choices, type=type(choices[0]))
        else:
            kwargs["type"] = _scalar(base)
        if hint.choices is not None:
            kwargs["choices"] = tuple(hint.choices() if callable(hint.choices) else hint.choices)
        target.add_argument(option_flag(name, field, prefix), **kwargs)


def model_from_args(model: type[BaseModel], args: argparse.Namespace, *, prefix: str = "", **overrides: Any) -> Any:
    """An instance of ``model`` from the options :func:`add_model_options` added, then ``overrides``.

    Fields without an option (excluded when the options were added) take their defaults.

    Raises:
        MissingOptionError: naming every required option that was not given.
        pydantic.ValidationError: for values the model rejects.
    """
    given = vars(args)
    values = {name: given[f"{prefix}{name}"] for name in model.model_fields if f"{prefix}{name}" in given}
    values.update(overrides)
    missing = [option_flag(name, field, prefix) for name, field in model.model_fields.items()
               if field.is_required() and values.get(name) is None]
    if missing:
        raise MissingOptionError(f"missing required option{'s' if len(missing) > 1 else ''}: {', '.join(missing)}")
    return model(**values)


def _hint(field: FieldInfo) -> Cli:
    return next((m for m in field.metadata if isinstance(m, Cli)), Cli())


def _without_none(annotation: Any) -> Any:
    """``T`` of ``T | None`` (``Optional[T]``); other annotations unchanged."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def _scalar(annotation: Any) -> Any:
    base = _without_none(annotation)
    if base in (str, int, float):
        return base
    raise TypeError(f"no command-line parser for fields of type {annotation!r}")


# -- the LM options -----------------------------------------------------------------------------------------------
_LM_DEFAULTS = LMConfig.model_fields


class LMOptions(BaseModel):
    """The backbone and record/replay options of every LLM-calling subcommand (defaults: :class:`LMConfig`'s)."""

    model: str = Field(DEFAULT_MODEL, description="litellm model string: local/gemma-3-270m (embedded), "
                                                   "openai/..., hosted_vllm/...")
    api_base: str | None = Field(_LM_DEFAULTS["api_base"].default,
                                 description="endpoint for self-hosted servers (hosted_vllm/)")
    temperature: float = Field(_LM_DEFAULTS["temperature"].default, description="sampling temperature (paper: 0)")
    top_p: float = Field(_LM_DEFAULTS["top_p"].default, description="nucleus mass (paper: 0.5)")
    seed: int = Field(_LM_DEFAULTS["seed"].default, description="sampling seed (paper: 42)")
    max_tokens: int = Field(_LM_DEFAULTS["max_tokens"].default, description="completion budget per call")
    cache_mode: CacheMode = Field("live", description="live: call the model; record: call and store; "
                                                      "replay: serve only from the store")
    cache_dir: str | None = Field(str(DEFAULT_CACHE_DIR), description="record/replay store directory")


def lm_option(name: str, default: Any = ..., description: str | None = None) -> Any:
    """The :class:`LMOptions` field ``name`` for another config (optionally with its own default or help)."""
    source = LMOptions.model_fields[name]
    return Field(source.default if default is ... else default, description=description or source.description)


def add_lm_options(parser: argparse.ArgumentParser, *, exclude: Collection[str] = ()) -> None:
    """Add the :class:`LMOptions` (except ``exclude``, e.g. those a subcommand's config already defines)."""
    add_model_options(parser, LMOptions, exclude=exclude)


def lm_from_args(args: argparse.Namespace) -> Any:
    """Configure record/replay and build the ``dspy.LM`` the :class:`LMOptions` in ``args`` describe."""
    from worldevolver.lm.factory import configure_cache, make_lm

    options = model_from_args(LMOptions, args)
    configure_cache(options.cache_mode, options.cache_dir)
    return make_lm(options.model, api_base=options.api_base, temperature=options.temperature, top_p=options.top_p,
                   seed=options.seed, max_tokens=options.max_tokens)
