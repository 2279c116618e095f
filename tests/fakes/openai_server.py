"""A real OpenAI-compatible HTTP server on 127.0.0.1 for tests, with fault injection.

It answers ``POST …/chat/completions`` the way the real API does (``id``, ``object``
"chat.completion", ``created``, ``model``, ``choices[0].message.content``,
``finish_reason``, ``usage``), checks every request the way a strict server would (model,
``Authorization``, the prompt's captions and JPEG data URLs, ``response_format``) and
records it. Responses are scripted per request (FIFO) so tests can inject rate limits,
server errors, stalls, garbage and invalid answers; once the script runs out, every request
gets :attr:`FakeOpenAIServer.default` (by default a valid answer naming the first object).

Usage::

    with FakeOpenAIServer(expected_key="sk-test", expected_model="gpt-4o") as server:
        server.script(Fail(429, headers={"Retry-After": "1"}), Reply(ANSWER))
        backend = get_reasoner("openai:gpt-4o", base_url=server.base_url)
        ...
        assert len(server.requests) == 2 and not server.problems
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import json
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import urlsplit

import numpy as np

#: A recognisable fake key: tests assert it never shows up in logs, errors or files.
FAKE_KEY = "sk-carma-FAKE-KEY-0123456789abcdefXYZ"
#: The model name the fixtures' server expects.
MODEL = "gpt-4o"

DATA_URL_PREFIX = "data:image/jpeg;base64,"
_OBJECT_CAPTION = re.compile(r"^(object_\d+|robot_hand)$")
_PERSON_CAPTION = re.compile(r"^image_(\d+)(: .+)?$")


# -- scripted responses ---------------------------------------------------------------
@dataclass(frozen=True)
class Reply:
    """A successful chat completion whose answer text is ``content``."""

    content: str | None
    prompt_tokens: int = 100
    completion_tokens: int = 12
    finish_reason: str = "stop"


@dataclass(frozen=True)
class Fail:
    """An error status with an OpenAI-style error body."""

    status: int
    message: str = "scripted failure"
    headers: dict[str, str] = field(default_factory=dict)
    body: Any = None  # replaces the default {"error": {...}} body when given


@dataclass(frozen=True)
class Stall:
    """Wait ``seconds`` (longer than the client's timeout) before sending ``then``."""

    seconds: float
    then: Reply | Fail | None = None


@dataclass(frozen=True)
class Raw:
    """Send ``body`` as is (garbage, HTML error pages)."""

    body: str
    status: int = 200
    content_type: str = "application/json"
    #: Sent instead of ``body`` when given (a compressed body), with ``headers``.
    data: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Drop:
    """Close the connection without answering (a connection error for the client)."""


@dataclass(frozen=True)
class Drip:
    """A valid completion (``then``, or a valid answer) sent ``chunk`` bytes every
    ``interval`` seconds: each read is quick, the whole body slow. ``pad`` spaces are added
    to the JSON body (a huge answer without a huge script)."""

    interval: float = 0.2
    chunk: int = 1
    then: Reply | None = None
    pad: int = 0
    #: Drip the status line and headers too (a client that bounds only the body waits forever).
    headers_too: bool = False


Scripted = Reply | Fail | Stall | Raw | Drop | Drip


@dataclass
class RecordedRequest:
    """What the server saw of one request."""

    path: str
    headers: dict[str, str]
    body: Any
    model: str | None = None
    authorization: str | None = None
    response_format: str | None = None
    captions: list[str] = field(default_factory=list)
    image_digests: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    response: str = ""
    received_at: float = field(default_factory=time.monotonic)

    @property
    def object_ids(self) -> list[str]:
        return [c for c in self.captions if _OBJECT_CAPTION.match(c) and c != "robot_hand"]

    @property
    def prompt_digest(self) -> str:
        """Identifies the prompt (all image bytes), to match requests to prompts."""
        return "|".join(self.image_digests)


def valid_answer(request: RecordedRequest) -> str:
    """The default answer: hold the first object shown (always grounded)."""
    objects = request.object_ids
    first = objects[0] if objects else ""
    return json.dumps({"action": "hold", "object": first, "on": "", "relation": "", "robot_interaction": False})


def _decodes_as_jpeg(data: bytes) -> bool:
    if not (data.startswith(b"\xff\xd8\xff") and data.rstrip(b"\x00").endswith(b"\xff\xd9")):
        return False
    try:
        import cv2
    except ImportError:  # magic bytes are enough without OpenCV
        return True
    return cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR) is not None


def check_chat_request(
    body: Any,
    *,
    expected_model: str | None,
    require_response_format: bool,
) -> tuple[list[str], dict[str, Any]]:
    """Problems with one chat-completions body, plus what was parsed out of it."""
    import hashlib

    problems: list[str] = []
    info: dict[str, Any] = {"captions": [], "image_digests": [], "response_format": None, "model": None}
    if not isinstance(body, dict):
        return ["body is not a JSON object"], info
    info["model"] = body.get("model")
    if expected_model is not None and body.get("model") != expected_model:
        problems.append(f"model {body.get('model')!r} != {expected_model!r}")
    if body.get("stream"):
        problems.append("stream requested")
    fmt = body.get("response_format")
    if fmt is None:
        if require_response_format:
            problems.append("no response_format")
    elif not isinstance(fmt, dict) or fmt.get("type") not in ("json_schema", "json_object"):
        problems.append(f"bad response_format {fmt!r}")
    else:
        info["response_format"] = fmt["type"]
        if fmt["type"] == "json_schema":
            schema = fmt.get("json_schema") or {}
            if not isinstance(schema.get("schema"), dict) or not schema.get("name"):
                problems.append("json_schema without name/schema")
    messages = body.get("messages")
    if not isinstance(messages, list) or not messages:
        return [*problems, "no messages"], info
    user = messages[-1]
    if not isinstance(user, dict) or user.get("role") != "user" or not isinstance(user.get("content"), list):
        return [*problems, "last message is not a user message with a content list"], info
    parts = user["content"]
    captions: list[str] = []
    for i, part in enumerate(parts):
        if not isinstance(part, dict):
            problems.append(f"content[{i}] is not an object")
            continue
        if part.get("type") == "image_url":
            url = (part.get("image_url") or {}).get("url", "")
            previous = parts[i - 1] if i > 0 else {}
            if not (isinstance(previous, dict) and previous.get("type") == "text"):
                problems.append(f"image at content[{i}] has no caption before it")
                continue
            captions.append(str(previous.get("text", "")))
            if not isinstance(url, str) or not url.startswith(DATA_URL_PREFIX):
                problems.append(f"image {captions[-1]!r} is not a JPEG data URL")
                continue
            try:
                data = base64.b64decode(url[len(DATA_URL_PREFIX) :], validate=True)
            except (binascii.Error, ValueError):
                problems.append(f"image {captions[-1]!r}: bad base64")
                continue
            if not _decodes_as_jpeg(data):
                problems.append(f"image {captions[-1]!r} does not decode as JPEG")
            info["image_digests"].append(hashlib.sha256(data).hexdigest()[:16])
        elif part.get("type") != "text":
            problems.append(f"content[{i}] has unknown type {part.get('type')!r}")
    objects = [c for c in captions if _OBJECT_CAPTION.match(c)]
    persons = captions[len(objects) :]
    if captions[: len(objects)] != objects:
        problems.append(f"object captions must come first: {captions}")
    if not persons or len(persons) > 4:
        problems.append(f"expected 1-4 person images, got {len(persons)}")
    for n, caption in enumerate(persons):
        m = _PERSON_CAPTION.match(caption)
        if not m or int(m.group(1)) != n:
            problems.append(f"person caption {caption!r} should be image_{n}")
    if parts and (not isinstance(parts[-1], dict) or parts[-1].get("type") != "text"):
        problems.append("content does not end with the task text")
    info["captions"] = captions
    return problems, info


class FakeOpenAIServer:
    """The server; start with ``with`` or :meth:`start`, stop with :meth:`stop`.

    Args:
        expected_key: the bearer token requests must carry (``None``: any or none).
        expected_model: the model requests must name (``None``: any).
        require_response_format: reject requests without ``response_format``.
        reject_json_schema / reject_json_object: answer 400 to that ``response_format``,
            the way servers without that feature do.
        echo_key_in_errors: put the received Authorization header in 401 bodies, like
            real APIs that quote the key they refused (tests that it never leaks on).
        delay_s: seconds every answer takes (a model's latency), requests served in parallel.
        serves_get: answer ``GET`` (404, as a server without ``/models``); ``False``: no
            ``GET`` at all, so Python's ``http.server`` answers 501.
    """

    def __init__(
        self,
        *,
        expected_key: str | None = None,
        expected_model: str | None = None,
        require_response_format: bool = True,
        reject_json_schema: bool = False,
        reject_json_object: bool = False,
        echo_key_in_errors: bool = True,
        delay_s: float = 0.0,
        serves_get: bool = True,
    ) -> None:
        self.serves_get = serves_get
        self.expected_key = expected_key
        self.expected_model = expected_model
        self.require_response_format = require_response_format
        self.reject_json_schema = reject_json_schema
        self.reject_json_object = reject_json_object
        self.echo_key_in_errors = echo_key_in_errors
        self.delay_s = delay_s
        #: Most chat requests that were being answered at one time.
        self.max_in_flight = 0
        self._in_flight = 0
        self.default: Callable[[RecordedRequest], Scripted] = lambda req: Reply(valid_answer(req))
        self.requests: list[RecordedRequest] = []
        self._script: deque[Scripted] = deque()
        self._lock = threading.Lock()
        self._release = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    # -- control ------------------------------------------------------------------------
    def script(self, *responses: Scripted) -> None:
        """Queue responses for the next requests, in order."""
        with self._lock:
            self._script.extend(responses)

    @property
    def pending(self) -> int:
        """Scripted responses not used yet."""
        with self._lock:
            return len(self._script)

    @property
    def problems(self) -> list[str]:
        with self._lock:
            return [p for r in self.requests for p in r.problems]

    @property
    def base_url(self) -> str:
        assert self._httpd is not None, "server not started"
        return f"http://127.0.0.1:{self._httpd.server_port}/v1"

    def start(self) -> FakeOpenAIServer:
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:  # silence stderr
                pass

            def do_POST(self) -> None:
                server._handle(self)

            def do_GET(self) -> None:
                server._send(self, 404, {"error": {"message": "not found", "type": "invalid_request_error"}})

        if not self.serves_get:
            del Handler.do_GET  # http.server then answers 501 "Unsupported method ('GET')"

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._httpd.block_on_close = False
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, kwargs={"poll_interval": 0.02}, name="fake-openai", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._release.set()  # let stalled handlers finish at once
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._httpd = None

    def __enter__(self) -> FakeOpenAIServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- serving -----------------------------------------------------------------------
    def _handle(self, handler: BaseHTTPRequestHandler) -> None:
        length = int(handler.headers.get("Content-Length") or 0)
        raw = handler.rfile.read(length) if length else b""
        headers = {k.lower(): v for k, v in handler.headers.items()}
        try:
            body = json.loads(raw)
        except ValueError:
            body = None
        record = RecordedRequest(path=handler.path, headers=headers, body=body)
        record.authorization = headers.get("authorization")
        if not urlsplit(handler.path).path.rstrip("/").endswith("/chat/completions"):
            record.problems.append(f"unexpected path {handler.path}")
        if self.expected_key is not None and record.authorization != f"Bearer {self.expected_key}":
            with self._lock:
                self.requests.append(record)
            record.response = "401"
            echoed = (record.authorization or "") if self.echo_key_in_errors else "…"
            self._send(
                handler,
                401,
                {
                    "error": {
                        "message": f"Incorrect API key provided: {echoed}.",
                        "type": "invalid_request_error",
                        "code": "invalid_api_key",
                    }
                },
            )
            return
        problems, info = check_chat_request(
            body, expected_model=self.expected_model, require_response_format=self.require_response_format
        )
        record.problems.extend(problems)
        record.model = info["model"]
        record.response_format = info["response_format"]
        record.captions = info["captions"]
        record.image_digests = info["image_digests"]
        with self._lock:
            self.requests.append(record)
        if record.problems:
            record.response = "400-check"
            message = "; ".join(record.problems)
            self._send(handler, 400, {"error": {"message": message, "type": "invalid_request_error"}})
            return
        if (self.reject_json_schema and record.response_format == "json_schema") or (
            self.reject_json_object and record.response_format == "json_object"
        ):
            record.response = f"400-{record.response_format}"
            self._send(
                handler,
                400,
                {
                    "error": {
                        "message": f"response_format type {record.response_format!r} is not supported by this server",
                        "type": "invalid_request_error",
                        "param": "response_format",
                    }
                },
            )
            return
        with self._lock:
            scripted = self._script.popleft() if self._script else None
            self._in_flight += 1
            self.max_in_flight = max(self.max_in_flight, self._in_flight)
        try:
            if self.delay_s:
                self._release.wait(self.delay_s)
            self._respond(handler, record, scripted if scripted is not None else self.default(record))
        finally:
            with self._lock:
                self._in_flight -= 1

    def _respond(self, handler: BaseHTTPRequestHandler, record: RecordedRequest, scripted: Scripted) -> None:
        record.response = type(scripted).__name__
        if isinstance(scripted, Stall):
            self._release.wait(scripted.seconds)
            self._respond(handler, record, scripted.then or Reply(valid_answer(record)))
            record.response = "Stall"
            return
        if isinstance(scripted, Drop):
            handler.close_connection = True
            with contextlib.suppress(OSError):
                handler.connection.shutdown(2)
            return
        if isinstance(scripted, Raw):
            data = scripted.data if scripted.data is not None else scripted.body.encode()
            self._send_bytes(handler, scripted.status, data, scripted.content_type, scripted.headers)
            return
        if isinstance(scripted, Drip):
            reply = scripted.then or Reply(valid_answer(record))
            data = json.dumps(self.completion(record.model or "", reply)).encode() + b" " * scripted.pad
            try:
                if scripted.headers_too:
                    head = f"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {len(data)}\r\n\r\n"
                    data = head.encode() + data
                else:
                    handler.send_response(200)
                    handler.send_header("Content-Type", "application/json")
                    handler.send_header("Content-Length", str(len(data)))
                    handler.end_headers()
                for i in range(0, len(data), scripted.chunk):
                    handler.wfile.write(data[i : i + scripted.chunk])
                    handler.wfile.flush()
                    if scripted.interval and self._release.wait(scripted.interval):
                        return
            except (BrokenPipeError, ConnectionResetError, OSError):
                pass
            return
        if isinstance(scripted, Fail):
            body = (
                scripted.body
                if scripted.body is not None
                else {"error": {"message": scripted.message, "type": "server_error", "code": None}}
            )
            self._send(handler, scripted.status, body, scripted.headers)
            return
        self._send(handler, 200, self.completion(record.model or "", scripted))

    @staticmethod
    def completion(model: str, reply: Reply) -> dict[str, Any]:
        """A chat.completion object as the real API returns it."""
        return {
            "id": f"chatcmpl-fake{time.monotonic_ns()}",
            "object": "chat.completion",
            "created": int(time.time()),
            "model": model,
            "choices": [
                {
                    "index": 0,
                    "message": {"role": "assistant", "content": reply.content, "refusal": None},
                    "logprobs": None,
                    "finish_reason": reply.finish_reason,
                }
            ],
            "usage": {
                "prompt_tokens": reply.prompt_tokens,
                "completion_tokens": reply.completion_tokens,
                "total_tokens": reply.prompt_tokens + reply.completion_tokens,
            },
            "system_fingerprint": "fp_fake",
        }

    def _send(
        self, handler: BaseHTTPRequestHandler, status: int, body: Any, headers: dict[str, str] | None = None
    ) -> None:
        self._send_bytes(handler, status, json.dumps(body).encode(), "application/json", headers or {})

    @staticmethod
    def _send_bytes(
        handler: BaseHTTPRequestHandler, status: int, data: bytes, content_type: str, headers: dict[str, str]
    ) -> None:
        try:
            handler.send_response(status)
            handler.send_header("Content-Type", content_type)
            handler.send_header("Content-Length", str(len(data)))
            handler.send_header("x-request-id", f"req_fake_{time.monotonic_ns()}")
            for name, value in headers.items():
                handler.send_header(name, value)
            handler.end_headers()
            handler.wfile.write(data)
            handler.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, OSError):
            pass  # the client gave up (timeout); nothing to tell it
