"""The ALFWorld agent prompts (the paper's "Prompt Template for ReAct/ReflAct Agent (ALFWorld)").

Word for word: the intro, the action list, the style's turn instruction and response format
(:mod:`worldevolver.signatures.agents`) and the one-line reply rule. The ReflAct figure says
its action list "match[es] the ReAct prompt above", so both styles repeat that block. The
prompts keep the paper's ``put {obj} in/on {recep}`` wording; the environment rewrites it to
the engine's ``move X to Y`` (:func:`~worldevolver.evals.envs.alfworld.commands.to_engine_command`).
"""

from __future__ import annotations

from worldevolver.evals.envs.prompts import AgentPrompts

INTRO = (
    "Your task is to interact with a virtual household simulator to accomplish a specific task. With each "
    "interaction, you will receive an observation. Your role is to decide on an action based on the observation. "
    "Please ensure that any objects ({obj}) and receptacles ({recep}) you mention in your response are present in "
    "the observation provided."
)
ACTIONS = (
    "Available actions:\n"
    "take {obj} from {recep}\nput {obj} in/on {recep}\nopen {recep}\nclose {recep}\ntoggle {obj}/{recep}\n"
    "clean {obj} using {recep}\ncool {obj} using {recep}\nheat {obj} using {recep}\ninventory\n"
    "examine {recep}/{obj}\ngo to {recep}"
)
ONE_LINE = (
    'Return exactly one line. Do not begin with a newline, blank line, space, markdown, or any text before "{label}:" '
    'or "Action:".'
)

AGENT_PROMPTS = AgentPrompts(
    head=(INTRO, ACTIONS),
    tail={"react": (ONE_LINE.format(label="Thought"),), "reflact": (ONE_LINE.format(label="Reflection"),)},
)
