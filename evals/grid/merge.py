"""Chain folders back into records: the input of every table, and ``worldevolver merge``.

Tables are pure functions of the records. :func:`load_chains` reads the finished chain folders of
one or more grid folders (``DIR/chains/*``, a sweep's ``DIR/*``, or a run folder itself), in a fixed
order (by folder name, then by ``DIR`` order), so shards run anywhere can be merged. Every chain is
verified as a resume would verify it: its records against the marks of its ``state.json`` (count,
bytes, SHA-256) and its summary's count against its records, so an edited or cut chain is refused in
one line naming the file. A chain's identity is the one its ``state.json`` holds (every option that
changes results, and the SHA-256 of its data). A chain whose identity equals another's (the same
prediction run, or planning runs of one cell covering the same task) is a duplicate and refused, so
nothing is counted twice; chains of one kind whose identities differ in anything but a table axis
(:data:`AXES`: the environment, the method or setting, the k's, the order, the task, the backbone)
are refused too, naming the differing options, since a table would otherwise pool or juxtapose runs
that are not comparable (:func:`check_comparable`). Folders without a ``summary.json`` are
unfinished: they are reported, never read.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from worldevolver.evals.plan.trials import STEPS, TRIALS, TrialRecord
from worldevolver.evals.runs.options import ENV_TUNED
from worldevolver.evals.runs.records import TRANSITIONS, TransitionRecord
from worldevolver.evals.runs.state import identity_diff
from worldevolver.evals.runs.verified import read_checkpoint, read_summary, record_marks, verified_records
from worldevolver.programs.planning import StepRecord

CHAINS_DIR = "chains"
AXES: dict[str, frozenset[str]] = {
    # what a table lays out in rows, columns or pools (the order for table2; the task for table3)
    "predict": frozenset({"env", "data_sha256", "method", "k_episodic", "k_semantic", "order_seed", "model"}),
    "plan": frozenset({"env", "agent", "world_model", "foresight", "reset", "task_ids", "run_seed", "model",
                       "rawm_data", "rawm_data_sha256"}),
}
"""Per chain kind, the identity keys in which the chains of one table may differ."""


@dataclass
class ChainData:
    """One finished chain: its options (as its summary stores them) and its records."""

    kind: str
    name: str
    folder: Path
    config: dict[str, Any]
    identity: dict[str, Any] = field(default_factory=dict)
    transitions: list[TransitionRecord] = field(default_factory=list)
    trials: list[TrialRecord] = field(default_factory=list)
    steps: list[StepRecord] = field(default_factory=list)


@dataclass
class Loaded:
    """The chains of some grid folders, and the folders that hold an unfinished run."""

    chains: list[ChainData]
    unfinished: list[Path]


def _candidates(folder: Path) -> list[Path]:
    if (folder / "summary.json").is_file() and _kind(folder) in ("predict", "plan"):
        return [folder]
    found = []
    for parent in (folder / CHAINS_DIR, folder):
        if parent.is_dir():
            found.extend(sorted(p for p in parent.iterdir() if p.is_dir() and p.name != CHAINS_DIR
                                and ((p / "summary.json").is_file() or (p / "state.json").is_file())))
    return found


def _kind(folder: Path) -> str | None:
    try:
        data = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{folder / 'summary.json'} is not a readable summary: {exc}") from exc
    return data.get("type") if isinstance(data, dict) else None


def load_chain(folder: Path) -> ChainData | None:
    """The chain in ``folder`` (None when it holds no finished prediction or planning run).

    Raises:
        ValueError: one line naming the file, when the summary or the checkpoint is unreadable, or the
            records are not those the checkpoint and the summary count.
    """
    path = folder / "summary.json"
    summary = read_summary(folder)
    kind = summary.get("type") if summary is not None else None
    if kind not in ("predict", "plan"):
        return None
    state = read_checkpoint(folder)
    if not isinstance(summary.get("config"), dict):
        raise ValueError(f"{path} holds no run config")
    chain = ChainData(kind, folder.name, folder, summary["config"], identity=dict(state.identity))
    marks = record_marks(folder, summary)  # what the summary covers; before summaries kept them: the checkpoint's
    if kind == "predict":
        records = verified_records(folder, TRANSITIONS, TransitionRecord, marks)
        n = int(summary.get("n", -1))
        if not 0 <= n <= len(records):
            raise ValueError(f"{folder / TRANSITIONS} holds {len(records)} committed record(s), its summary counts {n}")
        chain.transitions = records[:n]
        return chain
    chain.trials = verified_records(folder, TRIALS, TrialRecord, marks)
    chain.steps = verified_records(folder, STEPS, StepRecord, marks)
    if len(chain.trials) != int(summary.get("n_trials", -1)):
        raise ValueError(f"{folder / TRIALS} holds {len(chain.trials)} committed trial(s), its summary counts "
                         f"{summary.get('n_trials')}")
    return chain


def row_key(chain: ChainData, aggregated: frozenset[str] | set[str]) -> str:
    """The whole identity of a chain but the keys a table row aggregates over (its order, its task)."""
    return json.dumps({k: v for k, v in chain.identity.items() if k not in aggregated}, sort_keys=True, default=str)


def check_comparable(chains: Sequence[ChainData]) -> None:
    """Refuse chains of one kind whose identities differ in anything but a table axis (:data:`AXES`).

    Chains of two environments may also differ in the options whose ``fast`` default is each
    environment's own (:data:`~worldevolver.evals.runs.options.ENV_TUNED`); chains of one environment may not.

    Raises:
        ValueError: naming two such chains and every option in which they differ.
    """
    first: dict[tuple[str, ...], ChainData] = {}
    for chain in chains:
        axes = AXES[chain.kind]
        same_env = first.setdefault((chain.kind, str(chain.identity.get("env"))), chain)
        any_env = first.setdefault((chain.kind,), chain)
        for reference, ignored in ((same_env, axes), (any_env, axes | set(ENV_TUNED))):
            diff = identity_diff({k: v for k, v in reference.identity.items() if k not in ignored},
                                 {k: v for k, v in chain.identity.items() if k not in ignored})
            if diff:
                raise ValueError(f"{chain.folder} and {reference.folder} are runs with other options "
                                 f"({'; '.join(diff)}): their tables would mix them; merge chains run with the "
                                 "same options")
    data: dict[str, tuple[Any, Path]] = {}
    for chain in chains:
        if chain.kind == "predict":
            env, digest = chain.identity.get("env"), chain.identity.get("data_sha256")
            seen = data.setdefault(str(env), (digest, chain.folder))
            if seen[0] != digest:
                raise ValueError(f"{chain.folder} and {seen[1]} ran {env} on other data files (data_sha256 "
                                 f"{str(digest)[:12]}… vs {str(seen[0])[:12]}…)")


def _identity(chain: ChainData) -> list[str]:
    """Keys that two chains may not share: the run's identity, and for planning each task it covers."""
    if chain.kind == "predict":
        return [row_key(chain, set())]
    base = row_key(chain, {"task_ids"})
    return [f"{base}|{task}" for task in sorted({t.task_id for t in chain.trials})]


def load_chains(folders: Sequence[str | Path]) -> Loaded:
    """Every finished chain under ``folders`` (see the module docstring).

    Raises:
        ValueError: a folder is missing, a chain does not verify, two chains duplicate each other, or chains
            differ in options no table lays out (:func:`check_comparable`).
    """
    chains: list[ChainData] = []
    unfinished: list[Path] = []
    seen: dict[str, Path] = {}
    for raw in folders:
        folder = Path(raw)
        if not folder.is_dir():
            raise ValueError(f"{folder} is not a folder")
        for candidate in _candidates(folder):
            chain = load_chain(candidate)
            if chain is None:
                unfinished.append(candidate)
                continue
            for key in _identity(chain):
                if key in seen and seen[key] != candidate:
                    raise ValueError(f"{candidate} and {seen[key]} hold the same chain: merge one of them")
                seen[key] = candidate
            chains.append(chain)
    check_comparable(chains)
    return Loaded(chains=chains, unfinished=unfinished)
