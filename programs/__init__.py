"""World-model programs and agents (``dspy.Module`` s).

``methods.METHODS`` is the table of world-model methods and ``agents.AGENTS`` the table of agents;
``methods.build_world_model`` builds a method under a preset.
"""

from worldevolver.programs.base import Foresight, Grounding, Query, UpdateReport, WorldModelConfig, WorldModelProgram

__all__ = ["Foresight", "Grounding", "Query", "UpdateReport", "WorldModelConfig", "WorldModelProgram"]
