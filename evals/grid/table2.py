"""``table2``: the prediction grid (environments × methods × k settings × deployment orders) and its tables.

Chains: one :class:`~worldevolver.evals.predict.run.PredictRun` per (environment, method, k_ME, k_MS,
order seed), in ``DIR/chains/<env>-<method>-kme<k>-kms<k>-order<seed>``. Every method runs at the
base k (``--k-episodic``/``--k-semantic``); with ``--k-episodic-grid``/``--k-semantic-grid`` the
methods that use M_E (resp. M_S) also run every k of the grid with the other k at its base (the
paper's one-factor sweeps; ``--k-sweep cross``: every pair), and the k-sweep tables appear.

A row (:func:`table2_rows`) is one identity but the order: chains that differ in anything else are
never pooled. Tables (:func:`~worldevolver.evals.grid.table2_tables.table2_tables`) are pure
functions of the rows. Every summary is recomputed from the chain's records (cosine with the
chain's own embedder).
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any, Literal

from pydantic import BaseModel, Field

from worldevolver.evals.assembly.build import make_embedder
from worldevolver.evals.grid.chains import ChainSpec, pin_endpoint
from worldevolver.evals.grid.merge import CHAINS_DIR, ChainData, row_key
from worldevolver.evals.scoring.metrics import c_index, ece_f1, safe_mean
from worldevolver.evals.scoring.summary import PredictSummary, summarize
from worldevolver.programs.methods import method_of


class Table2Grid(BaseModel):
    """The prediction grid a ``table2`` call asks for."""

    envs: list[str]
    data: list[str]
    methods: list[str]
    orders: list[int]
    k_episodic_grid: list[int] = Field(default_factory=list)
    k_semantic_grid: list[int] = Field(default_factory=list)
    k_sweep: Literal["one-factor", "cross"] = Field(
        "one-factor", description="one-factor: k_ME over its grid at the base k_MS and k_MS over its grid at the "
                                  "base k_ME (the paper's two sweeps); cross: every (k_ME, k_MS) pair")
    api_bases: list[str] = Field(default_factory=list, description="endpoints; each chain pinned to one")
    base: dict[str, Any] = Field(default_factory=dict, description="PredictConfig fields every chain shares")
    out: str


def k_settings(method: str, base_kme: int, base_kms: int, kme_grid: list[int], kms_grid: list[int],
               sweep: str = "one-factor") -> list[tuple[int, int]]:
    """(k_ME, k_MS) pairs a method runs: the base pair, then the grid over the memories the method uses —
    each k over its grid with the other at its base (``one-factor``), or every pair (``cross``)."""
    memories = method_of(method).memories
    kmes = kme_grid if kme_grid and "episodic" in memories else [base_kme]
    kmss = kms_grid if kms_grid and "semantic" in memories else [base_kms]
    if sweep == "cross":
        pairs = [(a, b) for a in kmes for b in kmss]
    else:
        pairs = [(a, base_kms) for a in kmes] + [(base_kme, b) for b in kmss]
    return list(dict.fromkeys([(base_kme, base_kms), *pairs]))


def table2_chains(grid: Table2Grid) -> list[ChainSpec]:
    """Every chain of the grid, in a fixed order (environment, method, k, order)."""
    if len(grid.envs) != len(grid.data):
        raise ValueError(f"--env names {len(grid.envs)} environment(s) but --data {len(grid.data)} set(s): "
                         "give one transition set per environment")
    for method in grid.methods:
        method_of(method)  # an unknown method: one line listing the known ones
    base_kme, base_kms = int(grid.base.get("k_episodic", 5)), int(grid.base.get("k_semantic", 1))  # the paper's
    specs = []
    for env, data in zip(grid.envs, grid.data, strict=True):
        for method in grid.methods:
            for kme, kms in k_settings(method, base_kme, base_kms, grid.k_episodic_grid, grid.k_semantic_grid,
                                       grid.k_sweep):
                group = f"{env}-{method}-kme{kme}-kms{kms}"
                for seed in grid.orders:
                    name = f"{group}-order{seed}"
                    config = grid.base | {"env": env, "data": data, "method": method, "k_episodic": kme,
                                          "k_semantic": kms, "order_seed": seed,
                                          "out": f"{grid.out}/{CHAINS_DIR}/{name}"}
                    if grid.api_bases:
                        config["api_base"] = pin_endpoint(name, grid.api_bases)
                    specs.append(ChainSpec(kind="predict", name=name, group=group, config=config))
    return specs


class Table2Row(BaseModel):
    """One cell of the prediction grid: a method at one k setting on one environment, over its orders."""

    model: str
    env: str
    method: str
    k_episodic: int
    k_semantic: int
    orders: list[int | None]
    n: list[int]
    exact_match: list[float]
    token_f1_micro: list[float] = Field(default_factory=list, description="per order: F1 of the pooled token "
                                                                           "counts (the paper's micro average)")
    token_f1_mean: list[float] = Field(description="per order: the mean of per-example F1 (the authors' code)")
    cosine: list[float | None]
    ece_f1_pooled: float | None
    f1_c_index_pooled: float | None
    n_pooled: int
    exact_matches_pooled: int = Field(0, description="exact matches over every order (the EM interval's k)")
    mean_q_pooled: float | None = Field(None, description="mean confidence over the predictions that have one")
    mean_f1_pooled: float | None = Field(None, description="mean per-example F1 over the same predictions")
    n_with_q_pooled: int = 0
    seconds_per_transition: float | None
    llm_calls_per_transition: float | None
    prompt_tokens_per_transition: float | None
    completion_tokens_per_transition: float | None
    failures: int


def _resummarize(chain: ChainData, embedders: dict[tuple[str, str | None], Any]) -> PredictSummary:
    cfg = chain.config
    key = (str(cfg.get("embedder")), cfg.get("embedder_api_base"))
    if key not in embedders:
        embedders[key] = make_embedder(cfg.get("embedder"), api_base=cfg.get("embedder_api_base"))
    run = {"config": cfg, "method": cfg["method"], "model": cfg["model"], "env": cfg["env"], "preset": cfg["preset"]}
    return summarize(chain.transitions, run=run, embedder=embedders[key])


ORDER_AXIS = frozenset({"order_seed"})
"""What a table2 row aggregates over: its chains differ in nothing else."""


def table2_rows(chains: list[ChainData]) -> list[Table2Row]:
    """One row per identity but the order (model, environment, method, k_ME, k_MS and every other option),
    orders in seed order; chains of other kinds skipped."""
    groups: dict[str, list[tuple[ChainData, PredictSummary]]] = defaultdict(list)
    embedders: dict[tuple[str, str | None], Any] = {}
    for chain in chains:
        if chain.kind == "predict":
            groups[row_key(chain, ORDER_AXIS)].append((chain, _resummarize(chain, embedders)))
    rows = []
    for members in groups.values():
        c = members[0][0].config
        model, env, method, kme, kms = c["model"], c["env"], c["method"], int(c["k_episodic"]), int(c["k_semantic"])
        members.sort(key=lambda m: (m[0].config.get("order_seed") is not None, m[0].config.get("order_seed") or 0))
        pooled = [r for chain, _ in members for r in chain.transitions]
        sums = [s for _, s in members]
        conf, f1s = [r.foresight.confidence for r in pooled], [r.token_f1 for r in pooled]
        with_q = [r for r in pooled if r.foresight.confidence is not None]
        rows.append(Table2Row(
            model=model, env=env, method=method, k_episodic=kme, k_semantic=kms,
            orders=[c.config.get("order_seed") for c, _ in members], n=[s.n for s in sums],
            exact_match=[s.exact_match for s in sums], token_f1_micro=[s.token_f1_micro for s in sums],
            token_f1_mean=[s.token_f1_mean for s in sums],
            cosine=[s.cosine_similarity for s in sums], ece_f1_pooled=ece_f1(conf, f1s),
            f1_c_index_pooled=c_index(conf, f1s), n_pooled=len(pooled),
            exact_matches_pooled=sum(r.exact_match for r in pooled),
            mean_q_pooled=safe_mean(r.foresight.confidence for r in with_q),
            mean_f1_pooled=safe_mean(r.token_f1 for r in with_q),
            n_with_q_pooled=len(with_q),
            seconds_per_transition=safe_mean(s.cost.seconds_per_transition for s in sums),
            llm_calls_per_transition=safe_mean(s.cost.llm_calls_per_transition for s in sums),
            prompt_tokens_per_transition=safe_mean(s.cost.prompt_tokens_per_transition for s in sums),
            completion_tokens_per_transition=safe_mean(s.cost.completion_tokens_per_transition for s in sums),
            failures=sum(s.failures.n for s in sums)))
    return rows
