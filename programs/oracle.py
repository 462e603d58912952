"""Oracle world models for the oracle study (none / noisy / perfect foresight).

* ``oracle``: the TRUE next observation. Neither simulator offers save/restore, so the
  oracle keeps a SECOND simulator instance of the same environment, resets it to the
  query's task, replays the episode's executed actions (``query.history``) and then the
  candidate action, and returns what the simulator printed. Exact because both simulators
  are deterministic given task and action sequence; costs one reset plus t + 1 steps per
  call (results are memoised per (task, action sequence)).
* ``noisy-oracle``: the true observation, except that with probability ``corruption_rate``
  (default 0.3) it returns the true next observation of a *different* admissible action
  (a plausible but wrong foresight), or ``Nothing happens.`` when there is none. The coin
  is seeded by (seed, trajectory id, step, action), so reruns and resumes agree.

The task id is taken from ``query.trajectory_id`` up to the first ``#`` (the planning loop
sets ``"<task id>#<trial>"``). Both report q = 1 (mean log-prob 0, source ``oracle``), so any
τ ≤ 1 lets them through.
"""

from __future__ import annotations

import hashlib
import random
from typing import Any

from worldevolver.programs.base import Foresight, Query, WorldModelConfig, WorldModelProgram, register_world_model

ENV_KEYS = {"alfworld": "alfworld", "scienceworld": "scienceworld"}
DEFAULT_ENV_KWARGS: dict[str, dict[str, Any]] = {"scienceworld": {"simplifications": "agentboard"}}
NO_EFFECT = "Nothing happens."


def task_of(query: Query) -> str:
    """The task id of a planning query (``trajectory_id`` is ``"<task>#<trial>"``)."""
    return query.trajectory_id.split("#", 1)[0]


@register_world_model("oracle")
class OracleWorldModel(WorldModelProgram):
    """Perfect foresight from a second simulator (see module docstring).

    Args:
        lm: unused.
        config: its ``env_name`` picks the simulator when ``env`` is not given.
        env: a simulator instance to use as the shadow (must not be the one the agent acts in),
            or None to build one with :func:`~worldevolver.evals.envs.get_env`.
        env_kwargs: keyword arguments for that simulator (default: ScienceWorld's AgentBoard simplifications).
    """

    uses_llm = False

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None, env: Any = None,
                 env_kwargs: dict[str, Any] | None = None):
        super().__init__(lm, config)
        self.env_key = ENV_KEYS.get(self.config.env_name.lower(), self.config.env_name.lower())
        self.env_kwargs = env_kwargs if env_kwargs is not None else DEFAULT_ENV_KWARGS.get(self.env_key, {})
        self._shadow = env
        self._memo: dict[tuple[str, tuple[str, ...]], tuple[str, list[str]]] = {}
        self.n_replayed_steps = 0

    @property
    def shadow(self) -> Any:
        """The second simulator (built on first use)."""
        if self._shadow is None:
            from worldevolver.evals.envs import get_env

            self._shadow = get_env(self.env_key, **self.env_kwargs)
        return self._shadow

    def outcome(self, task: str, actions: list[str]) -> tuple[str, list[str]]:
        """(observation after the last action, admissible actions before it) when replaying ``actions``."""
        key = (task, tuple(actions))
        if key not in self._memo:
            env = self.shadow
            start = env.reset(task)
            observation, admissible = start.observation, list(start.admissible_actions)
            for action in actions:
                admissible = env.admissible_actions()
                observation = env.step(action).observation
                self.n_replayed_steps += 1
            self._memo[key] = (observation, admissible)
            if len(self._memo) > 256:
                self._memo.pop(next(iter(self._memo)))
        return self._memo[key]

    def true_next(self, query: Query) -> tuple[str, list[str]]:
        actions = [action for _, action in query.history] + [query.action]
        return self.outcome(task_of(query), actions)

    def _predict(self, query: Query) -> Foresight:
        observation, _ = self.true_next(query)
        return Foresight(method=self.name, prediction=observation, confidence=1.0, mean_logprob=0.0,
                         confidence_source="oracle", llm_calls=0)

    def close(self) -> None:
        """Close the shadow simulator."""
        if self._shadow is not None:
            self._shadow.close()
            self._shadow = None


@register_world_model("noisy-oracle")
class NoisyOracleWorldModel(OracleWorldModel):
    """The oracle with a seeded corruption rate (see module docstring)."""

    def __init__(self, lm: Any = None, config: WorldModelConfig | None = None, env: Any = None,
                 env_kwargs: dict[str, Any] | None = None, corruption_rate: float = 0.3, seed: int = 42):
        super().__init__(lm, config, env=env, env_kwargs=env_kwargs)
        if not 0.0 <= corruption_rate <= 1.0:
            raise ValueError(f"corruption_rate must be in [0, 1], got {corruption_rate}")
        self.corruption_rate = corruption_rate
        self.seed = seed

    def _rng(self, query: Query) -> random.Random:
        key = f"{self.seed}|{query.trajectory_id}|{query.step}|{query.action}".encode()
        return random.Random(int.from_bytes(hashlib.sha256(key).digest()[:8], "big"))

    def _predict(self, query: Query) -> Foresight:
        observation, admissible = self.true_next(query)
        rng = self._rng(query)
        corrupted = rng.random() < self.corruption_rate
        if corrupted:
            others = [a for a in admissible if a != query.action]
            if others:
                other = rng.choice(others)
                history = [action for _, action in query.history]
                observation, _ = self.outcome(task_of(query), [*history, other])
            else:
                observation = NO_EFFECT
        return Foresight(method=self.name, prediction=observation, confidence=1.0, mean_logprob=0.0,
                         confidence_source="oracle", llm_calls=0, extra={"corrupted": corrupted})
