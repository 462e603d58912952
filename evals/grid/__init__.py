"""Grids of independent chains (the paper's tables), run in-process or on Ray.

A *chain* is one sequential, resumable run in its own folder: one prediction run (method × config ×
order seed) or one planning run (a cell whose memories persist across tasks, or one task of a cell
whose world model keeps no memory or is reset per task). Chains are independent, so a grid runs them
in any order on any number of workers; its tables are pure functions of the chains' records.
"""
