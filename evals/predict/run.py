"""The prediction evaluation (the paper's Table 2 protocol): stream transitions, predict, score, update.

Protocol: trajectories are streamed in deployment order (file order, or shuffled with
``order_seed``); within a trajectory, steps in order. For each step the method predicts
from the state it is given, is scored, and only then is updated with the real next
observation — prequential, so a transition is never visible to its own prediction.
Memories start empty (or from ``memory``), and ``reset="trajectory"`` clears them per
trajectory. The privileged section of a Word2World system message is stripped by the loader.

Crash safety (:mod:`worldevolver.evals.runs.folder`): each transition is appended to
``transitions.jsonl`` (fsynced) as soon as it is scored; after every completed trajectory the
memories go into a new checkpoint generation and ``state.json`` switches to it, naming the
record count, bytes and hash it covers. Re-running the same command (same options: the run's
identity is checked) verifies the records and memories against the checkpoint, cuts what came
after it and continues, so no transition is lost or duplicated and memory is never ahead of
the records.
"""

from __future__ import annotations

import logging
import random
import sys
import time
from pathlib import Path
from typing import Any

from worldevolver.evals.assembly.build import assemble, make_embedder
from worldevolver.evals.datasets.names import data_slice, data_source, parse_data_slice
from worldevolver.evals.datasets.word2world import Trajectory, TransitionStep, load_word2world
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.evals.runs.folder import FailureStreak, RunDir, RunStopped
from worldevolver.evals.runs.progress import Progress
from worldevolver.evals.runs.records import TRANSITIONS, RecordsMark, TransitionRecord, counts_as_failure
from worldevolver.evals.runs.state import START_OVER, RunStateError
from worldevolver.evals.scoring.metrics import exact_match
from worldevolver.evals.scoring.summary import PredictSummary, summarize
from worldevolver.lm.replay import CorruptCacheError, ProviderError, ReplayMissError
from worldevolver.programs.base import Foresight, Query, UpdateReport, WorldModelProgram
from worldevolver.text import token_f1


def ordered_trajectories(trajectories: list[Trajectory], order_seed: int | None) -> list[Trajectory]:
    """Deployment order: file order, or a seeded shuffle of whole trajectories."""
    order = list(trajectories)
    if order_seed is not None:
        random.Random(order_seed).shuffle(order)
    return order


def run_order_seed(order_seed: int | None, run_seed: int) -> int | None:
    """The deployment-order seed of run ``run_seed``: ``order_seed`` (file order when None) for run 0,
    shifted by the run seed otherwise (run r > 0 of a file-order run: a shuffle seeded r)."""
    if run_seed == 0:
        return order_seed
    return (order_seed or 0) + run_seed


def query_of(step: TransitionStep) -> Query:
    """The world model's view of a step (the privileged section was stripped by the loader)."""
    return Query(goal=step.goal, observation=step.observation, action=step.action,
                 history=[(t.observation, t.action) for t in step.history], task_type=step.task_type,
                 trajectory_id=step.trajectory_id, step=step.step)


def record_of(index: int, step: TransitionStep, foresight: Foresight, report: UpdateReport) -> TransitionRecord:
    """Score one prediction and pack everything logged about it."""
    grounding = foresight.grounding
    top1 = grounding.model_copy(update={"retrieved": grounding.retrieved[:1],
                                        "retrieved_next": grounding.retrieved_next[:1]})
    return TransitionRecord(
        index=index, trajectory_id=step.trajectory_id, step=step.step, task_type=step.task_type, goal=step.goal,
        action=step.action, next_observation=step.next_observation,
        foresight=foresight.model_copy(update={"grounding": top1}),
        exact_match=exact_match(foresight.prediction, step.next_observation),
        token_f1=token_f1(foresight.prediction, step.next_observation), update=report)


def committed_trajectories(trajectories: list[Trajectory], records: list[TransitionRecord], env: str) -> int:
    """How many whole trajectories, in deployment order, the committed records hold.

    Raises:
        RunStateError: the records are not the first trajectories' transitions, in order.
    """
    done = index = 0
    for trajectory in trajectories:
        if index >= len(records):
            break
        ids = [(s.trajectory_id, s.step) for s in trajectory.steps(env)]
        if [(r.trajectory_id, r.step) for r in records[index:index + len(ids)]] != ids:
            break
        index, done = index + len(ids), done + 1
    if index != len(records):
        raise RunStateError(f"the committed records stop inside trajectory {done} or are not the data's "
                            f"transitions in deployment order (record {index}); {START_OVER}")
    return done


class PredictRun:
    """One resumable prediction run writing into ``config.out``."""

    def __init__(self, config: PredictConfig, program: WorldModelProgram | None = None):
        self.config = config
        self.run_dir = RunDir(config.out)
        self.out = self.run_dir.path
        self._program = program
        self.failed_predictions = 0

    @property
    def transitions_path(self) -> Path:
        return self.run_dir / TRANSITIONS

    def build_program(self) -> WorldModelProgram:
        """The configured world model (built once, by the assembly, from :meth:`PredictConfig.run_spec`)."""
        if self._program is None:
            self.config.announce_preset()
            self._program = assemble(self.config.run_spec()).world_model
        return self._program

    def run(self) -> PredictSummary:
        """Run (or resume) to the end and write ``summary.json``; returns the summary (the folder locked)."""
        with self.run_dir.lock():
            return self._run()

    def trajectories(self) -> tuple[str, list[Trajectory]]:
        """(the data file, the trajectories ``--data`` selects in deployment order); malformed records reported.

        Raises:
            ValueError: the selection holds no transition.
        """
        cfg = self.config
        path, part = parse_data_slice(cfg.data)
        loaded = load_word2world(path)
        if loaded.skipped:
            print(f"skipped {len(loaded.skipped)} malformed record(s) of {cfg.data}: "
                  f"{loaded.skipped[:3]}", file=sys.stderr)
        trajectories = ordered_trajectories(loaded.trajectories[part], run_order_seed(cfg.order_seed, cfg.run_seed))
        if not any(len(t) for t in trajectories):
            raise ValueError(f"{cfg.data} selects no transitions ({len(trajectories)} trajectories without steps)")
        return path, trajectories

    def _run(self) -> PredictSummary:
        cfg = self.config
        # Base models often hit the token budget; DSPy warns on every such call, which drowns the progress bar.
        logging.getLogger("dspy.clients.lm").setLevel(logging.ERROR)
        path, trajectories = self.trajectories()
        # Resume from the last checkpoint (identity, records and memories verified), or start the run.
        self.run_dir.start(cfg, data=path, memory=cfg.memory, program=cfg.program,
                           derived={"data_slice": data_slice(cfg.data), "data_source": data_source(cfg.data)})
        program = self.build_program()
        records, writer = self.run_dir.resume_records(TRANSITIONS, TransitionRecord)
        done_trajectories = self.run_dir.resume_point("trajectories_done",
                                                      committed_trajectories(trajectories, records, cfg.env))
        self.run_dir.load_memories(program, cfg.memory)
        streak = FailureStreak(cfg.max_consecutive_failures, "predictions",
                               f"the transitions up to the last completed trajectory are kept in "
                               f"{self.transitions_path}; the next run resumes there")

        total = sum(len(t) for t in trajectories)
        if cfg.limit is not None:
            total = min(total, cfg.limit)
        self.run_dir.announce_resume(len(records), total, "transition(s)", f"trajectory {done_trajectories}")
        bar = Progress(total, f"predict {cfg.method}", unit="tr", initial=len(records), mode=cfg.progress)
        em_sum = sum(r.exact_match for r in records)
        index = len(records)
        try:
            for t_index, trajectory in enumerate(trajectories):
                if t_index < done_trajectories:
                    continue
                if index >= total:
                    break
                if cfg.reset == "trajectory":
                    program.reset()
                complete = True
                for step in trajectory.steps(cfg.env):
                    if index >= total:
                        complete = False
                        break
                    query = query_of(step)
                    foresight = program(query)
                    report = program.update(query, foresight, step.next_observation)
                    record = record_of(index, step, foresight, report)
                    writer.write(record)
                    records.append(record)
                    streak.add(counts_as_failure(record), record.foresight.failure)
                    index += 1
                    em_sum += record.exact_match
                    bar.update(1, em=em_sum / index)
                if complete:  # a trajectory cut by --limit is redone in full on the next run
                    self.run_dir.checkpoint(program, {"n_records": len(records), "trajectories_done": t_index + 1})
            marks = {TRANSITIONS: writer.mark()}  # what the summary covers, the uncommitted tail included
        except (ReplayMissError, CorruptCacheError, ProviderError) as exc:  # nothing later can succeed
            bar.close()
            writer.close()
            raise RunStopped(f"stopped: {exc}; {len(records)} transition(s) kept in {self.transitions_path}; "
                             "the next run resumes from the last completed trajectory") from exc
        finally:
            writer.close()
            bar.close()
        return self._finish(records[:total], marks, program)  # a resumed longer --limit: the first N

    def _finish(self, records: list[TransitionRecord], marks: dict[str, RecordsMark],
                program: WorldModelProgram) -> PredictSummary:
        """Write the summary (and the records it covers) and the final memories."""
        cfg = self.config
        start = time.perf_counter()
        summary = summarize(records, run=self.run_info(),
                            embedder=make_embedder(cfg.embedder, api_base=cfg.embedder_api_base, timeout=cfg.timeout,
                                                   batch_size=cfg.embedder_batch_size))
        summary.summary_seconds = time.perf_counter() - start
        summary.records = marks
        self.run_dir.write_summary(summary)
        self.run_dir.export_memories(program)
        self.failed_predictions = sum(counts_as_failure(r) for r in records)
        return summary

    def run_info(self) -> dict[str, Any]:
        return {"config": self.config.model_dump(), "method": self.config.method, "model": self.config.model,
                "env": self.config.env, "preset": self.config.preset}
