"""A litellm custom provider for tests: deterministic replies, counted calls, no network."""

from __future__ import annotations

import litellm
from litellm import CustomLLM


class FakeProvider(CustomLLM):
    """Echoes a canned reply; ``calls`` counts how often it was really invoked."""

    def __init__(self, reply: str = "You open the fridge 1."):
        super().__init__()
        self.reply = reply
        self.calls = 0
        self.last_params: dict = {}

    def completion(self, model, messages, api_base, custom_prompt_dict, model_response, print_verbose, encoding,
                   api_key, logging_obj, optional_params, acompletion=None, litellm_params=None, logger_fn=None,
                   headers=None, timeout=None, client=None):
        self.calls += 1
        self.last_params = dict(optional_params)
        words = self.reply.split(" ")
        tokens = [w if i == 0 else " " + w for i, w in enumerate(words)]
        choice = {"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": self.reply}}
        if optional_params.get("logprobs"):
            choice["logprobs"] = {"content": [{"token": t, "logprob": -0.1 * (i + 1), "top_logprobs": []}
                                              for i, t in enumerate(tokens)]}
        return litellm.ModelResponse(choices=[choice], model=model,
                                     usage={"prompt_tokens": 7, "completion_tokens": len(tokens),
                                            "total_tokens": 7 + len(tokens)})


def install_fake_provider(name: str = "fake", reply: str = "You open the fridge 1.") -> FakeProvider:
    """Register a fresh FakeProvider under ``name`` and return it."""
    provider = FakeProvider(reply)
    litellm.custom_provider_map = [p for p in litellm.custom_provider_map if p["provider"] != name]
    litellm.custom_provider_map.append({"provider": name, "custom_handler": provider})
    if name in litellm._custom_providers:
        litellm._custom_providers.remove(name)
    return provider
