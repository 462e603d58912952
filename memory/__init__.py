"""Episodic memory M_E, semantic memory M_S, observation factorizers g, embeddings.

Import from the submodules (``worldevolver.memory.episodic`` ...); the names below are
re-exported for convenience. The deterministic per-environment parsers live in
``worldevolver.memory.parsers``.
"""

from worldevolver.memory.embeddings import (
    CachedEmbedder,
    Embedder,
    LiteLLMEmbedder,
    MiniLMEmbedder,
    make_embedder,
)
from worldevolver.memory.episodic import (
    EpisodicMemory,
    Provenance,
    Retrieved,
    Transition,
)
from worldevolver.memory.factorizers import CallableFactorizer, Factorizer, TemplateParser, Triple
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
    "CachedEmbedder", "CallableFactorizer", "Critic", "CriticOutcome", "Embedder", "EpisodicMemory",
    "Factorizer", "LiteLLMEmbedder", "MemoryFileError", "MiniLMEmbedder", "Mismatch", "Provenance",
    "RAWMLibrary", "RenderedRules", "Retrieved", "Rule", "RuleProposal", "SemanticMemory", "TemplateParser",
    "Transition", "Triple", "exclude_from_step", "make_embedder",
]
