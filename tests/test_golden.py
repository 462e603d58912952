"""Golden replay: the CLI runs recorded before the architecture redesign give the same results after it.

``scripts/record_golden.py`` ran every case of ``tests/fixtures/golden/cases.json`` on the embedded
model in record mode (with the code before the redesign) and kept its outputs and every LLM call as
JSON. Here each case runs again in replay mode from a store rebuilt from that JSON, and its
``transitions.jsonl`` / ``steps.jsonl`` / ``trials.jsonl`` / ``summary.json`` / built data must
equal the recorded ones, timing fields aside. Records have since nested their cost counters in one
``Usage`` value; :data:`RENAMED` maps the flat names they had to the nested ones, so the comparison is
field by field and value by value.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

from worldevolver.cli import main
from worldevolver.lm import ReplayStore

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from record_golden import case_args  # noqa: E402

GOLDEN = Path(__file__).parent / "fixtures" / "golden"
CASES: dict[str, list[str]] = json.loads((GOLDEN / "cases.json").read_text())["cases"]
TIMING = ("latency", "seconds", "_ms", "per_s", "wall")
RUN_PATHS = ("config.out", "config.cache_dir", "config.cache_mode", "out", "cache_dir", "data",
             "progress_definition",  # a sentence naming a source file, which moved
             "config.progress",  # the display mode (was a bool, now auto/bar/plain/none): not a result
             "config.timeout")  # the HTTP timeout (now from the call's budget by default): not a result
# Flat cost fields of the records before the redesign -> where the same number lives now.
RENAMED = {
    "llm_calls": "usage.llm_calls", "prompt_tokens": "usage.prompt_tokens",
    "completion_tokens": "usage.completion_tokens", "update_llm_calls": "update_usage.llm_calls",
    "update_prompt_tokens": "update_usage.prompt_tokens", "update_completion_tokens": "update_usage.completion_tokens",
    "agent_llm_calls": "agent_usage.llm_calls", "agent_prompt_tokens": "agent_usage.prompt_tokens",
    "agent_completion_tokens": "agent_usage.completion_tokens", "wm_prompt_tokens": "wm_usage.prompt_tokens",
    "wm_completion_tokens": "wm_usage.completion_tokens", "update.llm_calls": "update.usage.llm_calls",
    "update.prompt_tokens": "update.usage.prompt_tokens", "update.completion_tokens": "update.usage.completion_tokens",
}
# Transition records have since nested the world model's Foresight and the update's UpdateReport, and name
# the real next observation as steps do: a recorded top-level field -> where it lives now.
TRANSITION_MOVED = {
    "prediction": "foresight", "confidence": "foresight", "mean_logprob": "foresight",
    "confidence_source": "foresight", "visible": "foresight", "usage": "foresight", "failed": "foresight",
    "failure": "foresight", "budget_hits": "foresight", "extra": "foresight", "retrieved": "foresight.grounding",
    "retrieved_next": "foresight.grounding", "rule_keys": "foresight.grounding", "retrieval_ms": "foresight.grounding",
    "mismatch": "update", "factorization_failed": "update", "critic_ran": "update",
}
TRANSITION_RENAMED = {"gold": "next_observation", "update_failures": "update.failures",
                      "update_usage": "update.usage"}


def moved(key: str) -> str:
    """A recorded transition field's flat key under today's nesting."""
    head, dot, rest = key.partition(".")
    if head in TRANSITION_RENAMED:
        return TRANSITION_RENAMED[head] + dot + rest
    return f"{TRANSITION_MOVED[head]}.{key}" if head in TRANSITION_MOVED else key


# Options recorded as None ("the preset's") that a config now resolves to the number the preset gives.
NOW_RESOLVED = ("config.card_state_words",)
# Information the records did not carry before (nothing to compare it with).
NEW = ("cost_usd", "wm_usage.llm_calls", "goal", "factorization_failed", "budget_hits", "cached_prompt_tokens",
       "truncated_calls", "progress_agentboard", "prompt_keys", "foresight.method", "update.rules_created")


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one dict with dotted keys (lists of dicts flattened by index)."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(flatten(item, f"{prefix}{key}."))
        return out
    if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        out = {}
        for i, item in enumerate(value):
            out.update(flatten(item, f"{prefix}{i}."))
        return out
    return {prefix[:-1]: value}


def canonical(record: dict[str, Any], *, old: bool, is_step: bool = False,
              is_transition: bool = False) -> dict[str, Any]:
    """A record as comparable fields: today's names, no timing, no run paths, no new-only fields."""
    flat = flatten(record)
    if old:
        renamed = dict(RENAMED)
        if is_step:  # a step's llm_calls was, and is, the step's total
            renamed.pop("llm_calls")
        flat = {renamed.get(k, k): v for k, v in flat.items()}
        if is_transition:
            flat = {moved(k): v for k, v in flat.items()}
    return {k: v for k, v in flat.items()
            if not any(t in k.rsplit(".", 1)[-1] for t in TIMING) and k not in RUN_PATHS
            and not any(k == n or k.endswith("." + n) for n in NEW)}


def read(path: Path) -> list[dict[str, Any]]:
    if path.suffix == ".jsonl":
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [json.loads(path.read_text())]


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """The recorded calls, rebuilt from readable JSON into a replay store."""
    directory = tmp_path_factory.mktemp("golden-llm")
    store = ReplayStore(directory, "record")
    store.import_records(json.loads((GOLDEN / "llm.json").read_text()))
    store.close()
    return directory


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_case_replays_identically(name, store, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / name
    assert main(case_args(CASES[name], out, store, "replay")) == 0
    expected_dir = GOLDEN / name
    files = sorted(p.name for p in expected_dir.iterdir())
    assert files, f"no recorded outputs for {name}"
    for file in files:
        expected, actual = read(expected_dir / file), read(out / file)
        assert len(actual) == len(expected), file
        is_step, is_transition = file == "steps.jsonl", file == "transitions.jsonl"
        for i, (e, a) in enumerate(zip(expected, actual, strict=True)):
            e = canonical(e, old=True, is_step=is_step, is_transition=is_transition)
            a = canonical(a, old=False, is_step=is_step)
            if file == "summary.json":  # a summary may gain keys; every recorded one must hold its value
                a = {k: v for k, v in a.items() if k in e}
                for key in [k for k in NOW_RESOLVED if k in e and e[k] is None]:  # "the preset's": now its number
                    e.pop(key), a.pop(key, None)
            for key in [k for k in e if "cosine" in k and isinstance(e[k], float)]:
                # MiniLM embeddings in numpy: BLAS summation order moves the 9th digit between processes
                assert a.pop(key) == pytest.approx(e.pop(key), rel=1e-7), key
            assert a == e, f"{name}/{file} record {i}"
