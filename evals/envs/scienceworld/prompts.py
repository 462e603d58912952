"""The ScienceWorld agent prompts (the paper's "Prompt Template for ReAct/ReflAct Agent (ScienceWorld)").

Word for word: the intro, the command list, then the style's turn instruction and response
format (:mod:`worldevolver.signatures.agents`). The ReflAct figure says its command list
"match[es] the ReAct prompt above", so both styles repeat that block.
"""

from __future__ import annotations

from worldevolver.evals.envs.prompts import AgentPrompts

INTRO = "You are an agent in a virtual science school environment, tasked to interact with various elements."
COMMANDS = (
    "Available commands:\n"
    "Manipulation: open/close {OBJ}, pick up {OBJ}, put down {OBJ}, move {OBJ} to {OBJ}, pour {OBJ} into {OBJ}, "
    "dunk {OBJ} into {OBJ}, mix {OBJ}.\n"
    "Inspection: look around, look at {OBJ}, look in {OBJ}, read {OBJ}.\n"
    "Device Operations: activate {OBJ}, deactivate {OBJ}, use {OBJ} [on {OBJ}].\n"
    "Movement: go to {LOC}.\n"
    "Miscellaneous: eat {OBJ}, flush {OBJ}, focus on {OBJ}, wait [DURATION].\n"
    "Information: task, inventory.\n"
    "where {OBJ} is an object, {LOC} a location, and [DURATION] a specified time."
)

AGENT_PROMPTS = AgentPrompts(head=(INTRO, COMMANDS))
