"""ALFWorld task progress: the fraction of the PDDL goal's state conditions that hold.

The goal of an ALFWorld game (``(:goal ...)`` in ``game.tw-pddl``) is a conjunction of
existentially quantified conjunctions. Its literals split into *static* ones (types and
capabilities: ``objectType``, ``receptacleType``, ``heatable``, ``receptacleAtLocation``,
``(not (= ?a ?b))`` ...) that select which objects could fulfil the goal, and *state*
ones (``inReceptacle``, ``holds``, ``isHot``, ``isToggled``, ``atLocation`` ...) that
actions change. Progress is the best, over the bindings that satisfy every static
literal, of the fraction of state literals that hold in the current facts: e.g. 0.5 for
a heat task once the right object is hot but not yet placed. Goals with ``or`` /
``forall`` or anything else unexpected are not scored (:func:`goal_progress` returns None
and the environment falls back to 1.0 on a win, 0.0 otherwise).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

STATIC_PREDICATES = frozenset(
    {
        "objecttype", "receptacletype", "toggleable", "heatable", "coolable", "cleanable",
        "sliceable", "pickupable", "openable", "moveable", "receptacleatlocation", "cancontain",
        "isreceptacleobject",
    }
)  # fmt: skip
_TOKEN_RE = re.compile(r"\(|\)|[^\s()]+")

SExpr = str | list["SExpr"]


def parse_sexpr(text: str) -> SExpr:
    """Parse one s-expression (lists of lowercase tokens)."""
    tokens = _TOKEN_RE.findall(text.lower())
    stack: list[list[SExpr]] = [[]]
    for tok in tokens:
        if tok == "(":
            stack.append([])
        elif tok == ")":
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(tok)
    return stack[0][0]


def goal_sexpr(pddl_problem: str) -> SExpr | None:
    """The ``(:goal ...)`` body of a PDDL problem, or None."""
    start = pddl_problem.lower().find("(:goal")
    if start < 0:
        return None
    depth = 0
    for i in range(start, len(pddl_problem)):
        depth += {"(": 1, ")": -1}.get(pddl_problem[i], 0)
        if depth == 0:
            node = parse_sexpr(pddl_problem[start : i + 1])
            return node[1] if isinstance(node, list) and len(node) == 2 else None
    return None


@dataclass(frozen=True)
class Literal:
    """``pred(args)`` (args are ``?var`` names or constants); ``negated`` for ``not``."""

    pred: str
    args: tuple[str, ...]
    negated: bool = False

    @property
    def static(self) -> bool:
        return self.pred == "=" or self.pred in STATIC_PREDICATES


@dataclass(frozen=True)
class FlatGoal:
    """The goal with every quantified variable renamed apart: variables and literals."""

    variables: tuple[tuple[str, str], ...]  # (name, type)
    literals: tuple[Literal, ...]


class _Unsupported(ValueError):
    pass


def flatten_goal(node: SExpr) -> FlatGoal:
    """Flatten ``and``/``exists``/``not``/atoms into one existential conjunction.

    Raises:
        ValueError: the goal uses ``or``, ``forall``, ``imply`` or a negated non-equality.
    """
    variables: list[tuple[str, str]] = []
    literals: list[Literal] = []

    def walk(n: SExpr, scope: dict[str, str]) -> None:
        if not isinstance(n, list) or not n:
            raise _Unsupported(f"unexpected goal node {n!r}")
        head = n[0]
        if head == "and":
            for child in n[1:]:
                walk(child, scope)
        elif head == "exists":
            params, body = n[1], n[2]
            inner = dict(scope)
            names = [t for t in params if isinstance(t, str)]
            i = 0
            while i < len(names):
                group = []
                while i < len(names) and names[i] != "-":
                    group.append(names[i])
                    i += 1
                vtype = names[i + 1] if i + 1 < len(names) else "object"
                i += 2
                for var in group:
                    fresh = f"{var}#{len(variables)}"
                    variables.append((fresh, vtype))
                    inner[var] = fresh
            walk(body, inner)
        elif head == "not":
            child = n[1]
            if not isinstance(child, list) or child[0] != "=":
                raise _Unsupported("only (not (= a b)) negations are scored")
            literals.append(Literal("=", tuple(scope.get(a, a) for a in child[1:]), negated=True))
        elif head in ("or", "forall", "imply", "when"):
            raise _Unsupported(f"{head} goals are not scored")
        else:
            args = tuple(scope.get(a, a) if isinstance(a, str) else "?" for a in n[1:])
            literals.append(Literal(str(head), args))

    walk(node, {})
    return FlatGoal(tuple(variables), tuple(literals))


def fact_index(facts: Iterable[object]) -> tuple[set[tuple[str, tuple[str, ...]]], dict[str, set[str]]]:
    """(set of ``(pred, args)``, names by type) from TextWorld ``Proposition`` facts."""
    table: set[tuple[str, tuple[str, ...]]] = set()
    by_type: dict[str, set[str]] = {}
    for fact in facts:
        args = tuple(a.name.strip().lower() for a in fact.arguments)  # type: ignore[attr-defined]
        table.add((fact.name.lower(), args))  # type: ignore[attr-defined]
        for arg, name in zip(fact.arguments, args, strict=True):  # type: ignore[attr-defined]
            by_type.setdefault(arg.type, set()).add(name)
    return table, by_type


def goal_progress(goal: FlatGoal, facts: Iterable[object]) -> float | None:
    """Best fraction of state literals satisfied over statically valid bindings (None: no binding)."""
    table, by_type = fact_index(facts)
    dynamic = [lit for lit in goal.literals if not lit.static]
    if not dynamic:
        return None
    order = [v for v, _ in goal.variables]
    types = dict(goal.variables)
    # Check each static literal as soon as its last variable is bound.
    checks: dict[int, list[Literal]] = {}
    for lit in goal.literals:
        if lit.static:
            depth = max((order.index(a) for a in lit.args if a in types), default=-1)
            checks.setdefault(depth, []).append(lit)
    best = -1.0

    def holds(lit: Literal, binding: dict[str, str]) -> bool:
        args = tuple(binding.get(a, a) for a in lit.args)
        if lit.pred == "=":
            return (len(set(args)) == 1) != lit.negated
        return ((lit.pred, args) in table) != lit.negated

    if not all(holds(lit, {}) for lit in checks.get(-1, [])):
        return None

    def search(depth: int, binding: dict[str, str]) -> None:
        nonlocal best
        if best >= 1.0:
            return
        if depth == len(order):
            best = max(best, sum(holds(lit, binding) for lit in dynamic) / len(dynamic))
            return
        var = order[depth]
        for name in sorted(by_type.get(types[var], ())):
            binding[var] = name
            if all(holds(lit, binding) for lit in checks.get(depth, [])):
                search(depth + 1, binding)
        binding.pop(var, None)

    search(0, {})
    return best if best >= 0 else None


def load_goal(pddl_problem: str) -> FlatGoal | None:
    """The flattened goal of a problem, or None where it cannot be scored."""
    node = goal_sexpr(pddl_problem)
    if node is None:
        return None
    try:
        return flatten_goal(node)
    except (_Unsupported, IndexError, TypeError):
        return None
