"""LM layer: model strings to ``dspy.LM``, the embedded local model, confidence, record/replay, usage."""

from worldevolver.lm.confidence import Confidence, field_confidence, normalize_logprobs, span_confidence
from worldevolver.lm.factory import DEFAULT_MODEL, LMConfig, configure_cache, make_lm
from worldevolver.lm.replay import (
    CACHE_MODES,
    FATAL_ERRORS,
    CorruptCacheError,
    ProviderError,
    RecordedRejectionError,
    ReplayMissError,
    ReplayStore,
)
from worldevolver.lm.usage import Usage, UsageMeter, measure_usage

__all__ = [
    "CACHE_MODES",
    "DEFAULT_MODEL",
    "FATAL_ERRORS",
    "Confidence",
    "CorruptCacheError",
    "LMConfig",
    "ProviderError",
    "RecordedRejectionError",
    "ReplayMissError",
    "ReplayStore",
    "Usage",
    "UsageMeter",
    "configure_cache",
    "field_confidence",
    "make_lm",
    "measure_usage",
    "normalize_logprobs",
    "span_confidence",
]
