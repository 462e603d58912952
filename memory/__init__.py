"""Episodic memory M_E, semantic memory M_S, observation factorizers g, embeddings."""
