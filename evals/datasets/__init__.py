"""Transition datasets: the Word2World format, the builder, planning task sets."""

from worldevolver.evals.datasets.word2world import (
    LoadResult,
    Trajectory,
    TransitionStep,
    Turn,
    Word2WorldError,
    load_word2world,
    write_word2world,
)

__all__ = [
    "LoadResult",
    "Trajectory",
    "TransitionStep",
    "Turn",
    "Word2WorldError",
    "load_word2world",
    "write_word2world",
]
