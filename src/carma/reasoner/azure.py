"""``azure:DEPLOYMENT``: a model deployed on Azure OpenAI.

Azure serves the chat-completions API under the resource's own URL, per deployment and API
version (``https://RESOURCE.openai.azure.com/openai/deployments/DEPLOYMENT/chat/completions
?api-version=2024-10-21``), and takes the key in an ``api-key`` header rather than as a
bearer token. The official SDK's ``AzureOpenAI`` client builds exactly that, so this is the
``openai:`` backend (retries, cache, accounting, key hygiene) with that client. The resource
URL is ``base_url`` (``--base-url``) or ``AZURE_OPENAI_ENDPOINT``; the key comes from
``AZURE_OPENAI_API_KEY``; ``api_version`` is an option. Example::

    carma run SCENE --reasoner azure:my-gpt4o --base-url https://myres.openai.azure.com \\
        --reasoner-option api_version=2024-10-21
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, ClassVar

from carma.errors import ConfigError
from carma.reasoner.base import ReasonerTraits, register_backend
from carma.reasoner.openai_backend import OpenAIBackend, OpenAIOptions
from carma.registry import as_kwargs

#: The generally available API version the requests name unless told otherwise.
DEFAULT_API_VERSION = "2024-10-21"


class AzureOpenAIBackend(OpenAIBackend):
    """:class:`OpenAIBackend` over the SDK's ``AzureOpenAI`` client: the model is the deployment."""

    provider: ClassVar[str] = "azure"
    key_env: ClassVar[tuple[str, ...]] = ("AZURE_OPENAI_API_KEY",)
    base_url_env: ClassVar[str | None] = "AZURE_OPENAI_ENDPOINT"
    # No default resource: without base_url or AZURE_OPENAI_ENDPOINT the check below says so.
    default_base_url: ClassVar[str] = ""

    def __init__(self, deployment: str, api_version: str | None = None, **options: Any) -> None:
        self.api_version = (api_version or DEFAULT_API_VERSION).strip()
        if not self.api_version:
            raise ConfigError("azure: api_version must not be empty")
        if not (options.get("base_url") or os.environ.get(self.base_url_env or "")):
            raise ConfigError(
                f"azure:{deployment}: needs the resource URL: --base-url https://RESOURCE.openai.azure.com "
                "or AZURE_OPENAI_ENDPOINT"
            )
        super().__init__(deployment, **options)

    @classmethod
    def _example_model(cls) -> str:
        return "my-gpt-4o-deployment"

    def _new_client(self, key: str, http: Any) -> Any:
        import openai

        return openai.AzureOpenAI(
            api_key=key,
            azure_endpoint=self.base_url,
            azure_deployment=self.model,
            api_version=self.api_version,
            timeout=self.timeout_s,
            max_retries=0,
            http_client=http,
        )


@dataclass(frozen=True)
class AzureOptions(OpenAIOptions):
    """The ``openai`` backend's options and Azure's ``api_version``."""

    api_version: str | None = None


@register_backend(
    "azure",
    options=AzureOptions,
    traits=ReasonerTraits(remote=True, arg="deployment name", arg_required=True, example="azure:my-gpt-4o"),
)
def _factory(arg: str, options: AzureOptions) -> AzureOpenAIBackend:
    return AzureOpenAIBackend(arg, **as_kwargs(options))
