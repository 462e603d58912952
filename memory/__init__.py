"""Episodic memory M_E, semantic memory M_S, observation factorizers g, embeddings.

Import from the submodules (``worldevolver.memory.episodic`` ...); the names below are
re-exported for convenience.
"""

from worldevolver.memory.embeddings import (
    CachedEmbedder,
    Embedder,
    LiteLLMEmbedder,
    MiniLMEmbedder,
    make_embedder,
)
from worldevolver.memory.episodic import (
    COMPLETION_LABELS,
    PAPER_LABELS,
    CardLabels,
    EpisodicMemory,
    Provenance,
    Retrieved,
    Transition,
)
from worldevolver.memory.factorizers import (
    ALFWorldParser,
    CallableFactorizer,
    Factorizer,
    ScienceWorldParser,
    Triple,
    agreement,
    factorizer_for,
    is_mismatch,
)
from worldevolver.memory.rawm_library import RAWMLibrary, exclude_from_step
from worldevolver.memory.semantic import (
    Critic,
    CriticOutcome,
    Mismatch,
    RenderedRules,
    Rule,
    RuleProposal,
    SemanticMemory,
)
from worldevolver.memory.store import MemoryFileError

__all__ = [
    "ALFWorldParser", "COMPLETION_LABELS", "CachedEmbedder", "CallableFactorizer", "CardLabels", "Critic",
    "CriticOutcome", "Embedder", "EpisodicMemory", "Factorizer", "LiteLLMEmbedder", "MemoryFileError",
    "MiniLMEmbedder", "Mismatch", "PAPER_LABELS", "Provenance", "RAWMLibrary", "RenderedRules", "Retrieved",
    "Rule", "RuleProposal", "ScienceWorldParser", "SemanticMemory", "Transition", "Triple", "agreement",
    "exclude_from_step", "factorizer_for", "is_mismatch", "make_embedder",
]
