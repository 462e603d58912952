"""The environments, by name: one table of :class:`~worldevolver.evals.envs.spec.EnvSpec` values.

Adding an environment is one folder under ``evals/envs/`` that exports ``SPEC`` and one line here.
"""

from __future__ import annotations

from importlib import resources

from worldevolver.evals.envs import alfworld, scienceworld, textworld
from worldevolver.evals.envs.base import TextEnv
from worldevolver.evals.envs.errors import UnknownEnvError
from worldevolver.evals.envs.spec import EnvSpec

ENVIRONMENTS: dict[str, EnvSpec] = {
    "alfworld": alfworld.SPEC,
    "scienceworld": scienceworld.SPEC,
    "textworld": textworld.SPEC,
}


def list_envs() -> list[str]:
    """Registered environment names, sorted."""
    return sorted(ENVIRONMENTS)


def get_spec(name: str) -> EnvSpec:
    """The spec of environment ``name``.

    Raises:
        UnknownEnvError: ``name`` is not registered (the message lists the names that are).
    """
    if name not in ENVIRONMENTS:
        raise UnknownEnvError(f"unknown environment {name!r}; registered: {', '.join(list_envs())}")
    return ENVIRONMENTS[name]


def get_env(name: str, **kwargs: object) -> TextEnv:
    """Build the simulator of environment ``name`` (``kwargs`` go to its constructor).

    Raises:
        UnknownEnvError: ``name`` is not registered.
    """
    return get_spec(name).make(**kwargs)


def resolve_shipped_set(alias: str) -> str | None:
    """The path of the transition set shipped as ``alias`` (``alfworld-small``, …), or None if none is."""
    for spec in ENVIRONMENTS.values():
        if alias in spec.shipped_sets:
            return str(resources.files("worldevolver.evals").joinpath("data", spec.shipped_sets[alias]))
    return None
