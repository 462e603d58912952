"""Command-line options generated from pydantic models (worldevolver.options)."""

from __future__ import annotations

import argparse
from typing import Annotated, Literal

import pytest
from pydantic import BaseModel, Field, ValidationError

from worldevolver.options import (
    Cli,
    LMOptions,
    MissingOptionError,
    add_lm_options,
    add_model_options,
    lm_option,
    model_from_args,
)


class Demo(BaseModel):
    data: str = Field(description="input file")
    mode: Literal["fast", "slow"] = Field("fast", description="how")
    limit: int | None = Field(None, ge=1, description="at most N")
    ratio: float = 0.5
    task_ids: Annotated[list[str] | None, Cli(flag="--task-id")] = Field(None, description="repeatable")
    tau: Annotated[float | None, Cli(group="tau")] = None
    tau_file: Annotated[str | None, Cli(group="tau")] = None
    color: Annotated[str, Cli(choices=lambda: ["red", "blue"])] = "red"
    progress: bool = Field(True, description="show a bar")
    verbose: bool = False
    hidden: int = 3


def parser_for(model=Demo, **kw) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="demo", exit_on_error=False)
    add_model_options(parser, model, **kw)
    return parser


def test_flags_types_choices_defaults_and_help():
    parser = parser_for(exclude=("hidden",))
    actions = {a.dest: a for a in parser._actions}
    assert actions["data"].option_strings == ["--data"] and actions["data"].required is False
    assert actions["mode"].choices == ("fast", "slow") and actions["mode"].default == "fast"
    assert actions["mode"].help == "how" and actions["limit"].type is int and actions["ratio"].type is float
    assert actions["task_ids"].option_strings == ["--task-id"]
    assert actions["color"].choices == ("red", "blue")
    assert actions["progress"].option_strings == ["--progress", "--no-progress"]
    assert actions["verbose"].option_strings == ["--verbose"] and actions["verbose"].default is False
    assert "hidden" not in actions
    assert [[a.dest for a in g._group_actions] for g in parser._mutually_exclusive_groups] == [["tau", "tau_file"]]
    assert "usage: demo" in parser.format_help()
    args = parser.parse_args(["--data", "x", "--limit", "3", "--task-id", "a", "--task-id", "b", "--no-progress",
                              "--verbose", "--mode", "slow", "--tau", "0.9"])
    demo = model_from_args(Demo, args)
    assert demo == Demo(data="x", mode="slow", limit=3, task_ids=["a", "b"], tau=0.9, progress=False, verbose=True)
    assert model_from_args(Demo, parser.parse_args(["--data", "x"])) == Demo(data="x")


def test_bad_values_are_rejected():
    parser = parser_for()
    with pytest.raises(argparse.ArgumentError, match="not allowed with"):
        parser.parse_args(["--data", "x", "--tau", "0.9", "--tau-file", "t.json"])  # mutually exclusive
    with pytest.raises(argparse.ArgumentError, match="invalid choice"):
        parser.parse_args(["--mode", "medium"])
    with pytest.raises(ValidationError):
        model_from_args(Demo, parser.parse_args(["--data", "x", "--limit", "0"]))


def test_missing_required_options_are_one_line():
    with pytest.raises(MissingOptionError, match=r"^missing required option: --data$"):
        model_from_args(Demo, parser_for().parse_args([]))


def test_prefix_and_overrides():
    parser = parser_for(prefix="demo_")
    args = parser.parse_args(["--demo-data", "x", "--demo-ratio", "0.25"])
    assert args.demo_ratio == 0.25
    assert model_from_args(Demo, args, prefix="demo_", limit=7) == Demo(data="x", ratio=0.25, limit=7)


def test_lm_options_keep_their_flags_and_defaults():
    parser = argparse.ArgumentParser()
    add_lm_options(parser)
    args = parser.parse_args([])
    assert (args.model, args.api_base, args.temperature, args.top_p, args.seed, args.max_tokens, args.cache_mode) == (
        "local/gemma-3-270m", None, 0.0, 0.5, 42, 256, "live")
    assert args.cache_dir.endswith("llm")
    assert model_from_args(LMOptions, parser.parse_args(["--top-p", "0.9"])).top_p == 0.9


def test_lm_option_reuses_a_field_with_its_own_default():
    class Run(BaseModel):
        model: str = lm_option("model")
        max_tokens: int = lm_option("max_tokens", 160)

    assert Run().model == LMOptions().model and Run().max_tokens == 160
    assert Run.model_fields["max_tokens"].description == LMOptions.model_fields["max_tokens"].description
