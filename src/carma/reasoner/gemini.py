"""``gemini:MODEL``: Google's Gemini through its OpenAI-compatible endpoint.

Why not the google SDK: Gemini serves the chat-completions API at
``https://generativelanguage.googleapis.com/v1beta/openai/`` (images as data URLs, JSON
schema output), so the ``openai:`` code path (retries, cache, accounting, key hygiene)
serves it unchanged and carma carries no second SDK. The key comes from ``GEMINI_API_KEY``
or ``GOOGLE_API_KEY``; ``base_url`` may point elsewhere (a proxy, or the tests' fake
server). Example::

    reasoner = get_reasoner("gemini:gemini-2.5-flash", cache_dir="out/cache")
"""

from __future__ import annotations

from typing import ClassVar

from carma.reasoner.base import ReasonerTraits, register_backend
from carma.reasoner.openai_backend import OpenAIBackend, OpenAIOptions
from carma.registry import as_kwargs

GEMINI_BASE_URL = "https://generativelanguage.googleapis.com/v1beta/openai"


class GeminiBackend(OpenAIBackend):
    """:class:`OpenAIBackend` with Gemini's endpoint and key variables."""

    provider: ClassVar[str] = "gemini"
    key_env: ClassVar[tuple[str, ...]] = ("GEMINI_API_KEY", "GOOGLE_API_KEY")
    base_url_env: ClassVar[str | None] = None
    default_base_url: ClassVar[str] = GEMINI_BASE_URL

    @classmethod
    def _example_model(cls) -> str:
        return "gemini-2.5-flash"


@register_backend(
    "gemini",
    options=OpenAIOptions,
    traits=ReasonerTraits(remote=True, arg="model name", arg_required=True, example="gemini:gemini-2.5-flash"),
)
def _factory(arg: str, options: OpenAIOptions) -> GeminiBackend:
    return GeminiBackend(arg, **as_kwargs(options))
