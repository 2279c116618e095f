"""The Action Reasoner: prompt building, answer validation and backends chosen by a string.

``get_reasoner("openai:gpt-4o")``, ``get_reasoner("replay:runs/False-True-True")``,
``get_reasoner("local")``; see :mod:`carma.reasoner.base` for the interface.
"""

from carma.reasoner.base import (
    Completion,
    Reasoner,
    ReasonerAnswer,
    TextReasoner,
    get_reasoner,
    register_backend,
)
from carma.reasoner.parse import parse_answer
from carma.reasoner.prompt import ANSWER_SCHEMA, ObjectGallery, Prompt, PromptImage, build_prompt, encode_image

__all__ = [
    "ANSWER_SCHEMA",
    "Completion",
    "ObjectGallery",
    "Prompt",
    "PromptImage",
    "Reasoner",
    "ReasonerAnswer",
    "TextReasoner",
    "build_prompt",
    "encode_image",
    "get_reasoner",
    "parse_answer",
    "register_backend",
]
