"""worldevolver: self-evolving world models for LLM agents, on DSPy.

Subpackages:
    worldevolver.lm          model strings to ``dspy.LM``, the embedded local model, confidence, replay
    worldevolver.signatures  typed ``dspy.Signature`` s (world model, factorizer, critic, agents)
    worldevolver.memory      episodic and semantic memory, factorizers, embeddings
    worldevolver.programs    world-model programs and agents as ``dspy.Module`` s
    worldevolver.evals       environments, datasets, metrics, runners
"""

import os

# litellm otherwise fetches its model price map over the network at import time.
os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

__version__ = "0.1.0"
