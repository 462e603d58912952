"""Text environments behind one typed interface, registered by name."""

from worldevolver.evals.envs.base import MAX_ACTION_CHARS, EnvReset, EnvStep, TextEnv, validate_action
from worldevolver.evals.envs.errors import (
    DataRootError,
    EnvError,
    EnvNotResetError,
    InvalidActionError,
    JavaNotFoundError,
    UnknownEnvError,
    UnknownTaskError,
    UnknownVariationError,
)
from worldevolver.evals.envs.registry import get_env, list_envs, register_env

__all__ = [
    "MAX_ACTION_CHARS",
    "DataRootError",
    "EnvError",
    "EnvNotResetError",
    "EnvReset",
    "EnvStep",
    "InvalidActionError",
    "JavaNotFoundError",
    "TextEnv",
    "UnknownEnvError",
    "UnknownTaskError",
    "UnknownVariationError",
    "get_env",
    "list_envs",
    "register_env",
    "validate_action",
]
