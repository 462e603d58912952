"""Prediction confidence from token log-probabilities.

The paper's selective foresight uses q = exp(mean token log-prob) of the
*prediction text*. Adapter scaffolding (field markers such as
``[[ ## next_observation ## ]]``, JSON braces and keys, a ``Prediction:``
prefix) is not part of the prediction and is excluded by mapping each token's
character offset onto the span of the field's value.

Providers return log-probs in different shapes; :func:`normalize_logprobs`
turns each into a list of :class:`TokenLogprob`:

* OpenAI chat style (litellm, vLLM chat, our llama.cpp provider):
  ``{"content": [{"token": str, "logprob": float, ...}, ...]}`` or the
  equivalent pydantic object;
* legacy completion style (llama.cpp ``create_completion``, vLLM completions):
  ``{"tokens": [...], "token_logprobs": [...], "text_offset": [...]}``;
* a bare list of either token dicts or ``(token, logprob)`` pairs.

vLLM answers in the first two shapes. Where a chat-style token's ``bytes`` do
not decode to its ``token`` string (OpenAI splits a multi-byte character over
tokens and shows byte escapes), token texts are rebuilt from the running
UTF-8 byte string, so character offsets match the decoded completion.

Sentinels: a log-prob below :data:`LOGPROB_FLOOR` (vLLM writes ``-9999.0`` for
a token it has no log-prob for), ``-inf`` or NaN is not a probability. Such
tokens keep their place (offsets are unchanged) but are left out of the mean
and counted in ``Confidence.n_dropped``; when every token of the span is one,
the confidence is unavailable. A real token at -100 has probability e^-100
≈ 4e-44, below float32's smallest normal number, so no live sampler draws it.

When a provider gives no log-probs, :func:`agreement_confidence` is the
documented fallback estimator: the mean token-F1 agreement between the
greedy prediction and n sampled predictions. It is never a silent 1.0.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from worldevolver.text import token_f1

ConfidenceSource = Literal["logprobs", "agreement", "unavailable"]
LOGPROB_FLOOR = -100.0
"""Log-probs below this are sentinels, not probabilities (see the module docstring)."""


@dataclass(frozen=True)
class TokenLogprob:
    """One generated token with its log-probability and character offset."""

    token: str
    logprob: float
    offset: int


@dataclass(frozen=True)
class Confidence:
    """Confidence of one prediction.

    Attributes:
        q: exp(mean log-prob) in (0, 1], or None when it could not be computed.
        mean_logprob: the mean log-prob ℓ (float64); compare ``ℓ >= log τ``.
        n_tokens: how many tokens the mean is over.
        source: how q was obtained.
        n_dropped: tokens of the span left out of the mean as sentinels (:data:`LOGPROB_FLOOR`).
    """

    q: float | None
    mean_logprob: float | None
    n_tokens: int
    source: ConfidenceSource
    n_dropped: int = 0

    @classmethod
    def unavailable(cls) -> Confidence:
        return cls(q=None, mean_logprob=None, n_tokens=0, source="unavailable")

    def passes(self, tau: float | None) -> bool:
        """The selective-foresight gate, compared in log space (ℓ ≥ log τ).

        ``tau=None`` disables gating (always visible). A confidence that is
        unavailable never passes a real threshold.
        """
        if tau is None:
            return True
        if self.mean_logprob is None:
            return False
        if tau <= 0.0:
            return True
        return self.mean_logprob >= math.log(tau)


def _get(obj: Any, key: str, default: Any = None) -> Any:
    if isinstance(obj, dict):
        return obj.get(key, default)
    return getattr(obj, key, default)


def normalize_logprobs(raw: Any) -> list[TokenLogprob] | None:
    """Convert any supported provider shape to a list of tokens with offsets.

    Returns None when ``raw`` holds no log-probs at all.
    """
    if raw is None:
        return None
    content = _get(raw, "content")
    if content is not None:
        return _from_chat_content(content)
    tokens = _get(raw, "tokens")
    if tokens is not None:
        values = _get(raw, "token_logprobs") or []
        offsets = _get(raw, "text_offset")
        if offsets is not None and len(offsets) == len(tokens):
            base = offsets[0] if offsets else 0
            return [
                TokenLogprob(str(t), float(lp), int(o) - base)
                for t, lp, o in zip(tokens, values, offsets, strict=True)
                if lp is not None
            ]
        return _from_pairs(zip(tokens, values, strict=False))
    if isinstance(raw, Sequence) and not isinstance(raw, str | bytes):
        pairs = []
        for item in raw:
            if isinstance(item, Sequence) and not isinstance(item, str) and len(item) == 2:
                pairs.append((item[0], item[1]))
            else:
                pairs.append((_get(item, "token", ""), _get(item, "logprob")))
        return _from_pairs(pairs)
    return None


def _from_chat_content(content: Iterable[Any]) -> list[TokenLogprob]:
    items = [(str(_get(t, "token", "")), _get(t, "logprob"), _get(t, "bytes")) for t in content]
    if not items or any(b is None for _, _, b in items) or all(t.encode("utf-8") == bytes(b) for t, _, b in items):
        return _from_pairs((t, lp) for t, lp, _ in items)
    pairs, buffer, done = [], b"", 0
    for _, logprob, raw_bytes in items:  # rebuild texts from bytes: a split character lands on its last token
        buffer += bytes(raw_bytes)
        decoded = buffer.decode("utf-8", errors="ignore")
        pairs.append((decoded[done:], logprob))
        done = len(decoded)
    return _from_pairs(pairs)


def _from_pairs(pairs: Iterable[tuple[Any, Any]]) -> list[TokenLogprob]:
    out: list[TokenLogprob] = []
    offset = 0
    for token, logprob in pairs:
        text = str(token)
        if logprob is not None:
            out.append(TokenLogprob(text, float(logprob), offset))
        offset += len(text)
    return out


def completion_text(tokens: Sequence[TokenLogprob]) -> str:
    """The text the tokens spell out (their concatenation)."""
    return "".join(t.token for t in tokens)


def value_span(text: str, value: str, start_hint: int = 0) -> tuple[int, int] | None:
    """Character span of ``value`` (stripped) inside ``text``, searched from ``start_hint``.

    Falls back to a whitespace-insensitive match, then to the last occurrence
    before the hint, so a value that an adapter re-wrapped is still found.
    """
    needle = value.strip()
    if not needle:
        return None
    pos = text.find(needle, start_hint)
    if pos < 0:
        pos = text.find(needle)
    if pos >= 0:
        return pos, pos + len(needle)
    pattern = r"\s+".join(re.escape(part) for part in needle.split())
    match = re.search(pattern, text)
    if match:
        return match.start(), match.end()
    return None


def span_confidence(tokens: Sequence[TokenLogprob], span: tuple[int, int] | None = None) -> Confidence:
    """q over the tokens overlapping ``span`` (all tokens when span is None).

    A token counts when its characters overlap the span and it is not pure
    whitespace; sentinel log-probs (below :data:`LOGPROB_FLOOR`, -inf, NaN)
    are left out and counted in ``n_dropped``. The mean is taken in float64.
    """
    if not tokens:
        return Confidence.unavailable()
    chosen = []
    dropped = 0
    for tok in tokens:
        end = tok.offset + len(tok.token)
        if span is not None and (end <= span[0] or tok.offset >= span[1]):
            continue
        if not tok.token.strip() and span is not None:
            continue
        if not tok.logprob >= LOGPROB_FLOOR:  # also true for NaN
            dropped += 1
            continue
        chosen.append(tok.logprob)
    if not chosen:
        return Confidence(q=None, mean_logprob=None, n_tokens=0, source="unavailable", n_dropped=dropped)
    mean = math.fsum(chosen) / len(chosen)
    return Confidence(q=math.exp(mean), mean_logprob=mean, n_tokens=len(chosen), source="logprobs", n_dropped=dropped)


def field_confidence(raw_logprobs: Any, value: str, marker: str | None = None) -> Confidence:
    """Confidence of one output field's ``value`` inside a completion.

    Args:
        raw_logprobs: the provider's log-probs in any supported shape.
        value: the parsed field value (the prediction text).
        marker: optional text that precedes the value in the completion (e.g. a
            field header); the value is searched after it.
    """
    tokens = normalize_logprobs(raw_logprobs)
    if not tokens:
        return Confidence.unavailable()
    text = completion_text(tokens)
    hint = 0
    if marker:
        idx = text.find(marker)
        if idx >= 0:
            hint = idx + len(marker)
    span = value_span(text, value, hint)
    if span is None:
        return Confidence.unavailable()
    return span_confidence(tokens, span)


def agreement_confidence(prediction: str, samples: Sequence[str]) -> Confidence:
    """Fallback estimator without log-probs: mean token-F1 of samples vs the prediction.

    q is clipped to [1e-12, 1] so that its log is finite.
    """
    if not samples:
        return Confidence.unavailable()
    q = max(1e-12, min(1.0, math.fsum(token_f1(prediction, s) for s in samples) / len(samples)))
    return Confidence(q=q, mean_logprob=math.log(q), n_tokens=len(samples), source="agreement")
