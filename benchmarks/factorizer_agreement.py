"""Agreement of the deterministic template parsers with the paper's LLM factorizer g.

For N distinct observations of a shipped set, factorizes each with the template parser and with
the LLM factorizer (the paper's prompt; JSON-grammar constrained on the local model) and prints
the mean triple-set Jaccard, the share of identical triple sets, and the mismatch-decision
agreement on (prediction, gold) pairs taken from consecutive observations.

Usage: python benchmarks/factorizer_agreement.py [--env alfworld] [--n 30] [--model local/gemma-3-270m]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import benchmark_parser, shipped_dataset, table  # noqa: E402

from worldevolver.evals.datasets.word2world import load_word2world  # noqa: E402
from worldevolver.evals.envs.registry import get_spec  # noqa: E402
from worldevolver.lm import configure_cache, make_lm  # noqa: E402
from worldevolver.memory.factorizers import triple_jaccard  # noqa: E402
from worldevolver.programs.memory_programs import LLMFactorizer  # noqa: E402


def main() -> None:
    parser = benchmark_parser(__doc__, n=30)
    args = parser.parse_args()
    configure_cache("live")
    spec = get_spec(args.env)
    env_name = spec.display_name
    texts = list(dict.fromkeys(s.next_observation for s in load_word2world(shipped_dataset(args.env)).steps()))
    texts = texts[: args.n]
    g_parser = spec.factorizer()
    g_llm = LLMFactorizer(make_lm(args.model), env_name).as_factorizer()
    start = time.perf_counter()
    pairs = [(g_parser.factorize(t), g_llm.factorize(t)) for t in texts]
    seconds = (time.perf_counter() - start) / max(1, len(texts))
    jaccard = sum(triple_jaccard(a, b) for a, b in pairs) / len(pairs)
    identical = sum(a == b for a, b in pairs) / len(pairs)
    decisions = [(pairs[i][0] != pairs[i + 1][0], pairs[i][1] != pairs[i + 1][1]) for i in range(len(pairs) - 1)]
    decision_agreement = sum(x == y for x, y in decisions) / max(1, len(decisions))
    print(f"{args.env}: {len(texts)} distinct observations, LLM factorizer on {args.model}")
    print(table(["metric", "value"], [
        ["mean triple-set Jaccard (parser vs LLM)", jaccard], ["identical triple sets", identical],
        ["mismatch-decision agreement", decision_agreement], ["LLM failures", g_llm.stats.failures],
        ["LLM seconds per observation", seconds], ["parser triples per observation",
                                                   sum(len(a) for a, _ in pairs) / len(pairs)],
        ["LLM triples per observation", sum(len(b) for _, b in pairs) / len(pairs)]]))


if __name__ == "__main__":
    main()
