"""World-model programs and agents (``dspy.Module`` s), registered by name."""
