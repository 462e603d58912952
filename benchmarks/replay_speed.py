"""Replay throughput: transitions per second when every LLM call is served from the record/replay store.

Records a run of N transitions (default 1,000) against a deterministic in-process litellm provider
(an echo model: the LLM itself is not what is measured), then replays the identical run with
``--cache-mode replay`` and reports transitions/s. Target: ≥ 500 transitions/s.

Usage: python benchmarks/replay_speed.py [--n 1000] [--method zero-shot]
The last line reads ``replay_transitions_per_s=<float>``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import litellm
from litellm import CustomLLM

sys.path.insert(0, str(Path(__file__).parent))
from _common import shipped_dataset, table  # noqa: E402

from worldevolver.evals.envs.registry import list_envs  # noqa: E402
from worldevolver.evals.predict import PredictConfig, PredictRun  # noqa: E402


class EchoProvider(CustomLLM):
    """Replies with the last line of the prompt: deterministic, instant, offline."""

    def completion(self, model, messages, *args, optional_params=None, **kwargs):
        text = str(messages[-1]["content"]).strip().splitlines()[-1][:200]
        tokens = text.split(" ")
        usage = {"prompt_tokens": 10, "completion_tokens": len(tokens), "total_tokens": 10 + len(tokens)}
        return litellm.ModelResponse(
            model=model, usage=usage,
            choices=[{"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": " " + text},
                      "logprobs": {"content": [{"token": " " + t, "logprob": -0.1, "top_logprobs": []}
                                               for t in tokens]}}])


def repeat_dataset(source: Path, n: int, target: Path) -> None:
    """Write a Word2World file of at least ``n`` transitions by repeating the shipped trajectories."""
    records = json.loads(source.read_text())
    out, count, copy = [], 0, 0
    while count < n:
        for record in records:
            out.append({**record, "id": f"{record['id']}-r{copy}"})
            count += (len(record["messages"]) - 1) // 2
            if count >= n:
                break
        copy += 1
    target.write_text(json.dumps(out))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000)
    parser.add_argument("--method", default="zero-shot")
    parser.add_argument("--env", default="alfworld", choices=list_envs())
    args = parser.parse_args()
    litellm.custom_provider_map = [*litellm.custom_provider_map, {"provider": "echo", "custom_handler": EchoProvider()}]
    work = Path(tempfile.mkdtemp(prefix="replay_speed_"))
    data = work / "data.json"
    repeat_dataset(shipped_dataset(args.env), args.n, data)
    rows = []
    rates = {}
    for mode in ("record", "replay"):
        cfg = PredictConfig(data=str(data), env=args.env, method=args.method, model="echo/model", limit=args.n,
                            out=str(work / mode), cache_mode=mode, cache_dir=str(work / "store"), embedder="none",
                            progress=False, layout="completion")
        start = time.perf_counter()
        s = PredictRun(cfg).run()
        elapsed = time.perf_counter() - start
        rates[mode] = s["n"] / elapsed
        rows.append([mode, s["n"], elapsed, rates[mode], s["exact_match"]])
    print(table(["mode", "transitions", "seconds", "transitions/s", "EM"], rows))
    print(f"replay_transitions_per_s={rates['replay']:.1f}")


if __name__ == "__main__":
    main()
