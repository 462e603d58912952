"""Next-observation prediction signatures, one per world-model template of the paper.

Each class docstring is the paper's instruction, word for word (Appendix, prompt
figures "Zero-Shot", "RAWM-φ", "ITP-I", "Episodic Memory", "Semantic Memory" and
"WorldEvolver"); ``{env_name}`` is filled from the ``env_name`` input. The input
fields' ``prefix`` values are the user-message labels of the figures. The two
grounding fields (``rules``: the ``## Frame Axioms and Persistence Rules`` block,
``retrieved``: the ``## Retrieved similar past transitions`` block) are rendered
*above* the instruction by :class:`~worldevolver.signatures.adapters.PaperTemplateAdapter`;
:class:`~worldevolver.signatures.adapters.CompletionAdapter` lays the same
signature out stable-first for base models (a named, measured alternative).

The output is "a single paragraph starting with ``Prediction:``"; the adapters
strip that label before the text is scored. The "Output format" line is shown on every
prediction template but ITP-I's, whose figure has none (``output_format_line = False``;
``itp-i-format`` keeps the line, as this project's earlier ITP-I prompt did).
"""

from __future__ import annotations

from typing import ClassVar

import dspy

OUTPUT_FORMAT = (
    'Output format: a single paragraph starting with "Prediction:" describing the next observation '
    "in the style of the environment's own text output."
)

_BASE = (
    "You are a world model for the {env_name} environment. Given the agent's current observation, its "
    "proposed action, and the task goal, predict what the agent will observe next."
)
_EPISODIC_HINT = (
    'If a "## Retrieved similar past transitions" section is provided, use those transitions as analogies for '
    "what can change after this action. Let the retrieved transitions guide what changes, but keep the "
    "prediction consistent with the current observation and task goal."
)
_SEMANTIC_HINT = (
    'If a "## Frame Axioms and Persistence Rules" section appears above, treat each rule as a constraint: do '
    "not predict any change to a property the rules say does not change for the action being taken. Use the "
    "rules to filter out spurious changes."
)
_WE_SEMANTIC_HINT = (
    'If a "## Frame Axioms and Persistence Rules" section appears above, treat each rule as a constraint: do '
    "not predict any change to a property the rules say does not change for the action being taken."
)
_WE_EPISODIC_HINT = (
    'If a "## Retrieved similar past transitions" section is provided, use those transitions as analogies for '
    "what can change after this action. Let the retrieved transitions guide what changes, and use the frame "
    "axioms / persistence rules to filter out spurious changes."
)


def _env_name():
    return dspy.InputField(desc="name of the environment, e.g. ALFWorld or ScienceWorld")


def _goal(prefix: str = "Task goal:"):
    return dspy.InputField(title=prefix, desc="the task goal")


def _observation(prefix: str = "Current observation:"):
    return dspy.InputField(title=prefix, desc="the agent's current observation o_t")


def _action(prefix: str = "Proposed action:"):
    return dspy.InputField(title=prefix, desc="the proposed action a_t")


def _history():
    return dspy.InputField(title="Recent history:", desc="the last h (observation, action) turns; empty when h = 0")


def _rules():
    return dspy.InputField(desc="the '## Frame Axioms and Persistence Rules' block, or empty")


def _retrieved():
    return dspy.InputField(desc="the '## Retrieved similar past transitions' block, or empty")


def _prediction():
    return dspy.OutputField(
        title="Prediction:", desc="the predicted next observation, in the style of the environment's own text"
    )


class ZeroShotWorldModel(dspy.Signature):
    __doc__ = _BASE

    env_name: str = _env_name()
    task_goal: str = _goal()
    history: str = _history()
    observation: str = _observation()
    action: str = _action()
    next_observation: str = _prediction()


class EpisodicWorldModel(ZeroShotWorldModel):
    __doc__ = _BASE + "\n\n" + _EPISODIC_HINT

    retrieved: str = _retrieved()


class SemanticWorldModel(ZeroShotWorldModel):
    __doc__ = _BASE + "\n\n" + _SEMANTIC_HINT

    rules: str = _rules()


class WorldEvolverWorldModel(ZeroShotWorldModel):
    __doc__ = _BASE + "\n\n" + _WE_SEMANTIC_HINT + "\n\n" + _WE_EPISODIC_HINT

    rules: str = _rules()
    retrieved: str = _retrieved()


class RawmWorldModel(dspy.Signature):
    """You are a world model. Given the agent's current state and proposed action, predict what the agent will observe next."""  # noqa: E501

    retrieved: str = _retrieved()
    history: str = _history()
    observation: str = _observation("Current state:")
    action: str = _action()
    next_observation: str = _prediction()


class ItpWorldModel(dspy.Signature):
    """You are a world model for the {env_name} environment. Given an action/observation history, imagine the next few steps, describing likely observations and key objects."""  # noqa: E501

    output_format_line: ClassVar[bool] = False  # the paper's ITP-I figure has no "Output format" line

    env_name: str = _env_name()
    task_goal: str = _goal("Goal:")
    history: str = _history()
    observation: str = _observation("Current state:")
    action: str = _action("Action:")
    next_observation: str = _prediction()


class ItpWorldModelFormatted(ItpWorldModel):
    """You are a world model for the {env_name} environment. Given an action/observation history, imagine the next few steps, describing likely observations and key objects."""  # noqa: E501

    output_format_line: ClassVar[bool] = True  # this project's earlier ITP-I prompt (method itp-i-format)


class ItpForesight(dspy.Signature):
    """You are a world model for the {env_name} environment. Given an action/observation history, imagine the next few steps, describing likely observations and key objects.

    Choose how many steps k to imagine (0 to 5) and return the corresponding k-step imagined future enclosed by <Foresight>...</Foresight>."""  # noqa: E501

    env_name: str = _env_name()
    task_goal: str = _goal("Goal:")
    history: str = _history()
    observation: str = _observation("Current state:")
    action: str = _action("Action:")
    horizon: int = dspy.OutputField(desc="k, the number of imagined steps, an integer from 0 to 5")
    foresight: str = dspy.OutputField(desc="the k-step imagined future, enclosed by <Foresight>...</Foresight>")


WORLD_MODEL_SIGNATURES: dict[str, type[dspy.Signature]] = {
    "zero-shot": ZeroShotWorldModel,
    "episodic": EpisodicWorldModel,
    "semantic": SemanticWorldModel,
    "worldevolver": WorldEvolverWorldModel,
    "rawm-phi": RawmWorldModel,
    "itp-i": ItpWorldModel,
}
