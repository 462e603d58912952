"""Chain folders back into records: the input of every table, and ``worldevolver merge``.

Tables are pure functions of the records. :func:`load_chains` reads the finished chain folders of
one or more grid folders (``DIR/chains/*``, a sweep's ``DIR/*``, or a run folder itself), in a fixed
order (by folder name, then by ``DIR`` order), so shards run anywhere can be merged; a chain whose
options equal another's (the same prediction run, or planning runs of one cell covering the same
task) is a duplicate and refused in one line, so nothing is counted twice. Folders without a
``summary.json`` are unfinished: they are reported, never read.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from worldevolver.evals.plan import STEPS, TRIALS, TrialRecord
from worldevolver.evals.predict import TRANSITIONS
from worldevolver.evals.records import TransitionRecord, read_jsonl
from worldevolver.programs.planning import StepRecord

CHAINS_DIR = "chains"


@dataclass
class ChainData:
    """One finished chain: its options (as its summary stores them) and its records."""

    kind: str
    name: str
    folder: Path
    config: dict[str, Any]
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
    """The chain in ``folder`` (None when it holds no finished prediction or planning run)."""
    if not (folder / "summary.json").is_file():
        return None
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    kind = summary.get("type")
    if kind == "predict":
        records, _ = read_jsonl(folder / TRANSITIONS, TransitionRecord)
        n = int(summary["n"])
        if len(records) < n:
            raise ValueError(f"{folder / TRANSITIONS} holds {len(records)} record(s), its summary counts {n}")
        return ChainData(kind, folder.name, folder, summary["config"], transitions=records[:n])
    if kind == "plan":
        trials, _ = read_jsonl(folder / TRIALS, TrialRecord)
        steps, _ = read_jsonl(folder / STEPS, StepRecord)
        if len(trials) != int(summary["n_trials"]):
            raise ValueError(f"{folder / TRIALS} holds {len(trials)} trial(s), its summary counts "
                             f"{summary['n_trials']}")
        return ChainData(kind, folder.name, folder, summary["config"], trials=trials, steps=steps)
    return None


def _identity(chain: ChainData) -> list[str]:
    """Keys that two chains may not share: the run's options, and for planning each task it covers."""
    options = {k: v for k, v in chain.config.items() if k not in ("out", "progress", "force_new", "allow_failures",
                                                                   "task_ids", "tasks")}
    base = json.dumps(options, sort_keys=True, default=str)
    if chain.kind == "predict":
        return [base]
    return [f"{base}|{task}" for task in sorted({t.task_id for t in chain.trials})]


def load_chains(folders: Sequence[str | Path]) -> Loaded:
    """Every finished chain under ``folders`` (see the module docstring).

    Raises:
        ValueError: a folder is missing, or two chains duplicate each other.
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
    return Loaded(chains=chains, unfinished=unfinished)
