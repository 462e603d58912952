"""The deterministic factorizer of ALFWorld (TextWorld) observations.

ALFWorld renders observations from a fixed set of TextWorld templates ("You arrive at
countertop 1. On the countertop 1, you see a mug 3."), so each sentence is matched against
one regular expression per template and turned into triples with no LLM call. ``it``
refers to the receptacle of the previous sentence. The game banner
(:data:`BANNER`, any case) is the one recognised line that yields nothing; every other
unrecognised sentence becomes the fallback triple ``(sentence, "says", "")``.
"""

from __future__ import annotations

import re

from worldevolver.memory.factorizers import (
    TemplateParser,
    Triple,
    fallback_triple,
    norm_term,
    split_list,
    split_sentences,
)

BANNER = "-= Welcome to TextWorld, ALFRED! =-"
"""The banner line that opens every ALFWorld game."""
_BANNER_LOWER = BANNER.lower()

_ALF_PATTERNS: list[tuple[re.Pattern[str], str]] = [
    (re.compile(p, re.IGNORECASE), kind)
    for p, kind in [
        (r"^your task is to: (?P<x>.+)$", "task"),
        (r"^you are in the middle of a room$", "middle"),
        (r"^looking quickly around you, you see (?P<list>.+)$", "around"),
        (r"^you arrive at (?:loc \d+|(?P<x>.+?))$", "arrive"),
        (r"^you are facing (?P<x>.+)$", "facing"),
        (r"^next to it, you see (?P<list>.+)$", "nextto"),
        (r"^(?P<prep>on|in) (?P<x>it|the .+?), you see (?P<list>.+)$", "contents"),
        (r"^(?P<x>the .+?) is (?P<s>open|closed)$", "state"),
        (r"^you (?P<v>open|close) (?P<x>.+)$", "openclose"),
        (r"^you pick up (?P<x>.+?) from (?P<y>.+)$", "pick"),
        (r"^you (?:put|move) (?P<x>.+?) (?:in|on|to|in/on|into|onto) (?P<y>.+)$", "place"),
        (r"^you (?P<v>heat|cool|clean) (?P<x>.+?) using (?P<y>.+)$", "transform"),
        (r"^you turn (?P<s>on|off) (?P<x>.+)$", "turn"),
        (r"^you slice (?P<x>.+?) using (?P<y>.+)$", "slice"),
        (r"^you are carrying: (?P<list>.+)$", "carrying"),
        (r"^you are not carrying anything$", "carrying_none"),
        (r"^nothing happens$", "nothing"),
        (r"^this is a (?P<s>hot|cool|clean|normal|sliced) (?P<x>.+)$", "examine"),
        (r"^there'?s nothing special about (?P<x>.+)$", "special"),
    ]
]
_TRANSFORM_STATE = {"heat": "hot", "cool": "cool", "clean": "clean"}


class ALFWorldParser(TemplateParser):
    """Deterministic factorizer for ALFWorld (TextWorld) observations."""

    name = "alfworld"

    def _parse(self, text: str) -> set[Triple]:
        out: set[Triple] = set()
        last: str | None = None  # receptacle that "it" refers to
        for line in text.splitlines():
            if line.strip().lower() == _BANNER_LOWER:
                continue
            for sent in split_sentences(line):
                last = self._sentence(sent, last, out)
        return out

    def _sentence(self, sent: str, last: str | None, out: set[Triple]) -> str | None:
        for pat, kind in _ALF_PATTERNS:
            m = pat.match(sent)
            if m is None:
                continue
            g = {k: (norm_term(v) if v is not None else None) for k, v in m.groupdict().items()}
            x, y = g.get("x"), g.get("y")
            if kind == "task":
                out.add(Triple("task", "is", x or ""))
            elif kind == "middle":
                out.add(Triple("agent", "at", "middle of room"))
                return "room"
            elif kind == "around":
                out.update(Triple(item, "in", "room") for item in split_list(m["list"]))
            elif kind == "arrive":
                if x is None:  # "You arrive at loc 5." (older games)
                    out.add(Triple("agent", "at", norm_term(sent.split(" at ", 1)[1])))
                    return last
                out.add(Triple("agent", "at", x))
                return x
            elif kind == "facing":
                out.add(Triple("agent", "at", x or ""))
                return x
            elif kind == "nextto":
                self._items(m["list"], "near", last or "agent", out)
            elif kind == "contents":
                recep = last if x == "it" else x
                self._items(m["list"], m["prep"].lower(), recep or "it", out)
                return recep
            elif kind == "state":
                out.add(Triple(x or "", "is", m["s"].lower()))
                return x
            elif kind == "openclose":
                verb = m["v"].lower()
                out.add(Triple(x or "", "is", "open" if verb == "open" else "closed"))
                return x
            elif kind == "pick":
                out.add(Triple("agent", "holds", x or ""))
                out.add(Triple(x or "", "taken from", y or ""))
            elif kind == "place":
                out.add(Triple(x or "", "placed in/on", y or ""))
            elif kind == "transform":
                out.add(Triple(x or "", "is", _TRANSFORM_STATE[m["v"].lower()]))
                out.add(Triple(x or "", m["v"].lower() + "ed using", y or ""))
            elif kind == "turn":
                out.add(Triple(x or "", "is", m["s"].lower()))
            elif kind == "slice":
                out.add(Triple(x or "", "is", "sliced"))
                out.add(Triple(x or "", "sliced using", y or ""))
            elif kind == "carrying":
                out.update(Triple("agent", "holds", item) for item in split_list(m["list"]))
            elif kind == "carrying_none":
                out.add(Triple("agent", "holds", "nothing"))
            elif kind == "nothing":
                out.add(Triple("action", "result", "nothing happens"))
            elif kind == "examine":
                out.add(Triple(x or "", "is", m["s"].lower()))
            elif kind == "special":
                out.add(Triple(x or "", "is", "normal"))
            return last
        out.add(fallback_triple(sent))
        return last

    @staticmethod
    def _items(raw: str, rel: str, holder: str, out: set[Triple]) -> None:
        items = split_list(raw)
        if items == ["nothing"]:
            out.add(Triple(holder, "contains", "nothing"))
        else:
            out.update(Triple(item, rel, holder) for item in items)
