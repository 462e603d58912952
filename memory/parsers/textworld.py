"""The deterministic factorizer of TextWorld observations (generated games, ``house`` theme).

A room description starts with its header ``-= Office =-``; TextWorld's text grammar then
writes an intro line and paragraphs on the objects, the exits and the floor, each from many
templates padded with flavour sentences. Inside a room description the parser keeps what
names state (objects present and their open/closed/locked state, what lies in or on what,
exits, doors, the floor) and drops the flavour, which is fixed per game and says nothing.
Anywhere else (action replies, ``examine``, refusals) an unrecognised sentence becomes the
fallback triple ``(sentence, "says", "")``. The reset's objective, printed before the first
header, becomes ``("task", "is", objective)``. The room is the subject of exits and the object of
``in``; ``it`` and "the thing" refer to the last object named.
"""

from __future__ import annotations

import re

from worldevolver.memory.factorizers import TemplateParser, Triple, fallback_triple, norm_term, split_list

_DIRS = ("north", "south", "east", "west")
_DIR_RE = re.compile(r"\b(north|south|east|west)\b", re.IGNORECASE)
_HEADER_RE = re.compile(r"^-=\s*(?P<x>.+?)\s*=-$")
_OBJECTIVE_RE = re.compile(r"textworld|^your objective is", re.IGNORECASE)
_IMPLICIT_RE = re.compile(r"^\((?:with |in |on |into |from )?(?:the )?[^()]+\)$")  # "(with the key)"
_SENTENCE_RE = re.compile(  # sentence ends, and examine replies that glue "It is open." on without a period
    r"(?<=[.!?])\s+(?=[A-Z\"(*])|"
    r"(?<=[a-z]) (?=You can(?:'t)? see inside|There is a lock|It is (?:open|closed|locked)\b)")
_STATE = {"locked": "locked", "closed": "closed", "open": "open", "opened": "open"}
_PLACE = r"(?:\s+(?:here|in the room|in a room|nearby|close by|in the corner|right there by you))?"
_FLAVOUR_TAIL = re.compile(r"(?:,\s*(?:so there's that|so why not take a picture.*)|[!.]+)$", re.IGNORECASE)
_LOOKING = re.compile(r"^(?:\w+ )+?looking ")  # "standard looking portmanteau"


def _rx(pattern: str) -> re.Pattern[str]:
    return re.compile(pattern, re.IGNORECASE)


# (regex, label) of the game's refusals; the label becomes ("action", "result", label).
REFUSALS: list[tuple[re.Pattern[str], str]] = [(_rx(p), label) for p, label in [
    (r"^you can't see any such thing$", "can't see any such thing"),
    (r"^that's not a verb i recognise$", "not a verb"),
    (r"^you can't go that way$", "can't go that way"),
    (r"^what do you want to .+$", "incomplete command"),
    (r"^you haven't got that$", "not carried"),
    (r"^you need to take .+ first$", "not carried"),
    (r"^you already have that$", "already carried"),
    (r"^(?:that's|the .+ is) fixed in place$", "fixed in place"),
    (r"^that's plainly inedible$", "inedible"),
    (r"^that's already (?P<s>open|closed)$", "already {s}"),
    (r"^that's (?P<s>locked|unlocked) at the moment$", "already {s}"),
    (r"^that doesn't seem to fit the lock$", "wrong key"),
    (r"^putting things on .+ would achieve nothing$", "not a supporter"),
    (r"^that can't contain things$", "not a container"),
    (r"^it isn't something you can (?P<v>open|close)$", "cannot {v}"),
    (r"^i beg your pardon\?*$", "empty command"),
    (r"^you'll have to say which compass direction to go in$", "no direction"),
    (r"^you have to be more specific$", "too vague"),
    (r"^i only understood you as far as .+$", "partly understood"),
    (r"^you see nothing unexpected in that direction$", "nothing unexpected"),
    (r"^violence isn't the answer to this one$", "violence"),
]]
_NOISE = _rx(r"^(?:not bad|would you like to restart, restore a saved game, quit or undo the last command\?*|"
             r"please give one of the answers above)$")
_NEEDS: list[tuple[re.Pattern[str], str, str]] = [  # refusals that also tell an object's state
    (_rx(r"^you have to unlock (?:the )?(?P<x>.+?) with .+ first$"), "locked", "needs unlocking"),
    (_rx(r"^you have to open (?:the )?(?P<x>.+?) first$"), "closed", "needs opening"),
    (_rx(r"^first you would have to close (?:the )?(?P<x>.+)$"), "open", "needs closing"),
]
_ACTIONS: list[tuple[re.Pattern[str], str]] = [(_rx(p), kind) for p, kind in [
    (r"^you pick up (?:the )?(?P<x>.+?) from the ground$", "pick"),
    (r"^you take (?:the )?(?P<x>.+?) from (?:the )?(?P<y>.+)$", "take"),
    (r"^you drop (?:the )?(?P<x>.+?) on the ground$", "drop"),
    (r"^you put (?:the )?(?P<x>.+?) on (?:the )?(?P<y>.+)$", "put"),
    (r"^you put (?:the )?(?P<x>.+?) into (?:the )?(?P<y>.+)$", "insert"),
    (r"^you open (?:the )?(?P<x>.+?)(?:, revealing (?P<list>.+))?$", "open"),
    (r"^you (?P<v>close|unlock|lock) (?:the )?(?P<x>.+)$", "state"),
    (r"^you eat (?:the )?(?P<x>.+)$", "eat"),
    (r"^you are carrying:?\s*(?P<list>.+)$", "carrying"),
    (r"^your score has just gone up by (?P<n>\w+) points?$", "score_up"),
    (r"^\*\*\* the end \*\*\*$", "won"),
    (r"^\*\*\* you lost! \*\*\*$", "lost"),
    (r"^you (?:have so far )?scored (?P<n>\d+) out of a possible (?P<m>\d+), in \d+ turns?$", "score"),
]]
_VERB_STATE = {"close": "closed", "unlock": "unlocked", "lock": "locked"}
# Sentences that name state inside room descriptions and examine replies (searched, not matched).
_DOOR_RE = _rx(r"there is (?:a|an) (?P<s>open|closed|locked) (?P<x>.+?) leading (?P<d>north|south|east|west)")
_EXIT_RE = _rx(r"exits? to the |try going |leave by the |go (?:north|south|east|west) from here|why not go |"
               r"if you go |exits? (?:unblocked|unguarded) lies? to the ")
_FLOOR_RE = _rx(r"^there (?:is|are) (?P<list>.+) on the floor$")
_ON_RE = _rx(r"^on the (?P<x>.+?),? (?:is|are|you (?:can )?(?:see|make out)) (?P<list>.+)$")
_IN_RE = _rx(r"^in the (?P<x>.+?),? (?:is|are|you (?:can )?see) (?P<list>.+)$")
_SEE_ON_RE = _rx(r"^you (?:can )?(?:see|make out) (?P<list>.+) on the (?P<x>.+)$")
_CONTAINS_RE = _rx(r"^(?:(?:it is|you can see that it is|upon examination, you see that it is) [\w ]+?, and )?"
                   r"(?P<x>the .+?|it)?\s*(?:contains|has|is filled with|reveals inside it|holds|shelters|"
                   r"offers you|reveals to you) (?P<list>(?:a|an|the|some) .+)$")
_IN_IT_RE = _rx(r"^(?:also, )?(?:in it, you can see|"
                r"there (?:is|are) (?P<l2>.+?) (?:found )?in (?:it|this silly .+)$|let's see what's inside -|"
                r"(?:contents|contained within|inside are the following|inventory is as follows|"
                r"here's what's inside)-|.*oh, how they also contained)\s*(?P<list>.*)$")
_IN_NAMED_RE = _rx(r"^(?:you can see|there (?:is|are)) (?P<list>.+?) (?:found )?in the (?P<x>.+)$")
_EMPTY_NAMED_RE = _rx(r"^(?:the (?P<x>.+?) (?:is empty|appears to be empty|hasn't got anything on it)|"
                      r"there isn't a thing on the (?P<y>.+))\b")
_EMPTY_IT_RE = _rx(r"^empty$|isn't a thing on it|the thing is empty|hasn't got anything on it|"
                   r"nothing on this piece of|taken everything off it|has nothing on it|there's nothing here")
_STANDING_RE = _rx(r"^(?:a|an) (?P<s>locked|closed|open|opened) (?P<x>.+?) is" + _PLACE + "$")
_MENTION_RE = _rx(r"^(?:.*\b(?:see|seeing|make out|find|notice|follow it to|fall onto|it's(?: just)?|reveal|"
                  r"here's|look over there!|over there,|other than)\s+)?(?:a|an)\s+(?P<x>.+?)" + _PLACE + "$")
_SUBJECT_RE = _rx(r"^(?:the (?P<x>.+?) (?:looks|seems|appears|is|would seem)\b|"
                  r"it(?:'s| is what it is,) (?:a|an) (?P<y>.+))")
_STATE_RE = _rx(r"^the (?P<x>.+?) is (?P<s>locked|closed|open)$")
_OPEN_HINTS = [(_rx(r"\bit is (open|closed|locked)$"), None), (_rx(r"\byou can see inside it$"), "open"),
               (_rx(r"\byou can't see inside it because"), "closed"), (_rx(r"\bthere is a lock on it$"), "locked")]


def _sentences(line: str) -> list[str]:
    return [s.strip() for s in _SENTENCE_RE.split(line) if s.strip()]


def _name(raw: str) -> tuple[str, str | None]:
    """An object phrase ``opened standard looking chest`` -> (``chest``, ``open``)."""
    text = _FLAVOUR_TAIL.sub("", raw.strip()).split(", which ")[0]
    words = text.split(" ", 1)
    state = _STATE.get(words[0].lower()) if len(words) > 1 else None
    if state:
        text = words[1]
    return norm_term(_LOOKING.sub("", text)), state


class TextWorldParser(TemplateParser):
    """Deterministic factorizer for TextWorld observations."""

    name = "textworld"

    def _parse(self, text: str) -> set[Triple]:
        out: set[Triple] = set()
        lines = [ln.strip() for ln in text.strip().split("\n")]
        header = next((i for i, ln in enumerate(lines) if _HEADER_RE.match(ln)), None)
        objective = " ".join(ln for ln in lines[:header or 0] if ln)
        if _OBJECTIVE_RE.search(objective):  # the objective printed before the first room
            out.add(Triple("task", "is", norm_term(objective)))
            lines = lines[header:]
        room, last, in_room, intro = "room", "it", False, False
        for line in lines:
            if not line or _IMPLICIT_RE.match(line):
                continue
            m = _HEADER_RE.match(line)
            if m:
                room, in_room, intro = norm_term(m["x"]), True, True
                out.add(Triple("agent", "at", room))
                continue
            if intro:  # the room's intro line is flavour
                intro = False
                continue
            for sent in _sentences(line):
                last = self._sentence(sent.rstrip(".!"), room, last, in_room, out)
        return out

    def _sentence(self, sent: str, room: str, last: str, in_room: bool, out: set[Triple]) -> str:
        if not in_room:
            done = self._reply(sent, out)
            if done is not None:
                return done or last
        found = self._state_sentence(sent, room, last, in_room, out)
        if found is not None:
            return found
        if not in_room:
            out.add(fallback_triple(sent))
        m = _SUBJECT_RE.match(sent)  # "The chest looks strong": the subject of what follows
        return norm_term(m["x"] or m["y"]) if m else last

    def _reply(self, sent: str, out: set[Triple]) -> str | None:
        """Action replies and refusals; returns the object named ("" if none), None if unrecognised."""
        if _NOISE.match(sent):
            return ""
        for pat, label in REFUSALS:
            m = pat.match(sent)
            if m:
                out.add(Triple("action", "result", label.format(**m.groupdict())))
                return ""
        for pat, state, label in _NEEDS:
            m = pat.match(sent)
            if m:
                out.update({Triple(norm_term(m["x"]), "is", state), Triple("action", "result", label)})
                return norm_term(m["x"])
        for pat, kind in _ACTIONS:
            m = pat.match(sent)
            if m:
                return self._action(kind, m, out)
        return None

    @staticmethod
    def _action(kind: str, m: re.Match[str], out: set[Triple]) -> str:
        g = {k: norm_term(v) for k, v in m.groupdict().items() if v is not None and k != "list"}
        x, y = g.get("x", ""), g.get("y", "")
        items = split_list(m["list"]) if m.groupdict().get("list") else []
        if kind in ("pick", "take"):
            out.add(Triple("agent", "carries", x))
            if y:
                out.add(Triple(x, "taken from", y))
        elif kind == "drop":
            out.add(Triple(x, "on", "floor"))
        elif kind in ("put", "insert"):
            out.add(Triple(x, "on" if kind == "put" else "in", y))
        elif kind == "open":
            out.add(Triple(x, "is", "open"))
            out.update(Triple(item, "in", x) for item in items)
        elif kind == "state":
            out.add(Triple(x, "is", _VERB_STATE[m["v"].lower()]))
        elif kind == "eat":
            out.add(Triple("agent", "ate", x))
        elif kind == "carrying":
            out.update(Triple("agent", "carries", item) for item in items)
        elif kind == "score_up":
            out.add(Triple("score", "increased by", g["n"]))
        elif kind in ("won", "lost"):
            out.add(Triple("game", "is", kind))
        elif kind == "score":
            out.add(Triple("score", "is", f"{g['n']}/{g['m']}"))
        return x

    def _state_sentence(self, sent: str, room: str, last: str, in_room: bool, out: set[Triple]) -> str | None:
        """Objects, contents, exits and states; returns the object named, None if nothing was recognised."""
        door = _DOOR_RE.search(sent)
        if door:
            name = norm_term(door["x"])
            out.update({Triple(room, "has exit", door["d"].lower()), Triple(name, "leads", door["d"].lower()),
                        Triple(name, "is", _STATE[door["s"].lower()])})
            return name
        if _EXIT_RE.search(sent):
            out.update(Triple(room, "has exit", d.lower()) for d in _DIR_RE.findall(sent))
            return last
        for pat, rel in ((_FLOOR_RE, "floor"), (_ON_RE, "on"), (_SEE_ON_RE, "on"), (_IN_RE, "in"),
                         (_CONTAINS_RE, "in"), (_IN_IT_RE, "in"), (_IN_NAMED_RE, "in")):
            m = pat.match(sent)
            if m is None:
                continue
            gd = m.groupdict()
            holder = "floor" if rel == "floor" else norm_term(gd.get("x") or "it")
            holder = {"it": last, "room": room}.get(holder, holder)
            for item in split_list(_FLAVOUR_TAIL.sub("", gd.get("list") or gd.get("l2") or "")):
                name, state = _name(item)
                out.add(Triple(name, "on" if rel == "floor" else rel, holder))
                if state:
                    out.add(Triple(name, "is", state))
            return holder
        m = _STATE_RE.match(sent)
        if m:
            out.add(Triple(norm_term(m["x"]), "is", m["s"].lower()))
            return norm_term(m["x"])
        m = _EMPTY_NAMED_RE.match(sent)
        if m or _EMPTY_IT_RE.search(sent):
            holder = norm_term((m["x"] or m["y"]) if m else last)
            out.add(Triple(holder, "contains", "nothing"))
            return holder
        for pat, state in _OPEN_HINTS:
            h = pat.search(sent)
            if h:
                out.add(Triple(last, "is", state or h.group(1).lower()))
                return last
        m = (_STANDING_RE.match(sent) or _MENTION_RE.match(sent)) if in_room else None
        if m:
            name, state = _name(m["x"])
            if m.groupdict().get("s"):
                state = _STATE[m["s"].lower()]
            out.add(Triple(name, "in", room))
            if state:
                out.add(Triple(name, "is", state))
            return name
        return None
