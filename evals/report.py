"""``worldevolver report``: paper-style tables and PNG plots for prediction and planning runs.

A run folder holds ``summary.json``; its ``type`` field (``predict`` or ``plan``) decides
which table it joins. Tables are printed as Markdown; plots are written next to the
first run folder (or to ``--plots DIR``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def load_summary(folder: str | Path) -> dict[str, Any]:
    """The ``summary.json`` of a run folder (or a summary file given directly).

    Raises:
        FileNotFoundError: with the path, when there is no summary.
    """
    path = Path(folder)
    path = path if path.is_file() else path / "summary.json"
    if not path.exists():
        raise FileNotFoundError(f"no summary.json in {folder} (has the run finished?)")
    summary = json.loads(path.read_text())
    summary.setdefault("_folder", str(path.parent))
    return summary


def _pct(value: Any) -> str:
    return "–" if value is None else f"{100 * float(value):.2f}"


def _num(value: Any, digits: int = 2) -> str:
    return "–" if value is None else f"{float(value):.{digits}f}"


def _label(summary: dict[str, Any]) -> str:
    cfg = summary.get("config", {})
    parts = [summary.get("method") or summary.get("world_model") or "?"]
    if cfg.get("preset"):
        parts.append(cfg["preset"])
    if cfg.get("layout"):
        parts.append(cfg["layout"])
    return " / ".join(parts)


def prediction_table(summaries: Sequence[dict[str, Any]]) -> str:
    """Table 2 style: EM, token F1 (mean and micro), cosine, and cost per transition, in percent."""
    head = ("| run | env | model | n | EM | F1 mean | F1 micro | cosine | top-1 retr. acc | s/transition "
            "| LLM calls/tr | prompt tok/tr | retrieval ms |")
    rows = [head, "|" + "---|" * 13]
    for s in summaries:
        cost = s.get("cost", {})
        rows.append(
            f"| {_label(s)} | {s.get('env', '')} | {s.get('model', '')} | {s.get('n', 0)} "
            f"| {_pct(s.get('exact_match'))} "
            f"| {_pct(s.get('token_f1_mean'))} | {_pct(s.get('token_f1_micro'))} | {_pct(s.get('cosine_similarity'))} "
            f"| {_pct((s.get('top1_retrieval') or {}).get('accuracy'))} | {_num(cost.get('seconds_per_transition'))} "
            f"| {_num(cost.get('llm_calls_per_transition'))} | {_num(cost.get('prompt_tokens_per_transition'), 0)} "
            f"| {_num(cost.get('retrieval_ms_per_call'), 3)} |")
    return "\n".join(rows)


def calibration_table(summaries: Sequence[dict[str, Any]]) -> str:
    """ECE-F1, F1 C-index, and the F1 of the 10/50/100% most confident predictions."""
    rows = ["| run | n with q | ECE-F1 | F1 C-index | F1@10% | F1@50% | F1@100% |", "|" + "---|" * 7]
    for s in summaries:
        cal = s.get("calibration", {})
        ret = {round(r["fraction"], 2): r for r in cal.get("retention", [])}
        rows.append(f"| {_label(s)} | {cal.get('n_with_confidence', 0)} "
                    f"| {_num(cal.get('ece_f1'), 3)} "
                    f"| {_num(cal.get('f1_c_index'), 3)} "
                    f"| {_pct(ret.get(0.1, {}).get('token_f1_mean'))} "
                    f"| {_pct(ret.get(0.5, {}).get('token_f1_mean'))} "
                    f"| {_pct(ret.get(1.0, {}).get('token_f1_mean'))} |")
    return "\n".join(rows)


def planning_table(summaries: Sequence[dict[str, Any]]) -> str:
    """Table 3 style: success best-of-L, Success@1, progress, grounding and overhead."""
    rows = ["| agent | world model | env | tasks | success (best-of-L) | 95% CI | Success@1 | progress | grounding "
            "| action change | WM invocations/step | WM LLM calls/step | agent LLM calls/step |", "|" + "---|" * 13]
    for s in summaries:
        ci = s.get("success_rate_ci95") or [None, None]
        over = s.get("overhead", {})
        rows.append(
            f"| {s.get('agent', '')} | {s.get('world_model', '')} | {s.get('env', '')} | {s.get('n_tasks', 0)} "
            f"| {_pct(s.get('success_rate'))} | [{_pct(ci[0])}, {_pct(ci[1])}] | {_pct(s.get('success_at_1'))} "
            f"| {_pct(s.get('progress_rate'))} | {_pct(s.get('grounding'))} | {_pct(s.get('action_change_rate'))} "
            f"| {_num(over.get('wm_invocations_per_step'))} | {_num(over.get('wm_llm_calls_per_step'))} "
            f"| {_num(over.get('agent_llm_calls_per_step'))} |")
    return "\n".join(rows)


def plot_prediction(summaries: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """Trajectory EM in deployment order and retention curves, one PNG each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for s in summaries:
        ems = [row["exact_match"] for row in s.get("trajectory_em_in_order", [])]
        if ems:
            running = [sum(ems[: i + 1]) / (i + 1) for i in range(len(ems))]
            ax.plot(range(1, len(ems) + 1), running, label=_label(s))
    ax.set_xlabel("trajectory (deployment order)")
    ax.set_ylabel("running mean EM")
    ax.set_title("Trajectory-level exact match along deployment order")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out_dir / "trajectory_em.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for s in summaries:
        rows = s.get("calibration", {}).get("retention", [])
        if rows and s.get("calibration", {}).get("n_with_confidence"):
            xs = [100 * r["fraction"] for r in rows]
            axes[0].plot(xs, [100 * r["exact_match"] for r in rows], marker="o", label=_label(s))
            axes[1].plot(xs, [100 * r["token_f1_mean"] for r in rows], marker="o", label=_label(s))
    for ax, name in zip(axes, ("Exact Match (%)", "Token F1 (%)"), strict=True):
        ax.set_xlabel("top-x% most confident")
        ax.set_ylabel(name)
    axes[1].legend(fontsize=7)
    fig.suptitle("Selective-foresight retention curves")
    fig.tight_layout()
    paths.append(out_dir / "retention.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def plot_best_of_l(summaries: Sequence[dict[str, Any]], out_dir: Path) -> Path:
    """Cumulative best-of-L success for L = 1..L_max, one line per planning run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for s in summaries:
        curve = s.get("best_of_l_curve") or []
        values = [c["success_rate"] if isinstance(c, dict) else c for c in curve]
        if values:
            ax.plot(range(1, len(values) + 1), [100 * v for v in values], marker="o",
                    label=f"{s.get('agent')} / {s.get('world_model')} / {s.get('env')}")
    ax.set_xlabel("L (trials)")
    ax.set_ylabel("success rate, best-of-L (%)")
    ax.set_title("Cumulative best-of-L success")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "best_of_l.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_sweep(rows: Sequence[dict[str, Any]], out_dir: Path) -> Path | None:
    """ΔEM against k_ME and k_MS from a sweep table (one line per method)."""
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for ax, key in zip(axes, ("k_episodic", "k_semantic"), strict=True):
        by_method: dict[str, dict[int, list[float]]] = {}
        for r in rows:
            by_method.setdefault(r["method"], {}).setdefault(r[key], []).append(r["exact_match"])
        for method, points in sorted(by_method.items()):
            ks = sorted(points)
            if len(ks) > 1:
                ax.plot(ks, [100 * sum(points[k]) / len(points[k]) for k in ks], marker="o", label=method)
        ax.set_xlabel(key)
        ax.set_ylabel("EM (%)")
        ax.legend(fontsize=7)
    fig.suptitle("Memory hyperparameters")
    fig.tight_layout()
    path = out_dir / "k_sweep.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def render_report(folders: Sequence[str], plots_dir: str | None = None) -> tuple[str, list[Path]]:
    """The Markdown report of several runs and the plots written for it."""
    summaries = [load_summary(f) for f in folders]
    predict = [s for s in summaries if s.get("type", "predict") == "predict" and "exact_match" in s]
    plan = [s for s in summaries if s.get("type") == "plan"]
    sweeps = [s for s in summaries if s.get("type") == "sweep"]
    parts: list[str] = []
    paths: list[Path] = []
    def out(group: Sequence[dict[str, Any]]) -> Path:
        return Path(plots_dir or group[0]["_folder"])

    if predict:
        parts += ["## World-model prediction", prediction_table(predict), "", "## Calibration",
                  calibration_table(predict)]
        paths += plot_prediction(predict, out(predict))
    if plan:
        parts += ["", "## Agent planning", planning_table(plan)]
        paths.append(plot_best_of_l(plan, out(plan)))
    for sweep in sweeps:
        parts += ["", "## Sweep", sweep.get("table", "")]
        path = plot_sweep(sweep.get("rows", []), out([sweep]))
        paths += [path] if path else []
    return "\n".join(parts), paths
