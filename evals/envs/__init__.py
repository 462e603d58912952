"""Text environments behind one typed interface, one folder and one :class:`EnvSpec` each, registered by name."""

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
from worldevolver.evals.envs.registry import ENVIRONMENTS, get_env, get_spec, list_envs, resolve_shipped_set
from worldevolver.evals.envs.spec import EnvOptions, EnvSpec

__all__ = [
    "ENVIRONMENTS",
    "MAX_ACTION_CHARS",
    "DataRootError",
    "EnvError",
    "EnvNotResetError",
    "EnvOptions",
    "EnvReset",
    "EnvSpec",
    "EnvStep",
    "InvalidActionError",
    "JavaNotFoundError",
    "TextEnv",
    "UnknownEnvError",
    "UnknownTaskError",
    "UnknownVariationError",
    "get_env",
    "get_spec",
    "list_envs",
    "resolve_shipped_set",
    "validate_action",
]
