"""Typed ``dspy.Signature`` s whose docstrings carry the paper's instructions."""
