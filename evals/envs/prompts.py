"""An environment's agent system prompts, composed on first access.

An environment gives its own texts (the intro and action list before the style's turn
instruction and response format, and optional texts after them, per style); the generic
texts live in :mod:`worldevolver.signatures.agents`, which imports DSPy, so
:class:`AgentPrompts` composes the prompts only when one is first read and importing an
environment's spec stays cheap.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence


class AgentPrompts(Mapping[str, str]):
    """``style -> system prompt`` (``react``, ``reflact``), built on first access.

    Args:
        head: the environment's texts before the style's turn and format texts.
        tail: per style, the environment's texts after them.
    """

    def __init__(self, head: Sequence[str], tail: Mapping[str, Sequence[str]] | None = None) -> None:
        self._head = tuple(head)
        self._tail = {style: tuple(texts) for style, texts in (tail or {}).items()}
        self._built: dict[str, str] | None = None

    def _table(self) -> dict[str, str]:
        if self._built is None:
            from worldevolver.signatures.agents import STYLE_TEXTS, compose_agent_prompt

            self._built = {s: compose_agent_prompt(s, self._head, self._tail.get(s, ())) for s in STYLE_TEXTS}
        return self._built

    def __getitem__(self, style: str) -> str:
        return self._table()[style]

    def __iter__(self) -> Iterator[str]:
        return iter(self._table())

    def __len__(self) -> int:
        return len(self._table())
