"""The oracle-study runner: one resumable cell per world model, then the study summary and its figure.

See :mod:`worldevolver.evals.oracle_study.steps` for the protocol. Cells run one after the other in
``world_models`` order, each in ``DIR/<world model>/`` (its own :class:`~worldevolver.evals.runs.folder.RunDir`:
identity = the study's options that change results, the world model and the data's SHA-256; a
checkpoint after every step, memories included). Re-running the same command resumes every
cell where it stopped; adding a world model to the list runs only the new cell; a larger
``--limit`` extends every cell. The agent's draft of a step is drawn once and stored in
``DIR/drafts/drafts.jsonl`` (one :class:`DraftRecord` per step, a run folder of its own whose identity
is the agent's side of the options), and every cell, in this process or a later one, reads it from
there: the embedded model is not bit-for-bit repeatable across processes (llama.cpp's prompt-cache
reuse changes near-tie greedy tokens), and a paired comparison needs the very same drafts.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from worldevolver.evals.assembly.build import assemble
from worldevolver.evals.datasets.names import resolve_data
from worldevolver.evals.datasets.word2world import load_word2world
from worldevolver.evals.envs.registry import get_spec
from worldevolver.evals.oracle_study import metrics as osm
from worldevolver.evals.oracle_study.config import OracleStudyConfig
from worldevolver.evals.oracle_study.steps import STEPS, OracleStepRecord, study_step, study_steps, view_of
from worldevolver.evals.runs.folder import FailureStreak, RunDir, RunStopped, check_cache_dir
from worldevolver.evals.runs.options import env_fast_preset
from worldevolver.evals.runs.progress import Progress
from worldevolver.evals.runs.spec import NO_WORLD_MODEL, AgentSpec, LibrarySpec, RunSpec, WorldModelSpec, cell_tau
from worldevolver.evals.runs.state import NOT_IDENTITY, config_defaults, folder_digest, run_identity
from worldevolver.lm.factory import LMConfig
from worldevolver.lm.replay import CorruptCacheError, ProviderError, ReplayMissError
from worldevolver.memory.store import write_json_atomic
from worldevolver.programs.agents import Agent, AgentDecision
from worldevolver.programs.base import WorldModelProgram
from worldevolver.programs.config import WorldModelConfig, preset_config
from worldevolver.programs.methods import method_of

FIGURE = "oracle_study.png"
CELL_SUMMARY = "cell_summary.json"
DRAFTS_DIR, DRAFTS = "drafts", "drafts.jsonl"
WM_ONLY = frozenset({"world_models", "tau", "foresight", "corruption_rate", "wm_max_tokens", "embedder",
                     "embedder_api_base"})


class DraftRecord(BaseModel):
    """The agent's draft of one step (one JSON line of ``drafts/drafts.jsonl``), shared by every cell."""

    index: int
    trajectory_id: str
    step: int
    decision: AgentDecision


def resolve_study_tau(cfg: OracleStudyConfig, world_model: str) -> float | None:
    """τ of a cell: ``--tau``; else the paper's τ for the gated methods (unless ``--foresight always``); else None."""
    return cell_tau(env=cfg.env, agent=cfg.agent, model=cfg.model, world_model=world_model,
                    foresight=cfg.foresight, tau=cfg.tau)


def study_spec(cfg: OracleStudyConfig, data: str, world_model: str | None = None) -> RunSpec:
    """The agent of the study (``world_model`` None), or the world model of one of its cells."""
    lm = LMConfig(model=cfg.model, api_base=cfg.api_base, top_p=cfg.top_p, timeout=cfg.timeout)
    common = {"env": cfg.env, "lm": lm, "cache_mode": cfg.cache_mode, "cache_dir": cfg.cache_dir,
              "max_connections": cfg.max_connections}
    layout = cfg.layout or preset_config(WorldModelConfig(), cfg.preset, cfg.model).layout
    if world_model is None:
        return RunSpec(**common, agent=AgentSpec(
            name=cfg.agent, layout=layout, max_tokens=cfg.agent_max_tokens,
            history_token_budget=cfg.history_token_budget, top_p=cfg.top_p, temperature=cfg.temperature,
            seed=cfg.seed))
    row = method_of(world_model)
    library = None
    if row.needs_library:  # its fixed library is the evaluation set, as in predict
        library = LibrarySpec(data=data, env=cfg.env, embedder=cfg.embedder, embedder_api_base=cfg.embedder_api_base)
    settings = {"tau": resolve_study_tau(cfg, world_model), "max_tokens": cfg.wm_max_tokens,
                **({"layout": cfg.layout} if cfg.layout else {})}
    config = preset_config(WorldModelConfig(**settings), cfg.preset, cfg.model if row.uses_llm else None,
                           env_fast_preset(cfg.env))
    return RunSpec(**common, world_model=WorldModelSpec(
        method=world_model, preset=cfg.preset, config=config, library=library, shadow="builder",
        corruption_rate=cfg.corruption_rate))


class OracleStudyRun:
    """One study writing into ``config.out``.

    Args:
        config: the study's settings.
        agent: a pre-built agent (tests); built from ``config`` when None.
        world_models: pre-built world models by name (tests); the others are built from ``config``.
        make_env: builds the oracles' shadow simulator (tests); default the spec's builder simulator.
    """

    def __init__(self, config: OracleStudyConfig, agent: Any = None, world_models: dict[str, Any] | None = None,
                 make_env: Callable[[], Any] | None = None):
        self.config = config
        self.out = Path(config.out or ".")
        self.spec = get_spec(config.env)
        self._agent, self._world_models, self._make_env = agent, dict(world_models or {}), make_env
        self._lm: Any = None
        self._data = ""
        self._drafts: list[AgentDecision] = []
        self._drafts_dir: RunDir | None = None
        self._drafts_writer: Any = None
        self.failed_steps = 0

    # -- components ----------------------------------------------------------------------------------------------
    def agent(self) -> Agent:
        """The study's agent (built once, by the assembly)."""
        if self._agent is None:
            parts = assemble(study_spec(self.config, self._data))
            self._agent, self._lm = parts.agent, parts.lm
        return self._agent

    def world_model(self, name: str) -> WorldModelProgram | None:
        """The world model of cell ``name`` (None for ``none``), on the agent's backbone."""
        if name in self._world_models:
            return self._world_models[name]
        if name == NO_WORLD_MODEL:
            return None
        uses_llm = method_of(name).uses_llm
        if uses_llm and self._lm is None:
            self.agent()
        parts = assemble(study_spec(self.config, self._data, name), lm=self._lm if uses_llm else None,
                         make_shadow=self._make_env)
        return parts.world_model

    # -- run -----------------------------------------------------------------------------------------------------
    def run(self) -> osm.OracleStudySummary:
        """Run (or resume) every cell, write ``summary.json`` and the figure; returns the summary."""
        cfg = self.config
        logging.getLogger("dspy.clients.lm").setLevel(logging.ERROR)
        self._data = data = resolve_data(cfg.data)
        loaded = load_word2world(data)
        if loaded.skipped:
            print(f"skipped {len(loaded.skipped)} malformed record(s) of {cfg.data}: {loaded.skipped[:3]}",
                  file=sys.stderr)
        steps = study_steps(loaded.trajectories, cfg.limit)
        if not steps:
            raise ValueError(f"{cfg.data} holds no transitions")
        if any(n != NO_WORLD_MODEL and method_of(n).needs_shadow for n in cfg.world_model_list):
            missing = sorted({t.id for t, _ in steps if not t.extra.get("task_id")})
            if missing:
                raise ValueError(f"the oracles replay the teacher in the simulator and need each record's 'task_id'; "
                                 f"{len(missing)} record(s) have none (first: {missing[0]})")
        for name in cfg.world_model_list:  # a cell that cannot start stops the study before any cell runs
            resolve_study_tau(cfg, name)
        top = RunDir(self.out)
        cfg.announce_preset()
        self._drafts_dir = drafts = RunDir(self.out / DRAFTS_DIR)
        with top.lock(), drafts.lock():
            identity = run_identity(cfg, exclude=NOT_IDENTITY | WM_ONLY, data_sha256=folder_digest(data))
            drafts.begin(identity, force_new=cfg.force_new, defaults=config_defaults(type(cfg)))
            stored, self._drafts_writer = drafts.resume_records(DRAFTS, DraftRecord)
            self._drafts = [r.decision for r in stored]
            cells = {name: self._run_cell(name, data, steps) for name in cfg.world_model_list}
            summary = osm.OracleStudySummary(
                env=cfg.env, agent=cfg.agent, model=cfg.model, data=cfg.data, n_steps=len(steps),
                world_models=cfg.world_model_list, action_accuracy={n: c.action_accuracy for n, c in cells.items()},
                cells=cells, config=cfg.model_dump(mode="json"))
            top.write_summary(summary)
            osm.plot_oracle_study([summary], self.out / FIGURE)
        return summary

    def _identity(self, name: str, data: str) -> dict[str, Any]:
        exclude = NOT_IDENTITY | {"world_models"}
        return run_identity(self.config, exclude=exclude, world_model=name, data_sha256=folder_digest(data))

    def _draft(self, index: int, steps: list[Any]) -> AgentDecision:
        """The stored draft of step ``index`` (drawn, stored and committed first, in step order, when missing)."""
        while len(self._drafts) <= index:
            n = len(self._drafts)
            trajectory, step = steps[n]
            agent = self.agent()
            view = view_of(self.spec, trajectory, step)
            agent.begin(view)
            decision = agent.propose(view)
            self._drafts_writer.write(DraftRecord(index=n, trajectory_id=trajectory.id, step=step.step,
                                                  decision=decision))
            self._drafts.append(decision)
            self._drafts_dir.checkpoint(None, {"drafts_done": n + 1})
        return self._drafts[index]

    def _run_cell(self, name: str, data: str, steps: list[Any]) -> osm.CellSummary:
        cfg = self.config
        check_cache_dir(cfg.cache_mode, cfg.cache_dir)
        run_dir = RunDir(self.out / name)
        with run_dir.lock():
            run_dir.begin(self._identity(name, data), force_new=cfg.force_new, defaults=config_defaults(type(cfg)))
            world_model = self.world_model(name)
            records, file = run_dir.resume_records(STEPS, OracleStepRecord)
            run_dir.load_memories(world_model)
            where = f"the steps done are kept in {run_dir.path}; the next run resumes after the last one"
            writer = FailureStreak(cfg.max_consecutive_failures, "agent steps", where).watch(file)
            progress = Progress(len(steps), f"oracle-study {cfg.env}/{name}", unit="step",
                                initial=min(len(records), len(steps)), mode=cfg.progress)
            try:
                for index in range(len(records), len(steps)):
                    trajectory, step = steps[index]
                    draft = self._draft(index, steps)
                    record = study_step(self.spec, self.agent(), world_model, name, index, trajectory, step, draft)
                    writer.write(record)
                    records.append(record)
                    run_dir.checkpoint(world_model, {"steps_done": len(records)})
                    progress.update(1, acc=sum(r.final_correct for r in records) / len(records))
            except (ReplayMissError, CorruptCacheError, ProviderError) as exc:
                raise RunStopped(f"stopped: {exc}; {len(records)} step(s) of {name} kept in {run_dir.path}; "
                                 "the next run resumes") from exc
            finally:
                progress.close()
                if world_model is not None and hasattr(world_model, "close"):
                    world_model.close()
            records = records[: len(steps)]  # a resumed cell whose earlier --limit was larger reports the first N
            cell = osm.summarize_cell(name, records, include_off_plan=cfg.include_off_plan)
            write_json_atomic(run_dir / CELL_SUMMARY, cell.model_dump(mode="json"))
            run_dir.export_memories(world_model)
            self.failed_steps += sum(r.failed for r in records)
            return cell
