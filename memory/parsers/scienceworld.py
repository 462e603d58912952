"""The deterministic factorizer of ScienceWorld observations.

ScienceWorld renders rooms as a "This room is called X. In it, you see:" paragraph
followed by tab-indented object lines (an indented line belongs to the list its parent
line opened), and objects as descriptions such as ``a oven, which is turned off``,
``a thermometer, currently reading a temperature of 10 degrees celsius`` or
``a bowl (containing a red apple, a banana)``. Action replies are one-sentence templates.
Each sentence is matched against one regular expression per template. An unrecognised
first sentence of an item line, or of any line when it is a short noun phrase with an
article (``a painting``), is read as an object description; any other unrecognised
sentence becomes the fallback triple ``(sentence, "says", "")``.
"""

from __future__ import annotations

import re
from typing import Any

from worldevolver.memory.factorizers import (
    TemplateParser,
    Triple,
    fallback_triple,
    norm_term,
    split_sentences,
    split_top,
)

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

