"""World-model programs and agents (``dspy.Module`` s), registered by name."""

from worldevolver.programs.base import (
    Foresight,
    Query,
    UpdateReport,
    WorldModelConfig,
    WorldModelProgram,
    list_world_models,
    register_world_model,
    world_model_class,
)

__all__ = [
    "Foresight",
    "Query",
    "UpdateReport",
    "WorldModelConfig",
    "WorldModelProgram",
    "list_world_models",
    "register_world_model",
    "world_model_class",
]
