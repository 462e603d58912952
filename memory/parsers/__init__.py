"""Deterministic template parsers: one :class:`~worldevolver.memory.factorizers.TemplateParser` per environment.

Each module parses the observation templates of one simulator into triples with no LLM
call (``alfworld.ALFWorldParser``, ``scienceworld.ScienceWorldParser``,
``textworld.TextWorldParser``). Which parser an environment uses is part of that
environment's spec, not of this package.
"""
