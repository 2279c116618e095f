"""The content-addressed response cache: file format, atomic writes, only valid answers."""

from __future__ import annotations

import hashlib
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from carma.errors import ConfigError, VLMResponseError
from carma.reasoner import get_reasoner
from carma.reasoner.cache import CacheEntry, ResponseCache, cache_key
from carma.reasoner.transport import TransportError
from fakes.clock import Sleeps
from fakes.openai_server import MODEL, Fail, FakeOpenAIServer, Reply
from fakes.prompts import make_prompt

VALID = json.dumps({"action": "hold", "object": "object_2", "on": "", "relation": "", "robot_interaction": False})
INVALID = json.dumps({"action": "hold", "object": "object_9"})
SPEC = f"openai:{MODEL}"


def test_key_and_file_format(tmp_path: Path) -> None:
    prompt = make_prompt("3", 1712345678.125)
    cache = ResponseCache(tmp_path)
    path = cache.put(SPEC, MODEL, prompt, VALID, tokens_in=1200, tokens_out=20)
    key = hashlib.sha256((SPEC + MODEL + prompt.content_key()).encode()).hexdigest()
    assert cache_key(SPEC, MODEL, prompt) == key
    assert path == tmp_path / key[:2] / f"{key}.json"
    data = json.loads(path.read_text())
    # The exact format the replay backend reads.
    assert set(data) == {"spec", "model", "person", "t", "text", "tokens_in", "tokens_out", "created"}
    assert data["spec"] == SPEC and data["model"] == MODEL
    assert data["person"] == "3" and data["t"] == 1712345678.125
    assert data["text"] == VALID and data["tokens_in"] == 1200 and data["tokens_out"] == 20
    assert data["created"].endswith("Z")
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary file left behind
    assert cache.get(SPEC, MODEL, prompt) == CacheEntry.from_json(data)


@pytest.mark.parametrize(
    ("content", "why"),
    [
        ("{not json", "a truncated file"),
        ('["a list"]', "valid JSON of the wrong shape"),
        ('{"text": 5, "t": 1}', "text is not a string"),
        ('{"text": "x", "t": "yesterday"}', "t is not a number"),
    ],
)
def test_corrupt_entries_are_misses(tmp_path: Path, content: str, why: str) -> None:
    prompt = make_prompt()
    cache = ResponseCache(tmp_path)
    path = cache.path(cache_key(SPEC, MODEL, prompt))
    path.parent.mkdir(parents=True)
    path.write_text(content)
    assert cache.get(SPEC, MODEL, prompt) is None, why


def test_key_depends_on_spec_model_and_content() -> None:
    a, b = make_prompt("1", 1.0), make_prompt("1", 2.0)  # different images
    keys = {
        cache_key(SPEC, MODEL, a),
        cache_key(SPEC, MODEL, b),
        cache_key("gemini:gemini-2.5-flash", "gemini-2.5-flash", a),
        cache_key(SPEC, "gpt-4o-mini", a),
    }
    assert len(keys) == 4
    assert cache_key(SPEC, MODEL, a) == cache_key(SPEC, MODEL, make_prompt("1", 1.0))  # stable


def test_cache_dir_must_be_a_folder(tmp_path: Path) -> None:
    file = tmp_path / "file"
    file.write_text("")
    with pytest.raises(ConfigError, match="not a folder"):
        ResponseCache(file)


def test_concurrent_writes_of_one_key(tmp_path: Path) -> None:
    prompt = make_prompt()
    cache = ResponseCache(tmp_path)
    with ThreadPoolExecutor(8) as pool:
        list(pool.map(lambda i: cache.put(SPEC, MODEL, prompt, VALID, tokens_in=i), range(32)))
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) == 1  # one whole file, no leftovers
    assert cache.get(SPEC, MODEL, prompt) is not None


def test_hit_makes_zero_requests(server: FakeOpenAIServer, openai_key: str, tmp_path: Path) -> None:
    prompt = make_prompt()
    with get_reasoner(SPEC, base_url=server.base_url, cache_dir=tmp_path) as first:
        a = first.answer(prompt)
    assert len(server.requests) == 1 and not a.cached
    with get_reasoner(SPEC, base_url=server.base_url, cache_dir=tmp_path) as second:
        b = second.answer(prompt)
        usage = second.usage()  # type: ignore[attr-defined]
    assert len(server.requests) == 1  # nothing sent
    assert b.cached and b.triplet == a.triplet and b.raw == a.raw
    assert (b.attempts, b.tokens_in, b.tokens_out) == (0, 0, 0)  # no request, no cost
    assert (usage.calls, usage.requests, usage.cache_hits) == (1, 0, 1)


def test_only_valid_answers_are_cached(server: FakeOpenAIServer, openai_key: str, tmp_path: Path) -> None:
    prompt = make_prompt()
    server.script(Reply(INVALID), Reply(VALID, prompt_tokens=70, completion_tokens=7))
    with get_reasoner(SPEC, base_url=server.base_url, cache_dir=tmp_path) as reasoner:
        reasoner.answer(prompt)
    [path] = [p for p in tmp_path.rglob("*.json")]
    data = json.loads(path.read_text())
    assert data["text"] == VALID  # the answer that parsed, not the first one
    assert (data["tokens_in"], data["tokens_out"]) == (100 + 70, 12 + 7)  # what it cost to get


def test_failed_calls_cache_nothing(server: FakeOpenAIServer, openai_key: str, tmp_path: Path) -> None:
    server.default = lambda req: Reply(INVALID)
    with get_reasoner(SPEC, base_url=server.base_url, cache_dir=tmp_path) as reasoner:
        with pytest.raises(VLMResponseError):
            reasoner.answer(make_prompt("1"))
        server.default = lambda req: Fail(503)
        with pytest.raises(TransportError):
            get_reasoner(SPEC, base_url=server.base_url, cache_dir=tmp_path, max_retries=1, sleep=Sleeps()).answer(
                make_prompt("2")
            )
    assert list(tmp_path.rglob("*.json")) == []


def test_stale_invalid_entry_is_replaced(server: FakeOpenAIServer, openai_key: str, tmp_path: Path) -> None:
    # An entry written by hand (or by an older carma) that no longer validates.
    prompt = make_prompt()
    ResponseCache(tmp_path).put(SPEC, MODEL, prompt, INVALID, endpoint=server.base_url)
    with get_reasoner(SPEC, base_url=server.base_url, cache_dir=tmp_path) as reasoner:
        answer = reasoner.answer(prompt)
    assert not answer.cached and len(server.requests) == 1
    entry = ResponseCache(tmp_path).get(SPEC, MODEL, prompt, server.base_url)
    assert entry is not None and entry.text == answer.raw
