"""The planning evaluation (the paper's Table 3 protocol): tasks × L trials of Algorithm 1.

Protocol: tasks come from the planning task sets (ALFWorld: 134 ``valid_unseen`` games,
ScienceWorld: 90 test variations, with the AgentBoard simplifications on by default), in
set order, optionally the first ``tasks``. Each task runs ``trials`` trials (task-major: all
trials of a task, then the next task) of at most ``max_steps`` agent steps. Trial i uses
seed 42 + i; trial 0 samples at temperature 0 (top-p 0.5, the paper's settings), trials ≥ 1
at ``retry_temperature`` (default 0.7) — a greedy backend is deterministic at temperature
0, so without it all trials would be identical. Memories persist across trials and tasks
unless ``reset="task"`` clears them before each task.

Foresight settings: ``world_model="none"`` (no world model); any registered world model
(``itp-i`` runs as ``itp-i-plan``, the multi-step planning form); ``worldevolver`` is gated
by τ (``tau``, else ``tau_file`` keyed by cell, else the paper's table, :data:`PAPER_TAU`)
unless ``foresight="always"`` (the "w/o F_t" variant: τ None). Baselines are always shown
unless ``tau`` is given.

Files in ``out``: ``steps.jsonl`` (one :class:`~worldevolver.programs.planning.StepRecord`
per agent step), ``trials.jsonl`` (one :class:`TrialRecord` per trial), ``state.json``
(checkpoint after every finished trial: record counts and byte offsets; memories in
``episodic.json`` / ``semantic.json``), ``summary.json``. Re-running the same command truncates
both files to the last checkpoint, reloads the memories and continues with the next trial.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field
from tqdm import tqdm

from worldevolver.evals import plan_metrics as pm
from worldevolver.evals.records import JsonlWriter, read_jsonl, write_json_atomic
from worldevolver.lm.replay import ReplayMissError
from worldevolver.programs.planning import StepRecord, run_episode

BASE_SEED = 42
TASKSETS = {"alfworld": "alfworld_valid_unseen", "scienceworld": "scienceworld_test90"}
# The paper's Table of selective-foresight thresholds (env, agent) per backbone family.
PAPER_TAU: dict[str, dict[tuple[str, str], float]] = {
    "gemma": {("alfworld", "react"): 1 - 1e-4, ("scienceworld", "react"): 1 - 1e-4,
              ("alfworld", "reflact"): 1 - 1e-5, ("scienceworld", "reflact"): 1 - 1e-4},
    "gpt": {("alfworld", "react"): 1 - 1e-6, ("scienceworld", "react"): 1 - 1e-4,
            ("alfworld", "reflact"): 1 - 1e-6, ("scienceworld", "reflact"): 1 - 1e-3},
}
GATED_METHODS = ("worldevolver", "worldevolver-memo")


class PlanConfig(BaseModel):
    """Settings of one planning run (also written into its summary)."""

    model_config = ConfigDict(extra="forbid")

    env: Literal["alfworld", "scienceworld"]
    agent: str = "react"
    world_model: str = "none"
    model: str = "local/gemma-3-270m"
    api_base: str | None = None
    preset: Literal["paper", "fast"] = "fast"
    layout: str | None = Field(None, description="agent and world-model prompt layout; default from the preset")
    tasks: int | None = Field(None, ge=1, description="first N tasks of the set")
    task_ids: list[str] | None = None
    trials: int = Field(5, ge=1)
    max_steps: int = Field(30, ge=1)
    reset: Literal["none", "task"] = "none"
    tau: float | None = None
    tau_file: str | None = None
    foresight: Literal["gated", "always"] = "gated"
    expert_p: float = Field(0.0, ge=0.0, le=1.0)
    corruption_rate: float = Field(0.3, ge=0.0, le=1.0, description="noisy-oracle corruption rate")
    retry_temperature: float = 0.7
    top_p: float = 0.5
    agent_max_tokens: int = 128
    wm_max_tokens: int = 160
    history_token_budget: int = 2000
    simplifications: str = Field("agentboard", description="ScienceWorld simplifications (agentboard = on)")
    rawm_data: str | None = Field(None, description="Word2World file whose transitions form RAWM-phi's library")
    alfworld_expert: Literal["walkthrough", "planner"] | None = Field(
        None, description="ALFWorld expert: stored walkthrough, or the PDDL planner (re-plans every step); "
                          "default planner for the expert agent (it recovers from detours), else walkthrough")
    out: str = "runs/plan"
    cache_mode: Literal["live", "record", "replay"] = "live"
    cache_dir: str | None = None
    bootstrap_resamples: int = 10_000
    progress: bool = True


class TrialRecord(BaseModel):
    """One trial of one task (one JSON line of ``trials.jsonl``)."""

    task_id: str
    task_type: str
    difficulty: str = ""
    trial: int
    seed: int
    temperature: float
    won: bool
    progress: float
    final_score: float
    steps: int
    latency_s: float = 0.0


def trial_seed(trial: int) -> int:
    """Trial i samples with seed 42 + i."""
    return BASE_SEED + trial


def trial_temperature(trial: int, retry_temperature: float = 0.7) -> float:
    """Temperature 0 on the first trial, ``retry_temperature`` afterwards."""
    return 0.0 if trial == 0 else retry_temperature


def model_family(model: str) -> str:
    return "gpt" if "gpt" in model.lower() else "gemma"


def cell_key(env: str, agent: str, model: str) -> str:
    """The key of a selective-foresight cell (environment, agent, backbone) in a τ file."""
    return f"{env}|{agent}|{model}"


def resolve_tau(config: PlanConfig) -> float | None:
    """τ of this cell: explicit, from the τ file, the paper's table (gated methods) or None (always shown)."""
    if config.foresight == "always":
        return None
    if config.tau is not None:
        return config.tau
    if config.world_model not in GATED_METHODS:
        return None
    if config.tau_file:
        table = json.loads(Path(config.tau_file).read_text())
        entry = table.get(cell_key(config.env, config.agent, config.model))
        if entry is None:
            raise KeyError(f"{config.tau_file} has no τ for cell ({config.env}, {config.agent}, {config.model})")
        return float(entry["tau"] if isinstance(entry, dict) else entry)
    return PAPER_TAU[model_family(config.model)][(config.env, config.agent)]


def select_tasks(config: PlanConfig) -> list[Any]:
    """The planning tasks of this run (set order)."""
    from worldevolver.evals.datasets.tasksets import load_taskset

    tasks = load_taskset(TASKSETS[config.env])
    if config.task_ids:
        by_id = {t.id: t for t in tasks}
        missing = [i for i in config.task_ids if i not in by_id]
        if missing:
            raise KeyError(f"task ids not in the {config.env} planning set: {missing[:3]}")
        tasks = [by_id[i] for i in config.task_ids]
    return tasks[: config.tasks] if config.tasks else tasks


def build_env(config: PlanConfig) -> Any:
    from worldevolver.evals.envs import get_env

    if config.env == "scienceworld":
        return get_env("scienceworld", simplifications=config.simplifications)
    expert = config.alfworld_expert or ("planner" if config.agent == "expert" else "walkthrough")
    return get_env(config.env, expert=expert)


class PlanRun:
    """One resumable planning run writing into ``config.out``.

    Args:
        config: the run settings.
        env, agent, world_model: pre-built components (tests); built from ``config`` when None.
            Pass ``world_model=False`` to force the no-world-model setting.
    """

    def __init__(self, config: PlanConfig, env: Any = None, agent: Any = None, world_model: Any = None,
                 tasks: list[Any] | None = None):
        self.config = config
        self.out = Path(config.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._env, self._agent, self._world_model, self._tasks = env, agent, world_model, tasks
        self._lm: Any = None

    # -- components ----------------------------------------------------------------------------------------------
    def lm(self) -> Any:
        if self._lm is None:
            from worldevolver.lm.factory import configure_cache, make_lm

            cfg = self.config
            configure_cache(cfg.cache_mode, cfg.cache_dir) if cfg.cache_dir else configure_cache(cfg.cache_mode)
            self._lm = make_lm(cfg.model, api_base=cfg.api_base, top_p=cfg.top_p)
        return self._lm

    def layout(self) -> str:
        from worldevolver.programs.factory import default_layout

        return self.config.layout or default_layout(self.config.preset, self.lm())

    def build_agent(self) -> Any:
        from worldevolver.programs.agents import get_agent

        cfg = self.config
        if cfg.agent == "expert":
            return get_agent("expert", p=cfg.expert_p)
        return get_agent(cfg.agent, lm=self.lm(), env=cfg.env, layout=self.layout(),
                         max_tokens=cfg.agent_max_tokens, history_token_budget=cfg.history_token_budget,
                         top_p=cfg.top_p)

    def build_world_model(self) -> Any:
        import worldevolver.programs.oracle  # noqa: F401  (registers oracle, noisy-oracle)
        from worldevolver.programs.factory import build_world_model

        cfg = self.config
        if cfg.world_model == "none":
            return None
        tau = resolve_tau(cfg)
        if cfg.world_model in ("oracle", "noisy-oracle"):
            from worldevolver.programs.base import WorldModelConfig
            from worldevolver.programs.factory import ENV_NAMES
            from worldevolver.programs.oracle import NoisyOracleWorldModel, OracleWorldModel

            wm_config = WorldModelConfig(env_name=ENV_NAMES[cfg.env], tau=tau)
            env_kwargs = {"simplifications": cfg.simplifications} if cfg.env == "scienceworld" else {}
            if cfg.world_model == "oracle":
                return OracleWorldModel(None, wm_config, env_kwargs=env_kwargs)
            return NoisyOracleWorldModel(None, wm_config, env_kwargs=env_kwargs, corruption_rate=cfg.corruption_rate)
        method = "itp-i-plan" if cfg.world_model == "itp-i" else cfg.world_model
        library = None
        if method == "rawm-phi":
            if not cfg.rawm_data:
                raise ValueError("rawm-phi in planning needs --rawm-data (a Word2World file: its fixed library)")
            from worldevolver.evals.datasets.word2world import load_word2world
            from worldevolver.evals.predict import build_rawm_library, make_embedder

            library = build_rawm_library(load_word2world(cfg.rawm_data).trajectories, make_embedder("minilm"))
        return build_world_model(method, self.lm(), env=cfg.env, preset=cfg.preset, layout=self.layout(), tau=tau,
                                 max_tokens=cfg.wm_max_tokens, library=library)

    # -- checkpointing -------------------------------------------------------------------------------------------
    @staticmethod
    def memories(world_model: Any) -> dict[str, Any]:
        return {name: getattr(world_model, name) for name in ("episodic", "semantic")
                if world_model is not None and getattr(world_model, name, None) is not None}

    def _load_memories(self, world_model: Any) -> None:
        from worldevolver.memory.episodic import EpisodicMemory
        from worldevolver.memory.semantic import SemanticMemory

        current = self.memories(world_model)
        if "episodic" in current and (self.out / "episodic.json").exists():
            world_model.episodic = EpisodicMemory.load(self.out / "episodic.json", labels=current["episodic"].labels)
        if "semantic" in current and (self.out / "semantic.json").exists():
            old = current["semantic"]
            world_model.semantic = SemanticMemory.load(self.out / "semantic.json", critic=old.critic,
                                                       token_budget=old.token_budget)

    def _checkpoint(self, world_model: Any, steps: JsonlWriter, trials: JsonlWriter, n_trials: int) -> None:
        for name, memory in self.memories(world_model).items():
            memory.save(self.out / f"{name}.json")
        write_json_atomic(self.out / "state.json", {"trials_done": n_trials, "steps_bytes": steps.handle.tell(),
                                                     "trials_bytes": trials.handle.tell(),
                                                     "config": self.config.model_dump()})

    # -- run -----------------------------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run (or resume) every task × trial and write ``summary.json``; returns the summary."""
        cfg = self.config
        tasks = self._tasks if self._tasks is not None else select_tasks(cfg)
        env = self._env if self._env is not None else build_env(cfg)
        agent = self._agent if self._agent is not None else self.build_agent()
        world_model = None if self._world_model is False else (
            self._world_model if self._world_model is not None else self.build_world_model())

        state_path = self.out / "state.json"
        state = json.loads(state_path.read_text()) if state_path.exists() else {}
        done = int(state.get("trials_done", 0))
        trials, _ = read_jsonl(self.out / "trials.jsonl", TrialRecord)
        trials = trials[:done]
        if state:
            self._load_memories(world_model)
        steps_writer = JsonlWriter(self.out / "steps.jsonl", truncate_to=int(state.get("steps_bytes", 0)))
        trials_writer = JsonlWriter(self.out / "trials.jsonl", truncate_to=int(state.get("trials_bytes", 0)))
        total = len(tasks) * cfg.trials
        bar = tqdm(total=total, initial=done, desc=f"plan {cfg.env}/{cfg.agent}/{cfg.world_model}", unit="trial",
                   disable=not cfg.progress, dynamic_ncols=True)
        index = 0
        try:
            for task in tasks:
                if index + cfg.trials <= done:
                    index += cfg.trials
                    continue
                if cfg.reset == "task" and world_model is not None and index >= done:
                    world_model.reset()
                for trial in range(cfg.trials):
                    if index < done:
                        index += 1
                        continue
                    record = self._run_trial(env, agent, world_model, task, trial, steps_writer)
                    trials_writer.write(record)
                    trials.append(record)
                    index += 1
                    self._checkpoint(world_model, steps_writer, trials_writer, index)
                    bar.update(1)
                    bar.set_postfix(tasks=len(pm.by_task(trials)), sr=f"{pm.success_best_of_l(trials):.3f}",
                                    refresh=False)
        except ReplayMissError as exc:
            raise SystemExit(f"stopped: {exc}\n{index} trial(s) done in {self.out}; the next run resumes") from exc
        finally:
            steps_writer.close()
            trials_writer.close()
            bar.close()
        steps, _ = read_jsonl(self.out / "steps.jsonl", StepRecord)
        summary = summarize_plan(trials, steps, config=cfg, tau=resolve_tau(cfg) if world_model is not None else None,
                                 n_resamples=cfg.bootstrap_resamples)
        write_json_atomic(self.out / "summary.json", summary)
        return summary

    def _run_trial(self, env: Any, agent: Any, world_model: Any, task: Any, trial: int,
                   steps_writer: JsonlWriter) -> TrialRecord:
        cfg = self.config
        seed, temperature = trial_seed(trial), trial_temperature(trial, cfg.retry_temperature)
        agent.set_sampling(temperature, seed)
        start = time.perf_counter()
        result, _ = run_episode(env, task.id, agent, world_model, trial=trial, max_steps=cfg.max_steps,
                                on_step=steps_writer.write)
        return TrialRecord(task_id=task.id, task_type=task.task_type, difficulty=task.difficulty, trial=trial,
                           seed=seed, temperature=temperature, won=result.won, progress=result.progress,
                           final_score=result.final_score, steps=result.steps,
                           latency_s=time.perf_counter() - start)


def summarize_plan(trials: list[TrialRecord], steps: list[StepRecord], *, config: PlanConfig,
                   tau: float | None = None, n_resamples: int = 10_000) -> dict[str, Any]:
    """Every planning metric of a run (fractions in [0, 1])."""
    lo, hi = pm.success_ci(trials, n_resamples=n_resamples, seed=0)
    p_lo, p_hi = pm.bootstrap_ci(list(pm.task_progress(trials).values()), n_resamples, seed=0)
    strict = config.env == "alfworld"
    return {
        "type": "plan",
        "env": config.env,
        "agent": config.agent,
        "world_model": config.world_model,
        "model": config.model,
        "n_tasks": len(pm.by_task(trials)),
        "n_trials": len(trials),
        "n_steps": len(steps),
        "success_rate": pm.success_best_of_l(trials),
        "success_rate_ci95": [lo, hi],
        "success_at_1": pm.success_at_1(trials),
        "progress_rate": pm.progress_max(trials),
        "progress_rate_ci95": [p_lo, p_hi],
        "progress_definition": ("ScienceWorld score/100, max over steps and trials" if config.env == "scienceworld"
                                else "ALFWorld best fraction of the goal's PDDL conditions satisfied (1.0 on a win; "
                                     "evals/envs/alfworld_progress.py), max over steps and trials"),
        "best_of_l_curve": pm.best_of_l_curve(trials, config.trials),
        "by_task_type": pm.breakdown(trials, "task_type"),
        "by_difficulty": pm.breakdown(trials, "difficulty"),
        "grounding": pm.grounding(steps, strict_admissible=strict),
        "exposure_rate": pm.exposure_rate(steps),
        "action_change_rate": pm.action_change_rate(steps),
        "agent_failures": sum(1 for s in steps if s.failed),
        "overhead": pm.overhead(steps),
        "tau": tau,
        "log_tau": math.log(tau) if tau else None,
        "config": config.model_dump(),
    }
