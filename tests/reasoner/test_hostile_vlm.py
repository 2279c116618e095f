"""The VLM path against a hostile or just different server (issue 15): a total request
deadline, a size limit on answers, linear answer parsing, and a cache keyed by endpoint."""

from __future__ import annotations

import gzip
import json
import time
from pathlib import Path
from typing import Any

import pytest

from carma.errors import VLMResponseError
from carma.reasoner import get_reasoner
from carma.reasoner.parse import MAX_ANSWER_CHARS, parse_answer
from carma.reasoner.transport import TransportError
from fakes.clock import Sleeps
from fakes.openai_server import FAKE_KEY, MODEL, Drip, Fail, FakeOpenAIServer, Raw, Reply, Stall, valid_answer
from fakes.prompts import make_prompt

SPEC = f"openai:{MODEL}"


@pytest.fixture
def openai_key(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("OPENAI_API_KEY", FAKE_KEY)
    return FAKE_KEY


@pytest.mark.parametrize("headers_too", [False, True], ids=["body", "status-and-headers"])
def test_a_drip_fed_answer_cannot_outlast_the_timeout(openai_key: str, headers_too: bool) -> None:
    # one byte every 0.1 s: each read is quick, the ~400-byte body would take 40 s (and
    # dripped headers ~15 s before the body even starts)
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: Drip(interval=0.1, chunk=1, headers_too=headers_too)
        reasoner = get_reasoner(SPEC, base_url=server.base_url, timeout_s=1.0, max_retries=1, sleep=Sleeps())
        start = time.monotonic()
        with pytest.raises(TransportError, match="timed out") as err:
            reasoner.answer(make_prompt())
        elapsed = time.monotonic() - start
        reasoner.close()
    assert err.value.attempts == 2
    assert elapsed < 2 * (1.0 + 0.2) + 1.0  # two attempts, each within its deadline


def test_a_drip_within_the_deadline_is_an_answer(openai_key: str) -> None:
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: Drip(interval=0.001, chunk=64)
        with get_reasoner(SPEC, base_url=server.base_url, timeout_s=5.0) as reasoner:
            assert reasoner.answer(make_prompt()).triplet.object == "object_1"


def test_an_answer_over_the_size_limit_is_refused_and_not_retried(openai_key: str, tmp_path: Path) -> None:
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: Drip(interval=0, chunk=65536, pad=5_000_000)  # a 5 MB body
        with (
            get_reasoner(
                SPEC, base_url=server.base_url, max_response_bytes=100_000, cache_dir=tmp_path, sleep=Sleeps()
            ) as reasoner,
            pytest.raises(TransportError, match="over the limit of 100000") as err,
        ):
            reasoner.answer(make_prompt())
        assert len(server.requests) == 1 and err.value.attempts == 1
    assert list(tmp_path.rglob("*.json")) == []  # nothing cached


@pytest.mark.parametrize(
    "text",
    [
        "{" * (MAX_ANSWER_CHARS - 10),  # every brace a failed start: was quadratic
        '{"a": "' + "x" * (MAX_ANSWER_CHARS - 10),  # an unclosed string
        "{}" * (MAX_ANSWER_CHARS // 2 - 5),  # many empty objects
        '{"x": 1} ' * (MAX_ANSWER_CHARS // 10),  # many wrong objects
    ],
    ids=["open-braces", "open-string", "empty-objects", "wrong-objects"],
)
def test_answer_parsing_is_linear(text: str) -> None:
    start = time.process_time()
    with pytest.raises(VLMResponseError):
        parse_answer(text, ["object_1"])
    assert time.process_time() - start < 1.0


def test_a_huge_answer_is_refused_before_parsing() -> None:
    start = time.process_time()
    with pytest.raises(VLMResponseError, match="over the limit"):
        parse_answer("{" * 3_600_000, ["object_1"])
    assert time.process_time() - start < 0.5


@pytest.mark.parametrize(
    ("text", "obj"),
    [
        ('Sure! {"action": "grasp", "object": "object_1"} done', "object_1"),
        ('{not json} then {"action": "grasp", "object": "object_2"}', "object_2"),
        ('{ "note": "a } in a string", "action": "grasp", "object": "object_1"}', "object_1"),
        ('{ prose {"action": "grasp", "object": "object_2"} }', "object_2"),  # the inner object
        ('it\'s ```json\n{"action": "grasp", "object": "object_1"}\n```', "object_1"),
    ],
)
def test_answers_in_prose_still_parse(text: str, obj: str) -> None:
    assert parse_answer(text, ["object_1", "object_2"]).object == obj


def test_the_cache_is_keyed_by_endpoint(openai_key: str, tmp_path: Path) -> None:
    prompt = make_prompt()
    # both servers up at once, so they cannot share a port
    with (
        FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as one,
        FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as two,
    ):
        urls = sorted([one.base_url, two.base_url])
        for server, obj in ((one, "object_1"), (two, "object_2")):
            server.default = lambda req, obj=obj: Reply(json.dumps({"action": "grasp", "object": obj}))
            with get_reasoner(SPEC, base_url=server.base_url, cache_dir=tmp_path) as reasoner:
                first = reasoner.answer(prompt)
                again = reasoner.answer(prompt)
            assert len(server.requests) == 1  # the second ask of this server is a hit
            assert not first.cached and first.triplet.object == obj
            assert again.cached and again.triplet.object == obj
    entries = [json.loads(p.read_text()) for p in tmp_path.rglob("*.json")]
    assert sorted(e["endpoint"] for e in entries) == urls


def test_replay_skips_malformed_cache_entries(tmp_path: Path) -> None:
    prompt = make_prompt()
    good = {
        "spec": SPEC,
        "person": prompt.person_id,
        "t": prompt.timestamp,
        "text": '{"action": "grasp", "object": "object_1"}',
    }
    (tmp_path / "aa").mkdir()
    (tmp_path / "aa" / "good.json").write_text(json.dumps(good))
    (tmp_path / "aa" / "t-abc.json").write_text(json.dumps({**good, "t": "abc"}))
    (tmp_path / "aa" / "t-inf.json").write_text(json.dumps({**good, "t": 1e999}).replace("Infinity", "1e999"))
    (tmp_path / "aa" / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    (tmp_path / "aa" / "bytes.json").write_bytes(b'{"t": "\xff"}')
    reasoner = get_reasoner(f"replay:{tmp_path}")
    answer = reasoner.answer(prompt)
    assert answer.triplet is not None and answer.triplet.object == "object_1"


# -- redirects, compression and logs (issue 26) ------------------------------------------
def _redirect(to: str) -> Fail:
    return Fail(307, message="moved", headers={"Location": to})


def test_a_redirect_to_another_origin_carries_no_person_image(
    openai_key: str, caplog: pytest.LogCaptureFixture
) -> None:
    with (
        FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server,
        FakeOpenAIServer(expected_model=MODEL) as elsewhere,
    ):
        other = elsewhere.base_url.removeprefix("http://").removesuffix("/v1")
        server.script(_redirect(f"{elsewhere.base_url}/chat/completions"))
        with (
            get_reasoner(SPEC, base_url=server.base_url, timeout_s=5.0, sleep=Sleeps()) as reasoner,
            pytest.raises(TransportError, match="HTTP 307") as err,
        ):
            reasoner.answer(make_prompt())
        assert elsewhere.requests == []  # the crops never left for the other port
        assert len(server.requests) == 1 and err.value.attempts == 1  # final, not retried
    said = [r.getMessage() for r in caplog.records if "redirect" in r.getMessage()]
    assert len(said) == 1 and "another origin" in said[0] and other in said[0]


def test_a_redirect_within_the_origin_is_followed(openai_key: str) -> None:
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.script(_redirect(f"{server.base_url}/chat/completions"))
        with get_reasoner(SPEC, base_url=server.base_url, timeout_s=5.0) as reasoner:
            assert reasoner.answer(make_prompt()).triplet.object == "object_1"
        assert len(server.requests) == 2 and not server.problems


def test_redirects_share_the_request_deadline(openai_key: str) -> None:
    # each hop answers in 0.4 s and redirects to itself: every hop used to restart the deadline
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: Stall(0.4, then=_redirect(f"{server.base_url}/chat/completions"))
        reasoner = get_reasoner(SPEC, base_url=server.base_url, timeout_s=1.0, max_retries=1, sleep=Sleeps())
        start = time.monotonic()
        with pytest.raises(TransportError):
            reasoner.answer(make_prompt())
        elapsed = time.monotonic() - start
        reasoner.close()
    assert elapsed < 2 * (1.0 + 0.5) + 1.0  # two attempts, each within its one deadline


def _gzip_bomb(layers: int, size: int) -> bytes:
    data = b" " * size
    for _ in range(layers):
        data = gzip.compress(data, compresslevel=9)
    return data


@pytest.mark.parametrize(
    ("encoding", "data", "says"),
    [
        ("gzip", _gzip_bomb(1, 50_000_000), "decompressed response body over the limit"),  # 50 MB in ~50 KB
        ("gzip, gzip", _gzip_bomb(2, 200_000_000), "decompressed response body over the limit"),  # 200 MB in ~1 KB
        ("br", b"\x00" * 20, "Content-Encoding 'br' is not one carma decodes"),
        ("gzip", b"not gzip at all", "not valid gzip"),
    ],
    ids=["gzip-50MB", "double-gzip-200MB", "brotli", "broken-gzip"],
)
def test_compressed_bodies_are_bounded_after_decompression(
    openai_key: str, encoding: str, data: bytes, says: str
) -> None:
    import resource

    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.default = lambda req: Raw("", data=data, headers={"Content-Encoding": encoding})
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        with (
            get_reasoner(SPEC, base_url=server.base_url, max_response_bytes=1_000_000, sleep=Sleeps()) as reasoner,
            pytest.raises(TransportError, match=says) as err,
        ):
            reasoner.answer(make_prompt())
        assert len(server.requests) == 1 and err.value.attempts == 1
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kib < 100_000  # nothing near the decompressed size was held


def test_a_gzip_answer_within_the_limit_is_read(openai_key: str) -> None:
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:

        def compressed(req: Any) -> Raw:
            body = json.dumps(server.completion(MODEL, Reply(valid_answer(req)))).encode()
            return Raw("", data=gzip.compress(body), headers={"Content-Encoding": "gzip"})

        server.default = compressed
        with get_reasoner(SPEC, base_url=server.base_url) as reasoner:
            assert reasoner.answer(make_prompt()).triplet.object == "object_1"
