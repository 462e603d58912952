"""Goal-condition progress on hand-made PDDL goals and facts (no engine)."""

from __future__ import annotations

from dataclasses import dataclass

from worldevolver.evals.envs.alfworld.progress import flatten_goal, goal_progress, goal_sexpr, load_goal

PICK_TWO = """(define (problem p) (:goal
    (and (exists (?r - receptacle) (exists (?o1 - object)
        (and (objectType ?o1 AlarmClockType) (receptacleType ?r DresserType) (inReceptacle ?o1 ?r)
             (exists (?o2 - object) (and (not (= ?o1 ?o2)) (objectType ?o2 AlarmClockType)
                                         (receptacleType ?r DresserType) (inReceptacle ?o2 ?r)))))))))"""


@dataclass(frozen=True)
class V:
    name: str
    type: str


@dataclass(frozen=True)
class F:
    name: str
    arguments: tuple[V, ...]


def _facts(*placed: str) -> list[F]:
    clocks = [V(f"alarmclock {i} ", "object") for i in (1, 2)]
    dresser, desk = V("dresser 1", "receptacle"), V("desk 1", "receptacle")
    facts = [F("objecttype", (c, V("alarmclocktype ", "otype"))) for c in clocks]
    facts += [
        F("receptacletype", (dresser, V("dressertype ", "rtype"))),
        F("receptacletype", (desk, V("desktype", "rtype"))),
    ]
    for c in clocks:
        where = dresser if c.name.strip() in placed else desk
        facts.append(F("inreceptacle", (c, where)))
    return facts


def test_pick_two_progress_counts_distinct_objects():
    goal = load_goal(PICK_TWO)
    assert goal is not None and len(goal.variables) == 3
    assert goal_progress(goal, _facts()) == 0.0
    assert goal_progress(goal, _facts("alarmclock 1")) == 0.5
    assert goal_progress(goal, _facts("alarmclock 1", "alarmclock 2")) == 1.0


def test_no_candidate_object_gives_none():
    goal = load_goal(PICK_TWO)
    assert goal_progress(goal, [f for f in _facts() if f.name != "objecttype"]) is None


def test_unsupported_goals_are_not_scored():
    assert load_goal("(define (problem p) (:goal (or (isHot a) (isCool a))))") is None
    assert load_goal("no goal here") is None
    node = goal_sexpr("(:goal (and (holds agent1 apple1)))")
    assert flatten_goal(node).literals[0].pred == "holds"
