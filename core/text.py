"""Text normalisation and tokenisation shared by metrics, memory and confidence.

Tokens are lowercase alphanumeric runs (``[a-z0-9]+`` after lowercasing), the
tokenisation of the paper's action-Jaccard retrieval and of token F1. Prompt budgets use
:func:`approx_tokens`, a deterministic approximation of an LLM token count.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable

_TOKEN_RE = re.compile(r"[a-z0-9]+")
_PREFIX_RE = re.compile(r"^\s*prediction\s*:\s*", re.IGNORECASE)
_SPACE_RE = re.compile(r"\s+")


def tokens(text: str) -> list[str]:
    """Lowercase alphanumeric runs of ``text``, in order."""
    return _TOKEN_RE.findall(text.lower())


def strip_prediction_prefix(text: str) -> str:
    """Remove one leading ``Prediction:`` label (any case, surrounding spaces)."""
    return _PREFIX_RE.sub("", text, count=1)


def normalize(text: str) -> str:
    """Exact-match normal form: strip ``Prediction:``, collapse whitespace, lowercase."""
    return _SPACE_RE.sub(" ", strip_prediction_prefix(text)).strip().lower()


def same_command(a: str, b: str, canonical: Callable[[str], str] = str.strip) -> bool:
    """Whether two commands are one: their ``canonical`` forms (an environment's) match after :func:`normalize`."""
    return normalize(canonical(a)) == normalize(canonical(b))


def overlap_counts(prediction: str, reference: str) -> tuple[int, int, int]:
    """(overlap, predicted tokens, reference tokens) as multisets, after prefix stripping."""
    p = Counter(tokens(strip_prediction_prefix(prediction)))
    r = Counter(tokens(strip_prediction_prefix(reference)))
    return sum((p & r).values()), sum(p.values()), sum(r.values())


def f1_from_counts(overlap: int, n_pred: int, n_ref: int) -> float:
    """F1 from multiset counts; two empty texts agree perfectly (1.0)."""
    if n_pred == 0 and n_ref == 0:
        return 1.0
    if overlap == 0:
        return 0.0
    precision, recall = overlap / n_pred, overlap / n_ref
    return 2 * precision * recall / (precision + recall)


def token_f1(prediction: str, reference: str) -> float:
    """Token F1 of one prediction against one reference."""
    return f1_from_counts(*overlap_counts(prediction, reference))


def approx_tokens(text: str) -> int:
    """Approximate token count: whitespace words × 1.3, rounded up."""
    return -(-len(text.split()) * 13 // 10)
