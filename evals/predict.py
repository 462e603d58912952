"""The prediction evaluation (the paper's Table 2 protocol): stream transitions, predict, score, update.

Protocol: trajectories are streamed in deployment order (file order, or shuffled with
``order_seed``); within a trajectory, steps in order. For each step the method predicts
from the state it is given, is scored, and only then is updated with the real next
observation — prequential, so a transition is never visible to its own prediction.
Memories start empty (or from ``memory``), and ``reset="trajectory"`` clears them per
trajectory. The privileged section of a Word2World system message is stripped by the loader.

Crash safety: each transition is appended to ``transitions.jsonl`` (flushed) as soon as it
is scored; after every completed trajectory the memories and the record count are
checkpointed atomically to ``state.json`` and the memory files. Re-running the same
command truncates the records to the last checkpoint, reloads the memories and continues,
so no transition is lost or duplicated.
"""

from __future__ import annotations

import json
import logging
import random
import sys
import time
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field
from tqdm import tqdm

from worldevolver.evals.datasets.word2world import Trajectory, TransitionStep, load_word2world
from worldevolver.evals.metrics import exact_match
from worldevolver.evals.records import JsonlWriter, TransitionRecord, read_jsonl, write_json_atomic
from worldevolver.evals.summary import summarize
from worldevolver.lm.replay import ReplayMissError
from worldevolver.memory.episodic import EpisodicMemory, Provenance, Transition
from worldevolver.memory.semantic import SemanticMemory
from worldevolver.programs.base import Query, WorldModelProgram
from worldevolver.text import token_f1

SHIPPED_SETS = {
    "alfworld-small": "alfworld_valid_seen_small.json",
    "scienceworld-small": "scienceworld_dev_small.json",
}


def resolve_data(data: str) -> str:
    """A data path, or the path of a transition set shipped in the package (``alfworld-small``, …)."""
    if data in SHIPPED_SETS:
        from importlib.resources import files

        return str(files("worldevolver.evals") / "data" / SHIPPED_SETS[data])
    return data


class PredictConfig(BaseModel):
    """Settings of one prediction run (also written into its summary)."""

    model_config = ConfigDict(extra="forbid")

    data: str
    env: Literal["alfworld", "scienceworld"]
    method: str = "worldevolver"
    model: str = "local/gemma-3-270m"
    api_base: str | None = None
    preset: Literal["paper", "fast"] = "fast"
    layout: str | None = None
    k_episodic: int = 5
    k_semantic: int = 1
    tau: float | None = None
    history_turns: int = 0
    order_seed: int | None = None
    reset: Literal["none", "trajectory"] = "none"
    limit: int | None = Field(None, ge=1)
    max_tokens: int = 160
    card_state_words: int | None = Field(None, description="words kept of each card's state (None: the preset's)")
    out: str = "runs/predict"
    memory: str | None = Field(None, description="folder with episodic.json / semantic.json to start from")
    cache_mode: Literal["live", "record", "replay"] = "live"
    cache_dir: str | None = None
    embedder: str | None = Field("minilm", description="cosine metric / RAWM embedder: minilm, none, or litellm")
    progress: bool = True


def ordered_trajectories(trajectories: list[Trajectory], order_seed: int | None) -> list[Trajectory]:
    """Deployment order: file order, or a seeded shuffle of whole trajectories."""
    order = list(trajectories)
    if order_seed is not None:
        random.Random(order_seed).shuffle(order)
    return order


def query_of(step: TransitionStep) -> Query:
    """The world model's view of a step (the privileged section was stripped by the loader)."""
    return Query(goal=step.task, observation=step.observation, action=step.action,
                 history=[(t.observation, t.action) for t in step.history], task_type=step.task_type,
                 trajectory_id=step.trajectory_id, step=step.step)


def record_of(index: int, step: TransitionStep, foresight: Any, report: Any) -> TransitionRecord:
    """Score one prediction and pack everything logged about it."""
    return TransitionRecord(
        index=index, trajectory_id=step.trajectory_id, step=step.step, task_type=step.task_type, action=step.action,
        prediction=foresight.prediction, gold=step.next_observation,
        exact_match=exact_match(foresight.prediction, step.next_observation),
        token_f1=token_f1(foresight.prediction, step.next_observation),
        confidence=foresight.confidence, mean_logprob=foresight.mean_logprob,
        confidence_source=foresight.confidence_source, visible=foresight.visible,
        llm_calls=foresight.llm_calls, prompt_tokens=foresight.prompt_tokens,
        completion_tokens=foresight.completion_tokens, update_llm_calls=report.llm_calls,
        update_prompt_tokens=report.prompt_tokens, update_completion_tokens=report.completion_tokens,
        latency_s=foresight.latency_s, update_latency_s=report.latency_s,
        retrieval_ms=foresight.grounding.retrieval_ms, retrieved=foresight.grounding.retrieved[:1],
        retrieved_next=foresight.grounding.retrieved_next[:1],
        rule_keys=foresight.grounding.rule_keys, mismatch=report.mismatch, critic_ran=report.critic_ran,
        failed=foresight.failed, failure=foresight.failure, update_failures=report.failures,
        extra=foresight.extra)


def make_embedder(name: str | None) -> Any:
    """The embedder for the cosine metric and RAWM-φ (None or ``none`` disables cosine)."""
    if not name or name == "none":
        return None
    from worldevolver.lm.factory import DEFAULT_CACHE_DIR
    from worldevolver.memory.embeddings import make_embedder as build

    return build(name, cache_dir=DEFAULT_CACHE_DIR.parent / "embeddings")


def build_rawm_library(trajectories: list[Trajectory], embedder: Any) -> Any:
    """RAWM-φ's fixed library: every transition of the evaluation set, embedded once."""
    from worldevolver.memory.rawm_library import RAWMLibrary

    transitions = [Transition(observation=s.observation, action=s.action, next_observation=s.next_observation,
                              goal=s.task, task_type=s.task_type,
                              provenance=Provenance(trajectory_id=s.trajectory_id, step=s.step, source="library"))
                   for t in trajectories for s in t.steps()]
    return RAWMLibrary(transitions, embedder)


class PredictRun:
    """One resumable prediction run writing into ``config.out``."""

    def __init__(self, config: PredictConfig, program: WorldModelProgram | None = None):
        self.config = config
        self.out = Path(config.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self._program = program

    @property
    def transitions_path(self) -> Path:
        return self.out / "transitions.jsonl"

    def _memories(self, program: WorldModelProgram) -> dict[str, Any]:
        found = {}
        for name in ("episodic", "semantic"):
            memory = getattr(program, name, None)
            if memory is not None:
                found[name] = memory
        return found

    def _load_memories(self, program: WorldModelProgram, folder: Path) -> None:
        """Replace the program's memories with those saved in ``folder`` (the critic is kept)."""
        current = self._memories(program)
        if "episodic" in current and (folder / "episodic.json").exists():
            program.episodic = EpisodicMemory.load(folder / "episodic.json", labels=current["episodic"].labels)
        if "semantic" in current and (folder / "semantic.json").exists():
            old = current["semantic"]
            program.semantic = SemanticMemory.load(folder / "semantic.json", critic=old.critic,
                                                   token_budget=old.token_budget)

    def _checkpoint(self, program: WorldModelProgram, n_records: int, good_bytes: int, trajectories: int) -> None:
        for name, memory in self._memories(program).items():
            memory.save(self.out / f"{name}.json")
        write_json_atomic(self.out / "state.json", {"n_records": n_records, "bytes": good_bytes,
                                                     "trajectories_done": trajectories,
                                                     "config": self.config.model_dump()})

    def build_program(self, trajectories: list[Trajectory]) -> WorldModelProgram:
        """The configured world model (RAWM-φ gets its library from the evaluation set)."""
        if self._program is not None:
            return self._program
        from worldevolver.lm.factory import configure_cache, make_lm
        from worldevolver.programs.factory import build_world_model

        cfg = self.config
        configure_cache(cfg.cache_mode, cfg.cache_dir) if cfg.cache_dir else configure_cache(cfg.cache_mode)
        lm = make_lm(cfg.model, api_base=cfg.api_base, max_tokens=cfg.max_tokens)
        library = None
        if cfg.method == "rawm-phi":  # RAWM-φ always needs an embedding space, even when cosine is off
            library = build_rawm_library(trajectories, make_embedder(cfg.embedder) or make_embedder("minilm"))
        return build_world_model(cfg.method, lm, env=cfg.env, preset=cfg.preset, layout=cfg.layout,
                                 k_episodic=cfg.k_episodic, k_semantic=cfg.k_semantic, tau=cfg.tau,
                                 history_turns=cfg.history_turns, library=library, max_tokens=cfg.max_tokens,
                                 card_state_words="preset" if cfg.card_state_words is None else cfg.card_state_words)

    def run(self) -> dict[str, Any]:
        """Run (or resume) to the end and write ``summary.json``; returns the summary."""
        cfg = self.config
        # Base models often hit the token budget; DSPy warns on every such call, which drowns the progress bar.
        logging.getLogger("dspy.clients.lm").setLevel(logging.ERROR)
        loaded = load_word2world(resolve_data(cfg.data))
        if loaded.skipped:
            print(f"skipped {len(loaded.skipped)} malformed record(s) of {cfg.data}: "
                  f"{loaded.skipped[:3]}", file=sys.stderr)
        trajectories = ordered_trajectories(loaded.trajectories, cfg.order_seed)
        program = self.build_program(loaded.trajectories)

        state_path = self.out / "state.json"
        state = json.loads(state_path.read_text()) if state_path.exists() else {}
        done_trajectories = int(state.get("trajectories_done", 0))
        keep_bytes = int(state.get("bytes", 0))
        records, _ = read_jsonl(self.transitions_path)
        records = records[: int(state.get("n_records", 0))]
        if state:
            self._load_memories(program, self.out)
        elif cfg.memory:
            self._load_memories(program, Path(cfg.memory))
        elif self.transitions_path.exists():
            keep_bytes = 0  # records without a checkpoint: start over
            records = []

        total = sum(len(t) for t in trajectories)
        if cfg.limit is not None:
            total = min(total, cfg.limit)
        bar = tqdm(total=total, initial=len(records), desc=f"predict {cfg.method}", unit="tr",
                   disable=not cfg.progress, dynamic_ncols=True)
        em_sum = sum(r.exact_match for r in records)
        index = len(records)
        writer = JsonlWriter(self.transitions_path, truncate_to=keep_bytes)
        try:
            for t_index, trajectory in enumerate(trajectories):
                if t_index < done_trajectories:
                    continue
                if index >= total:
                    break
                if cfg.reset == "trajectory":
                    program.reset()
                complete = True
                for step in trajectory.steps():
                    if index >= total:
                        complete = False
                        break
                    query = query_of(step)
                    foresight = program(query)
                    report = program.update(query, foresight, step.next_observation)
                    record = record_of(index, step, foresight, report)
                    writer.write(record)
                    records.append(record)
                    index += 1
                    em_sum += record.exact_match
                    bar.update(1)
                    bar.set_postfix(em=f"{em_sum / index:.3f}", refresh=False)
                if complete:  # a trajectory cut by --limit is redone in full on the next run
                    self._checkpoint(program, len(records), writer.handle.tell(), t_index + 1)
        except ReplayMissError as exc:
            bar.close()
            writer.close()
            raise SystemExit(f"stopped: {exc}\n{len(records)} transition(s) kept in {self.transitions_path}; "
                             "the next run resumes from the last completed trajectory") from exc
        finally:
            writer.close()
            bar.close()
        start = time.perf_counter()
        records = records[:total]  # a resumed run whose earlier --limit was larger reports the first N
        summary = summarize(records, run=self.run_info(), embedder=make_embedder(cfg.embedder))
        summary["summary_seconds"] = time.perf_counter() - start
        write_json_atomic(self.out / "summary.json", summary)
        return summary

    def run_info(self) -> dict[str, Any]:
        return {"config": self.config.model_dump(), "method": self.config.method, "model": self.config.model,
                "env": self.config.env, "preset": self.config.preset}
