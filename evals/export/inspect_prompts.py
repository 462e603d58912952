"""The prompts an exported inspect sample shows: the recorded call's messages as sent, and explained scores.

A run recorded with ``--cache-mode record`` (or replayed from such a store) has each call's
rendered messages in its store's prompt log (:mod:`worldevolver.lm.prompt_log`), and each record
keeps the replay keys of its calls (``usage.prompt_keys``): a record is shown the call its key
names. Records written before keys were kept are matched to the first not yet used call, in call
order, that went out under the run's model (or its ``/v1/completions`` route), whose last message
holds the record's texts (a prediction: its observation and action; an agent step: its
observation, or the foresight shown) and whose reply holds its output (the prediction, the
action; a failed record: any reply); several runs recording into one store can then make a record
match another run's call with the same texts and reply. Live runs, and records that match no
call, keep the text rebuilt from the records.
"""

from __future__ import annotations

from typing import Any

from worldevolver.lm.prompt_log import PromptEntry, read_prompts
from worldevolver.lm.routing import text_route_model
from worldevolver.text import overlap_counts

SCORE_DIGITS = 4


def recorded_prompts(config: dict[str, Any]) -> list[PromptEntry]:
    """The prompt log of the store the run recorded into or replayed from (empty for a live run)."""
    if config.get("cache_mode") not in ("record", "replay") or not config.get("cache_dir"):
        return []
    return read_prompts(config["cache_dir"])


class PromptMatcher:
    """Finds, record after record, the recorded call each one came from (see the module docstring)."""

    def __init__(self, entries: list[PromptEntry], model: str, api_base: str | None = None):
        models = {model, text_route_model(model, api_base or "http://x")}
        self.entries = [e for e in entries if e.model in models]
        self.by_key: dict[str, list[int]] = {}
        for i, entry in enumerate(self.entries):
            self.by_key.setdefault(entry.key, []).append(i)
        self.used: set[int] = set()

    def find(self, texts: list[str | None], reply: str, keys: tuple[str, ...] = ()) -> PromptEntry | None:
        """The recorded call of a record: by its replay ``keys`` (the exact link a recorded or replayed run keeps
        in its usage), else the first unused call whose last message holds every one of ``texts`` and whose
        reply holds ``reply``."""
        wanted = reply.strip()
        for key in keys:
            for i in self.by_key.get(key, ()):
                if i not in self.used and (not wanted or wanted in self.entries[i].reply):
                    self.used.add(i)
                    return self.entries[i]
        needles = [t for t in texts if t]
        for i, entry in enumerate(self.entries):
            if i in self.used or not entry.messages:
                continue
            last = str(entry.messages[-1].get("content", ""))
            if all(t in last for t in needles) and (not wanted or wanted in entry.reply):
                self.used.add(i)
                return entry
        return None


def chat_messages(entry: PromptEntry) -> list[Any]:
    """The entry's messages as inspect chat messages (the user turns marked as the sample's input)."""
    from inspect_ai.model import ChatMessageAssistant, ChatMessageSystem, ChatMessageUser

    out: list[Any] = []
    for message in entry.messages:
        role, content = message.get("role"), str(message.get("content", ""))
        if role == "system":
            out.append(ChatMessageSystem(content=content, source="input"))
        elif role == "assistant":
            out.append(ChatMessageAssistant(content=content, source="input"))
        else:
            out.append(ChatMessageUser(content=content, source="input"))
    return out


def prediction_scores(record: Any, cosine: float | None, embedder: str | None) -> dict[str, Any]:
    """``exact_match``, ``token_f1`` and ``cosine``, rounded to :data:`SCORE_DIGITS` digits, each explained
    (the unrounded value in the score's metadata)."""
    from inspect_ai.scorer import Score

    overlap, n_pred, n_gold = overlap_counts(record.foresight.prediction, record.next_observation)
    match = "matches" if record.exact_match else "does not match"
    scores = {
        "exact_match": Score(value=1.0 if record.exact_match else 0.0, answer=record.foresight.prediction,
                             explanation=f"the prediction {match} the gold next observation (normalised text)"),
        "token_f1": Score(value=round(record.token_f1, SCORE_DIGITS), answer=record.foresight.prediction,
                          explanation=f"{overlap} tokens shared of {n_pred} predicted and {n_gold} gold "
                                      f"(precision {overlap}/{n_pred}, recall {overlap}/{n_gold})",
                          metadata={"value": record.token_f1, "overlap": overlap, "predicted_tokens": n_pred,
                                    "gold_tokens": n_gold})}
    if cosine is not None:
        scores["cosine"] = Score(value=round(cosine, SCORE_DIGITS),
                                 explanation=f"cosine of the prediction's and the gold's {embedder} embeddings",
                                 metadata={"value": cosine})
    return scores
