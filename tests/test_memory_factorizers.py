"""Observation factorizers: template parsers on real simulator text, mismatch, LLM adapter."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from worldevolver.memory.factorizers import CallableFactorizer, Factorizer, TemplateParser, Triple, triple_jaccard
from worldevolver.memory.parsers.alfworld import BANNER, ALFWorldParser
from worldevolver.memory.parsers.scienceworld import ScienceWorldParser

FIXTURES = Path(__file__).parent / "fixtures" / "memory"


def T(s: str, r: str, o: str) -> Triple:
    return Triple(s, r, o)


def steps(name: str) -> list[dict]:
    data = json.loads((FIXTURES / name).read_text())
    return [st for ep in data["episodes"] for st in ep["steps"]]


@pytest.fixture
def alf() -> ALFWorldParser:
    return ALFWorldParser()


@pytest.fixture
def sw() -> ScienceWorldParser:
    return ScienceWorldParser()


def test_protocol():
    assert isinstance(ALFWorldParser(), Factorizer) and isinstance(CallableFactorizer(lambda t: []), Factorizer)
    assert isinstance(ALFWorldParser(), TemplateParser) and isinstance(ScienceWorldParser(), TemplateParser)
    assert isinstance(ScienceWorldParser(), Factorizer)


@pytest.mark.parametrize(("text", "expected"), [
    ("You arrive at countertop 1. On the countertop 1, you see a apple 1, a knife 2, and a mug 3.",
     {T("agent", "at", "countertop 1"), T("apple 1", "on", "countertop 1"), T("knife 2", "on", "countertop 1"),
      T("mug 3", "on", "countertop 1")}),
    ("You open the fridge 1. The fridge 1 is open. In it, you see a egg 1.",
     {T("fridge 1", "is", "open"), T("egg 1", "in", "fridge 1")}),
    ("The fridge 1 is open. In it, you see a apple 1, and a egg 2.",
     {T("fridge 1", "is", "open"), T("apple 1", "in", "fridge 1"), T("egg 2", "in", "fridge 1")}),
    ("You pick up the mug 1 from the countertop 2.",
     {T("agent", "holds", "mug 1"), T("mug 1", "taken from", "countertop 2")}),
    ("You put the mug 1 in/on the coffeemachine 1.", {T("mug 1", "placed in/on", "coffeemachine 1")}),
    ("You move the mug 1 to the coffeemachine 1.", {T("mug 1", "placed in/on", "coffeemachine 1")}),
    ("Nothing happens.", {T("action", "result", "nothing happens")}),
    ("You heat the apple 2 using the microwave 1.",
     {T("apple 2", "is", "hot"), T("apple 2", "heated using", "microwave 1")}),
    ("You cool the bread 1 using the fridge 1.",
     {T("bread 1", "is", "cool"), T("bread 1", "cooled using", "fridge 1")}),
    ("You clean the bowl 1 using the sinkbasin 1.",
     {T("bowl 1", "is", "clean"), T("bowl 1", "cleaned using", "sinkbasin 1")}),
    ("You are carrying: a alarmclock 1.", {T("agent", "holds", "alarmclock 1")}),
    ("You are not carrying anything.", {T("agent", "holds", "nothing")}),
    ("You close the drawer 3.", {T("drawer 3", "is", "closed")}),
    ("You turn on the desklamp 1.", {T("desklamp 1", "is", "on")}),
    ("You are facing the desk 2. Next to it, you see nothing.",
     {T("agent", "at", "desk 2"), T("desk 2", "contains", "nothing")}),
    ("You arrive at safe 1. The safe 1 is closed.", {T("agent", "at", "safe 1"), T("safe 1", "is", "closed")}),
    ("-= Welcome to TextWorld, ALFRED! =-\n\nYou are in the middle of a room. Looking quickly around you, "
     "you see a cabinet 1, a fridge 1, and a toaster 1.\n\nYour task is to: put a cool bread in countertop.",
     {T("agent", "at", "middle of room"), T("cabinet 1", "in", "room"), T("fridge 1", "in", "room"),
      T("toaster 1", "in", "room"), T("task", "is", "put a cool bread in countertop")}),
])
def test_alfworld_templates(alf, text, expected):
    assert alf.factorize(text) == frozenset(expected)


def test_alfworld_real_fixture_covers_every_step(alf):
    data = steps("alfworld_transitions.json")
    assert len(data) >= 60
    for st in data:
        for text in (st["observation"], st["next_observation"]):
            triples = alf.factorize(text)
            assert triples, text
            if not text.startswith("Available commands"):
                assert not [t for t in triples if t.relation == "says"], text
    opened = next(st for st in data if st["action"] == "open fridge 1")
    assert {T("fridge 1", "is", "open"), T("bread 1", "in", "fridge 1"), T("tomato 2", "in", "fridge 1")} <= (
        alf.factorize(opened["next_observation"]))


@pytest.mark.parametrize("banner", [BANNER, BANNER.lower(), BANNER.upper(), f"  {BANNER}  "])
def test_alfworld_banner_yields_nothing(alf, banner):
    assert alf.factorize(banner) == frozenset()
    assert alf.factorize(f"{banner}\n\nNothing happens.") == {T("action", "result", "nothing happens")}
    # only a whole line is the banner; inside a sentence it is ordinary text
    assert alf.factorize(f"{BANNER} Nothing happens.") != {T("action", "result", "nothing happens")}


def test_unknown_sentence_fallback(alf, sw):
    assert alf.factorize("The  spoon sings loudly.") == {T("the spoon sings loudly", "says", "")}
    assert sw.factorize("The wood cup does not contain any liquids to dunk into.") == {
        T("the wood cup does not contain any liquids to dunk into", "says", "")}


KITCHEN = ("This room is called the kitchen. In it, you see: \n\tthe agent\n\ta substance called air\n"
           "\ta counter. On the counter is: a bowl (containing a red apple, a banana), a drawer.\n"
           "\ta fridge. The fridge door is closed. \n\ta oven, which is turned off. The oven door is closed. \n"
           "\ta thermometer, currently reading a temperature of 10 degrees celsius\n"
           "You also see:\n\tA door to the hallway (that is open)")


def test_scienceworld_room(sw):
    assert sw.factorize(KITCHEN) == {
        T("agent", "in", "kitchen"), T("air", "in", "kitchen"), T("counter", "in", "kitchen"),
        T("bowl", "on", "counter"), T("red apple", "in", "bowl"), T("banana", "in", "bowl"),
        T("drawer", "on", "counter"), T("fridge", "in", "kitchen"), T("fridge", "door", "closed"),
        T("oven", "in", "kitchen"), T("oven", "is", "off"), T("oven", "door", "closed"),
        T("thermometer", "in", "kitchen"), T("thermometer", "temperature", "10 degrees celsius"),
        T("door to the hallway", "in", "kitchen"), T("door to the hallway", "is", "open"),
    }


@pytest.mark.parametrize(("text", "expected"), [
    ("You move to the kitchen.", {T("agent", "in", "kitchen")}),
    ("The door is now open.", {T("door", "is", "open")}),
    ("The stove is now activated.", {T("stove", "is", "activated")}),
    ("You focus on the thermometer.", {T("agent", "focuses on", "thermometer")}),
    ("No known action matches that input.", {T("action", "result", "no known action")}),
    ("In your inventory, you see:\n\tan orange\n\ta thermometer, currently reading a temperature of 10 degrees celsius",
     {T("orange", "in", "inventory"), T("thermometer", "in", "inventory"),
      T("thermometer", "temperature", "10 degrees celsius")}),
    ("You move the thermometer to the inventory.", {T("thermometer", "in", "inventory")}),
    ("a stove, which is turned on. On the stove is: nothing.",
     {T("stove", "is", "on"), T("stove", "contains", "nothing")}),
    ("the thermometer measures a temperature of 10 degrees celsius",
     {T("thermometer", "temperature", "10 degrees celsius")}),
    ("a painting", {T("painting", "observed", "")}),
    ("terminal 1 on orange is now connected to terminal 2 on water",
     {T("orange terminal 1", "connected to", "water terminal 2")}),
    ("You decide to wait for 1 iterations.", {T("agent", "waits", "1")}),
])
def test_scienceworld_templates(sw, text, expected):
    assert sw.factorize(text) == frozenset(expected)


def test_scienceworld_real_fixture(sw):
    data = steps("scienceworld_transitions.json")
    texts = {t for st in data for t in (st["observation"], st["next_observation"])}
    assert len(texts) >= 50
    fallback = 0
    for text in texts:
        triples = sw.factorize(text)
        assert triples, text
        fallback += any(t.relation == "says" for t in triples)
    # only one-line refusals ("It's not clear how to use those items together.") fall back
    assert fallback <= 0.1 * len(texts)
    look_fridge = next(st["next_observation"] for st in data if st["action"] == "look at fridge")
    assert sw.factorize(look_fridge) == {T("fridge", "door", "open"), T("wood cup", "in", "fridge"),
                                         T("orange juice", "in", "wood cup")}
    cupboard = next(st["next_observation"] for st in data if st["action"] == "look at cupboard")
    assert {T("metal pot", "in", "cupboard"), T("metal pot", "contains", "nothing")} <= sw.factorize(cupboard)


def test_mismatch_ignores_wording_order(alf):
    # a mismatch is g(prediction) != g(gold), as the world model compares them
    gold = "You arrive at countertop 1. On the countertop 1, you see a apple 1, and a mug 3."
    same = "You arrive at countertop 1.  On the countertop 1, you see a mug 3, and an apple 1."
    other = "You arrive at countertop 1. On the countertop 1, you see a mug 3."
    assert alf.factorize(same) == alf.factorize(gold)
    assert alf.factorize(other) != alf.factorize(gold)


class CountingParser(ALFWorldParser):
    """Records every text that is actually parsed (a cache miss)."""

    def __init__(self, cache_size: int = 4096) -> None:
        super().__init__(cache_size)
        self.parsed: list[str] = []

    def _parse(self, text: str) -> set[Triple]:
        self.parsed.append(text)
        return super()._parse(text)


def test_cache_hits():
    alf = CountingParser()
    first = alf.factorize("Nothing happens.")
    assert alf.factorize("Nothing happens.") is first and alf.parsed == ["Nothing happens."]
    small = CountingParser(cache_size=1)
    small.factorize("Nothing happens.")
    small.factorize("You are carrying: a mug 1.")  # evicts "Nothing happens."
    small.factorize("You are carrying: a mug 1.")
    small.factorize("Nothing happens.")
    assert small.parsed == ["Nothing happens.", "You are carrying: a mug 1.", "Nothing happens."]
    lru = CountingParser(cache_size=2)
    for text in ["a", "b", "a", "c", "a", "b"]:  # "a" was used last when "c" came: "b" is evicted
        lru.factorize(text)
    assert lru.parsed == ["a", "b", "c", "b"]


def test_callable_factorizer_robustness():
    outputs = {
        "list": [["Fridge 1", "is", "open"], ["bad"], ["x", "y", 3]],
        "json": '[["fridge 1", "is", "open"]]',
        "fenced": 'Here you go:\n```json\n[["the fridge 1", "is", "open"]]\n```',
        "dict": {"triples": [["fridge 1", "is", "open"]]},
        "garbage": "I cannot do that",
        "bracketed garbage": "I cannot [do] that",
        "number": 42,
    }

    def fn(text):
        if text == "raise":
            raise TimeoutError
        return outputs[text]

    g = CallableFactorizer(fn)
    want = frozenset({T("fridge 1", "is", "open")})
    for key in ["list", "json", "fenced", "dict"]:
        assert g.factorize(key) == want
    assert g.stats.bad_items == 2 and g.stats.failures == 0
    for key in ["garbage", "bracketed garbage", "number", "raise"]:
        assert g.factorize(key) == frozenset()
    assert g.stats.failures == 4
    g.factorize("list")
    assert g.stats.calls == 8  # cached success is not re-requested
    g.factorize("garbage")
    assert g.stats.calls == 9 and g.stats.failures == 5  # failures are not cached


def test_callable_factorizer_cache_size():
    seen: list[str] = []

    def fn(text):
        seen.append(text)
        return [[text, "is", "seen"]]

    g = CallableFactorizer(fn, cache_size=1)
    assert g.factorize("a") == {T("a", "is", "seen")}
    g.factorize("a")
    g.factorize("b")
    g.factorize("a")
    assert seen == ["a", "b", "a"] and g.stats.calls == 3


def test_triple_jaccard(alf):
    safe = alf.factorize("You arrive at safe 1. The safe 1 is closed.")
    assert triple_jaccard(safe, safe) == 1.0 and triple_jaccard(frozenset(), frozenset()) == 1.0
    half = CallableFactorizer(lambda t: [["agent", "at", "safe 1"]] if "safe" in t else [])
    # {} vs {nothing happens} -> 0; 1 shared of 2 -> 0.5
    assert triple_jaccard(half.factorize("Nothing happens."), alf.factorize("Nothing happens.")) == 0.0
    assert triple_jaccard(half.factorize("safe"), safe) == pytest.approx(0.5)


def test_scienceworld_nested_tab_lists(sw):
    text = ("a cupboard. The cupboard door is open. In the cupboard is: \n"
            "\ta box. In the box is: \n\t\ta key\n\ta drawer")
    assert sw.factorize(text) == {T("cupboard", "door", "open"), T("box", "in", "cupboard"),
                                  T("key", "in", "box"), T("drawer", "in", "cupboard")}
