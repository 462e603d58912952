"""LM layer: model strings to ``dspy.LM``, the embedded local model, confidence, record/replay."""

from worldevolver.lm.confidence import Confidence, field_confidence, normalize_logprobs, span_confidence
from worldevolver.lm.factory import DEFAULT_MODEL, LMConfig, configure_cache, make_lm
from worldevolver.lm.replay import CACHE_MODES, CorruptCacheError, ReplayMissError, ReplayStore

__all__ = [
    "CACHE_MODES",
    "DEFAULT_MODEL",
    "Confidence",
    "CorruptCacheError",
    "LMConfig",
    "ReplayMissError",
    "ReplayStore",
    "configure_cache",
    "field_confidence",
    "make_lm",
    "normalize_logprobs",
    "span_confidence",
]
