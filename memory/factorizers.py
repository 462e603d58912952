"""Observation factorizers g: text -> set of (subject, relation, object) triples.

Paper Sec. 3.2: predictions and observations are compared in a factorized state
space, ``ẑ = g(ô)`` vs ``z = g(o)``; a mismatch is ``ẑ ≠ z``. ALFWorld and ScienceWorld
render observations from templates, so deterministic parsers recover the triples with
no LLM call and no hallucination. Any sentence a parser does not recognise becomes the
fallback triple ``(normalised sentence, "says", "")`` so no text is silently dropped
(the ALFWorld ``-= Welcome to TextWorld, ALFRED! =-`` banner is the one recognised
sentence that yields nothing). An LLM factorizer plugs in through
:class:`CallableFactorizer`.

Terms are normalised: lowercase, whitespace collapsed, leading article (a/an/the)
and trailing punctuation removed.
"""

from __future__ import annotations

import json
import re
from collections import OrderedDict
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple, Protocol, runtime_checkable

from pydantic import BaseModel


class Triple(NamedTuple):
    """One factorized fact."""

    subject: str
    relation: str
    object: str


TripleSet = frozenset[Triple]


@runtime_checkable
class Factorizer(Protocol):
    """Maps observation text to a set of triples."""

    def factorize(self, text: str) -> TripleSet:
        """Factorize ``text``."""
        ...


_ARTICLE_RE = re.compile(r"^(?:a|an|the)\s+")
_WS_RE = re.compile(r"\s+")


def norm_term(text: str) -> str:
    """Normalise an entity/relation term (lowercase, no article, no end punctuation)."""
    t = _WS_RE.sub(" ", str(text)).strip().lower().strip(" .,;:!?")
    return _ARTICLE_RE.sub("", t).strip()


def fallback_triple(sentence: str) -> Triple:
    """The triple of an unrecognised sentence: ``(normalised sentence, "says", "")``."""
    return Triple(_WS_RE.sub(" ", sentence).strip().lower().rstrip(" ."), "says", "")


def split_top(text: str, seps: tuple[str, ...]) -> list[str]:
    """Split ``text`` on any of ``seps`` outside parentheses; empty parts dropped."""
    parts: list[str] = []
    depth, start, i = 0, 0, 0
    while i < len(text):
        ch = text[i]
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth = max(0, depth - 1)
        elif depth == 0:
            sep = next((s for s in seps if text.startswith(s, i)), None)
            if sep is not None:
                parts.append(text[start:i])
                i += len(sep)
                start = i
                continue
        i += 1
    parts.append(text[start:])
    return [p.strip() for p in parts if p.strip()]


def split_sentences(text: str) -> list[str]:
    """Sentences of one line: split after ``.``/``!``/``?`` + space outside parentheses."""
    out = []
    for part in split_top(text.strip(), (". ", "! ", "? ")):
        part = part.strip()
        out.append(part[:-1].strip() if part[-1:] in ".!?" else part)
    return [s for s in out if s]


def split_list(text: str) -> list[str]:
    """Items of an English list: ``a x, a y, and a z`` (parentheses respected)."""
    items = []
    for part in split_top(text, (", and ", ", ", " and ")):
        part = norm_term(part)
        if part:
            items.append(part)
    return items


class _LRU:
    """Tiny LRU map used to cache factorizations of identical text."""

    def __init__(self, maxsize: int) -> None:
        self.maxsize = maxsize
        self._data: OrderedDict[str, TripleSet] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def get(self, key: str) -> TripleSet | None:
        value = self._data.get(key)
        if value is None:
            self.misses += 1
            return None
        self.hits += 1
        self._data.move_to_end(key)
        return value

    def put(self, key: str, value: TripleSet) -> None:
        self._data[key] = value
        self._data.move_to_end(key)
        while len(self._data) > self.maxsize:
            self._data.popitem(last=False)

    def __len__(self) -> int:
        return len(self._data)


class TemplateParser:
    """Base class: LRU-cached, sentence-level deterministic parser.

    Args:
        cache_size: Number of distinct texts whose factorization is kept.
    """

    name = "template"

    def __init__(self, cache_size: int = 4096) -> None:
        self.cache = _LRU(cache_size)

    def factorize(self, text: str) -> TripleSet:
        """Triples of ``text`` (cached by exact text)."""
        hit = self.cache.get(text)
        if hit is not None:
            return hit
        result = frozenset(self._parse(text))
        self.cache.put(text, result)
        return result

    def _parse(self, text: str) -> set[Triple]:
        raise NotImplementedError


# ---------------------------------------------------------------- ALFWorld

_ALF_BANNER_RE = re.compile(r"^-= welcome to textworld, alfred! =-$", re.IGNORECASE)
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
            if _ALF_BANNER_RE.match(line.strip()):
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


# ------------------------------------------------------------- ScienceWorld

_MAX_HEAD_WORDS = 5
_DISCONNECTING_RE = re.compile(r"^\(disconnecting (?P<x>[^)]+)\)\s*", re.IGNORECASE)
_SW_HEAD_RE = re.compile(r"^(?:a|an|the)\s+\S", re.IGNORECASE)
_SW_SENTENCES: list[tuple[re.Pattern[str], str]] = [
    (re.compile(p, re.IGNORECASE | re.DOTALL), kind)
    for p, kind in [
        (r"^this (?:room|outside location|location) is called (?P<x>.+)$", "room"),
        (r"^(?:in it, you see|here you see):?\s*(?P<list>.*)$", "room_contents"),
        (r"^(?P<prep>inside) (?P<x>.+?) is:\s*(?P<list>.*)$", "contents"),
        (r"^you also see:?\s*(?P<list>.*)$", "exits"),
        (r"^in your inventory, you see:?\s*(?P<list>.*)$", "inventory"),
        (r"^(?P<prep>in|on) (?P<x>.+?) is:\s*(?P<list>.*)$", "contents"),
        (r"^you move to (?P<x>.+)$", "move_to"),
        (r"^you go to (?P<x>.+)$", "move_to"),
        (r"^you move (?P<x>.+?) to (?P<y>.+)$", "move_obj"),
        (r"^you focus on (?P<x>.+)$", "focus"),
        (r"^(?:no known action matches that input|unknown action)$", "unknown_action"),
        (r"^type 'help' for a list of actions.*$", "hint"),
        (r"^ambiguous request: please enter the number for the action you intended.*$", "ambiguous"),
        (r"^(?P<n>\d+):\s*(?P<x>.+)$", "option"),
        (r"^terminal (?P<a>\d+) on (?P<x>.+?) is now connected to "
         r"terminal (?P<b>\d+) on (?P<y>.+)$", "connect"),
        (r"^(?P<x>.+?) has been disconnected$", "disconnected"),
        (r"^you pour (?:the contents of )?(?P<x>.+?) into (?P<y>.+)$", "pour"),
        (r"^(?P<x>.+?) measures a temperature of (?P<y>.+)$", "measure"),
        (r"^you decide to wait for (?P<x>\d+) iterations?$", "wait"),
        (r"^(?P<x>the .+?|it) is now (?P<s>.+)$", "state"),
        (r"^the (?P<x>.+?) door is (?P<s>open|closed)$", "door"),
        (r"^(?P<x>the .+?) is (?P<s>not .+|open|closed|on|off|activated|deactivated)$", "state"),
    ]
]
_WHICH_RE = re.compile(r",\s*which is (?P<s>[^,()]+)$", re.IGNORECASE)
_READING_RE = re.compile(r",\s*currently reading a temperature of (?P<t>.+)$", re.IGNORECASE)
_SUBSTANCE_RE = re.compile(r"^(?:a |an |the )?substance called ", re.IGNORECASE)
_STATE_WORDS = {"turned on": "on", "turned off": "off"}


def _strip_paren(head: str) -> tuple[str, str | None]:
    """Split a trailing top-level ``(...)`` off ``head``."""
    head = head.strip()
    if not head.endswith(")"):
        return head, None
    depth = 0
    for i in range(len(head) - 1, -1, -1):
        if head[i] == ")":
            depth += 1
        elif head[i] == "(":
            depth -= 1
            if depth == 0:
                return head[:i].strip(), head[i + 1 : -1].strip()
    return head, None


def _looks_like_head(sent: str) -> bool:
    """A bare object description such as ``a stove, which is turned on`` (short noun phrase)."""
    if not _SW_HEAD_RE.match(sent):
        return False
    name = _strip_paren(sent)[0].split(",")[0]
    return len(name.split()) <= _MAX_HEAD_WORDS


class ScienceWorldParser(TemplateParser):
    """Deterministic factorizer for ScienceWorld observations."""

    name = "scienceworld"

    def _parse(self, text: str) -> set[Triple]:
        out: set[Triple] = set()
        room = "room"
        # (container, relation) that item lines indented by d tabs belong to
        ctx: dict[int, tuple[str, str]] = {}
        for raw in text.split("\n"):
            if not raw.strip():
                continue
            disc = _DISCONNECTING_RE.match(raw)
            if disc:
                out.add(Triple(norm_term(disc["x"]), "is", "disconnected"))
                raw = raw[disc.end():]
            depth = len(raw) - len(raw.lstrip("\t"))
            parent = ctx.get(depth) if depth else None
            if depth and parent is None:  # indented beyond any open list: attach to the deepest
                parent = ctx.get(max(ctx)) if ctx else None
            sub, room = self._paragraph(raw.strip(), parent, room, out)
            if sub is not None:  # the line opened a list ("In it, you see:", "In the X is:")
                ctx = {d: c for d, c in ctx.items() if d <= depth}
                ctx[depth + 1] = sub
        return out

    def _paragraph(self, para: str, item_of: tuple[str, str] | None, room: str,
                   out: set[Triple]) -> tuple[tuple[str, str] | None, str]:
        """Parse one line into ``out``.

        Returns:
            The (container, relation) context if the line opens an item list, and the
            current room (updated by "This room is called ..." or "You move to ...").
        """
        new_ctx: tuple[str, str] | None = None
        current: str | None = None
        head_before: int | None = None
        for i, sent in enumerate(split_sentences(para)):
            kind, m = self._match(sent)
            if kind is None and i == 0 and item_of is not None:
                current = self._describe(sent, item_of, out)
                continue
            if kind is None and i == 0 and _looks_like_head(sent):
                head_before = len(out)
                current = self._describe(sent, None, out)
                continue
            if kind is None:
                out.add(fallback_triple(sent))
                continue
            if kind == "hint":  # constant boilerplate after "Unknown action."
                continue
            g = {k: (norm_term(v) if v else None) for k, v in m.groupdict().items() if k != "list"}
            x, y = g.get("x") or "", g.get("y") or ""
            lst = (m.groupdict().get("list") or "").strip()
            if kind == "room":
                room = x
                out.add(Triple("agent", "in", x))
            elif kind in ("room_contents", "exits", "inventory", "contents"):
                if kind == "contents":
                    holder, rel = x, m["prep"].lower().replace("inside", "in")
                elif kind == "inventory":
                    holder, rel = "inventory", "in"
                else:
                    holder, rel = room, "in"
                if lst:
                    self._list(lst, holder, rel, out)
                else:
                    new_ctx = (holder, rel)
            elif kind == "door":
                out.add(Triple(x, "door", g["s"] or ""))
            elif kind == "move_to":
                room = x
                out.add(Triple("agent", "in", x))
            elif kind == "move_obj":
                out.add(Triple(x, "in", y))
            elif kind == "focus":
                out.add(Triple("agent", "focuses on", x))
            elif kind == "unknown_action":
                out.add(Triple("action", "result", "no known action"))
            elif kind == "ambiguous":
                out.add(Triple("action", "result", "ambiguous request"))
            elif kind == "option":
                out.add(Triple("option " + (g["n"] or ""), "is", x))
            elif kind == "connect":
                out.add(Triple(f"{x} terminal {g['a']}", "connected to", f"{y} terminal {g['b']}"))
            elif kind == "disconnected":
                out.add(Triple(x, "is", "disconnected"))
            elif kind == "pour":
                out.add(Triple(x, "poured into", y))
            elif kind == "measure":
                out.add(Triple(x, "temperature", y))
            elif kind == "wait":
                out.add(Triple("agent", "waits", x))
            elif kind == "state":
                subj = current if x == "it" and current else x
                out.add(Triple(subj, "is", _STATE_WORDS.get(g["s"] or "", g["s"] or "")))
        if current is not None and head_before == len(out):  # a bare "look at" head: "a painting"
            out.add(Triple(current, "observed", ""))
        return new_ctx, room

    @staticmethod
    def _match(sent: str) -> tuple[str | None, Any]:
        for pat, kind in _SW_SENTENCES:
            m = pat.match(sent)
            if m is not None:
                return kind, m
        return None, None

    def _list(self, raw: str, holder: str, rel: str, out: set[Triple]) -> None:
        items = split_top(raw, (", and ", ", "))
        if [norm_term(i) for i in items] == ["nothing"]:
            out.add(Triple(holder, "contains", "nothing"))
            return
        for item in items:
            self._describe(item, (holder, rel), out)

    def _describe(self, head: str, item_of: tuple[str, str] | None, out: set[Triple]) -> str:
        """Parse an object description ``a oven, which is turned off (containing ...)``."""
        head, paren = _strip_paren(head)
        props: list[Triple] = []
        reading = _READING_RE.search(head)
        if reading:
            head = head[: reading.start()]
        which = _WHICH_RE.search(head)
        if which:
            head = head[: which.start()]
        name = norm_term(_SUBSTANCE_RE.sub("", head.strip()))
        if reading:
            props.append(Triple(name, "temperature", norm_term(reading["t"])))
        if which:
            state = norm_term(which["s"])
            props.append(Triple(name, "is", _STATE_WORDS.get(state, state)))
        if item_of is not None:
            out.add(Triple(name, item_of[1], item_of[0]))
        out.update(props)
        if paren is not None:
            low = paren.lower()
            if low.startswith("containing "):
                self._list(paren[len("containing "):], name, "in", out)
            elif low.startswith("that is "):
                out.add(Triple(name, "is", norm_term(paren[len("that is "):])))
            else:
                out.add(Triple(name, "note", norm_term(paren)))
        return name


def factorizer_for(env: str, cache_size: int = 4096) -> TemplateParser:
    """The deterministic parser for ``env`` (``"alfworld"`` or ``"scienceworld"``)."""
    key = env.lower().replace("_", "").replace("-", "")
    if key == "alfworld":
        return ALFWorldParser(cache_size)
    if key == "scienceworld":
        return ScienceWorldParser(cache_size)
    raise ValueError(f"no template parser for environment {env!r}")


# ----------------------------------------------------------- LLM adapters

_JSON_ARRAY_RE = re.compile(r"\[.*\]", re.DOTALL)


class FactorizerStats(BaseModel):
    """Counters of a :class:`CallableFactorizer`."""

    calls: int = 0
    failures: int = 0
    bad_items: int = 0


class CallableFactorizer:
    """Adapts an injected ``text -> list[list[str]]`` function (e.g. a DSPy program).

    The function may also return a JSON string (optionally inside prose or code
    fences). An exception or unparseable output yields the empty set and counts a
    failure; items that are not 3 strings are skipped and counted. Only successful
    results are cached.

    Args:
        fn: The LLM factorizer.
        cache_size: LRU size for identical texts.
    """

    def __init__(self, fn: Callable[[str], Any], cache_size: int = 4096) -> None:
        self.fn = fn
        self.cache = _LRU(cache_size)
        self.stats = FactorizerStats()

    def factorize(self, text: str) -> TripleSet:
        """Triples from the injected function (empty set on failure)."""
        hit = self.cache.get(text)
        if hit is not None:
            return hit
        self.stats.calls += 1
        try:
            rows = self._rows(self.fn(text))
        except Exception:  # noqa: BLE001 - an LLM failure must not propagate into the loop
            self.stats.failures += 1
            return frozenset()
        triples: set[Triple] = set()
        for row in rows:
            if isinstance(row, list | tuple) and len(row) == 3 and all(isinstance(v, str) for v in row):
                triples.add(Triple(norm_term(row[0]), norm_term(row[1]), norm_term(row[2])))
            else:
                self.stats.bad_items += 1
        result = frozenset(triples)
        self.cache.put(text, result)
        return result

    @staticmethod
    def _rows(output: Any) -> list[Any]:
        if isinstance(output, str):
            try:
                output = json.loads(output)
            except json.JSONDecodeError:
                m = _JSON_ARRAY_RE.search(output)
                if m is None:
                    raise ValueError("no JSON array in factorizer output") from None
                output = json.loads(m.group(0))
        if isinstance(output, dict):
            output = output.get("triples", output.get("facts"))
        if not isinstance(output, list | tuple):
            raise ValueError(f"factorizer output is {type(output).__name__}, expected a list")
        return list(output)


def is_mismatch(prediction: str, gold: str, g: Factorizer) -> bool:
    """``ẑ ≠ z``: the factorized prediction and observation differ."""
    return g.factorize(prediction) != g.factorize(gold)


def triple_jaccard(a: TripleSet, b: TripleSet) -> float:
    """Jaccard of two triple sets (1.0 when both are empty)."""
    if not a and not b:
        return 1.0
    return len(a & b) / len(a | b)


def agreement(parser: Factorizer, other: Factorizer, texts: Iterable[str]) -> float:
    """Mean per-text Jaccard between the triple sets of two factorizers.

    Raises:
        ValueError: ``texts`` is empty.
    """
    scores = [triple_jaccard(parser.factorize(t), other.factorize(t)) for t in texts]
    if not scores:
        raise ValueError("agreement needs at least one text")
    return sum(scores) / len(scores)
