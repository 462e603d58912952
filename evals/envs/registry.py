"""Choose an environment by name: ``get_env("alfworld", **kw)``."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from worldevolver.evals.envs.base import TextEnv
from worldevolver.evals.envs.errors import UnknownEnvError

EnvFactory = Callable[..., TextEnv]

# name -> "module:attribute"; imported on first use so heavy simulators load lazily.
_REGISTRY: dict[str, str | EnvFactory] = {
    "alfworld": "worldevolver.evals.envs.alfworld_env:AlfWorldEnv",
    "scienceworld": "worldevolver.evals.envs.scienceworld_env:ScienceWorldTextEnv",
}


def register_env(name: str, factory: str | EnvFactory) -> None:
    """Register ``factory`` (a callable or a ``"module:attr"`` path) under ``name``."""
    _REGISTRY[name] = factory


def list_envs() -> list[str]:
    """Registered environment names, sorted."""
    return sorted(_REGISTRY)


def _resolve(factory: str | EnvFactory) -> EnvFactory:
    if callable(factory):
        return factory
    module, _, attr = factory.partition(":")
    return getattr(importlib.import_module(module), attr)


def get_env(name: str, **kwargs: object) -> TextEnv:
    """Build the environment registered as ``name``.

    Raises:
        UnknownEnvError: ``name`` is not registered (the message lists the names that are).
    """
    if name not in _REGISTRY:
        raise UnknownEnvError(f"unknown environment {name!r}; registered: {', '.join(list_envs())}")
    return _resolve(_REGISTRY[name])(**kwargs)
