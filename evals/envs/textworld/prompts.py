"""The ReAct and ReflAct system prompts for TextWorld, in the shape of the ALFWorld/ScienceWorld ones.

The intro, the game's own command list (what its ``help`` command prints), then the style's
turn instruction and response format (``REACT_TURN``/``REACT_FORMAT``,
``REFLACT_TURN``/``REFLACT_FORMAT`` of :mod:`worldevolver.signatures.agents`), composed on
first access by :class:`~worldevolver.evals.envs.prompts.AgentPrompts`.
"""

from __future__ import annotations

from worldevolver.evals.envs.prompts import AgentPrompts

TEXTWORLD_INTRO = (
    "You are playing a text-based adventure game (TextWorld) to accomplish a specific task. With each interaction, "
    "you will receive an observation. Your role is to decide on an action based on the observation. Please ensure "
    "that any objects ({obj}), containers and supporters ({recep}), doors ({door}) and keys ({key}) you mention in "
    "your response are present in the observation provided."
)
TEXTWORLD_COMMANDS = (
    "Available commands:\n"
    "look: describe the current room\n"
    "inventory: print the objects you carry\n"
    "go {dir}: move north, east, south or west\n"
    "examine {obj}/{recep}/{door}: examine something more closely\n"
    "eat {obj}: eat edible food\n"
    "open {recep}/{door}, close {recep}/{door}: open or close a door or a container\n"
    "take {obj}: take an object that is on the floor\n"
    "take {obj} from {recep}: take an object from a container or a supporter\n"
    "drop {obj}: drop an object on the floor\n"
    "put {obj} on {recep}: place an object on a supporter\n"
    "insert {obj} into {recep}: place an object into a container\n"
    "unlock {recep}/{door} with {key}, lock {recep}/{door} with {key}: unlock or lock a door or a container"
)
AGENT_PROMPTS = AgentPrompts(head=(TEXTWORLD_INTRO, TEXTWORLD_COMMANDS))
