"""One place that hides secrets before anything is logged, printed or written.

:func:`redact_url` hides what a URL carries (a password, a token as user, secret query
values); :func:`redact` hides given secrets in any spelling a server may echo them in, and
anything shaped like a key. Memory URLs, server URLs, reasoner errors and log lines all go
through these two.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable

#: Query parameters whose values are secrets (``?api_key=…``, ``&token=…``).
_SECRET_QUERY = re.compile(
    r"(?i)([?&;](?:[a-z0-9_\-]*(?:key|token|secret|password|passwd|pwd|signature|sig|auth)[a-z0-9_\-]*)=)[^&;#]*"
)


def redact_url(url: str) -> str:
    """Hide the secrets of a URL before it is logged or written: a password (``user:***@``),
    a token given as the user of an ``http(s)`` URL (``***@``), and query values of
    parameters named like secrets (``?api_key=***``)."""
    if "://" in url:
        scheme, rest = url.split("://", 1)
        authority, sep, path = rest.partition("/")
        if "@" in authority:
            creds, host = authority.rsplit("@", 1)
            user, has_password, _ = creds.partition(":")
            if has_password:
                authority = f"{user}:***@{host}"
            elif scheme.lower() in ("http", "https"):
                authority = f"***@{host}"
        url = f"{scheme}://{authority}{sep}{path}"
    return _SECRET_QUERY.sub(lambda m: m.group(1) + "***", url)


def url_secrets(url: str) -> tuple[str, ...]:
    """The secret parts of a URL (password, token user, secret query values), to redact
    wherever they might be echoed."""
    found: list[str] = []
    if "://" in url:
        authority = url.split("://", 1)[1].partition("/")[0]
        if "@" in authority:
            creds = authority.rsplit("@", 1)[0]
            user, has_password, password = creds.partition(":")
            found.append(password if has_password else user)
    for match in _SECRET_QUERY.finditer(url):
        value = url[match.end(1) : match.end()]
        found.append(value)
    return tuple(s for s in found if len(s) >= 4)


_SECRET_PATTERNS = (
    re.compile(r"(?i)(bearer\s+)[^\s\"',;]+"),
    re.compile(r"\bsk-[A-Za-z0-9_\-*]{6,}"),
    re.compile(r"\bAIza[0-9A-Za-z_\-]{10,}"),  # Google API keys
    re.compile(r"(?i)([?&](?:key|api_key|api-key|access_token|token)=)[^&\s\"']+"),
    re.compile(r"(?i)(\b[a-z][a-z0-9+.\-]*://)[^\s/@\"']+(?=@)"),  # URL credentials: user:password@
    re.compile(r"(?i)(authorization:\s*basic\s+)[A-Za-z0-9+/=]+"),
)

#: A run of base64 long enough to hold a secret (``Basic dXNlcjpodW50ZXIy``, an echoed key).
_BASE64 = re.compile(r"[A-Za-z0-9+/_\-]{8,}={0,2}")


@functools.lru_cache(maxsize=64)
def _spellings(secret: str) -> re.Pattern[str]:
    """``secret`` in every spelling a server can echo it in: as is, JSON-escaped (``\\u0073``,
    ``\\/``) and URL-encoded (``%73``), character by character, in any mix."""
    parts = []
    for c in secret:
        alternatives = [re.escape(c), re.escape(f"\\u{ord(c):04x}"), re.escape(f"\\u{ord(c):04X}")]
        if ord(c) < 128:
            alternatives += [f"%{ord(c):02x}", f"%{ord(c):02X}"]
        if c == "/":
            alternatives.append(re.escape("\\/"))
        parts.append("(?:" + "|".join(dict.fromkeys(alternatives)) + ")")
    return re.compile("".join(parts))


def _decoded_base64(token: str) -> str:
    import base64
    import binascii

    padded = token.rstrip("=") + "=" * (-len(token.rstrip("=")) % 4)
    try:
        raw = base64.b64decode(padded.replace("-", "+").replace("_", "/"), validate=True)
    except (binascii.Error, ValueError):
        return ""
    return raw.decode("latin-1")


def redact(text: str, secrets: Iterable[str] = ()) -> str:
    """``text`` with every given secret, in any spelling (plain, JSON-escaped, URL-encoded,
    base64 as in ``Basic`` auth), and anything shaped like a key replaced by ``***``."""
    secrets = tuple(s for s in secrets if s and len(s) >= 4)
    for secret in secrets:
        text = _spellings(secret).sub("***", text)
    if secrets:
        text = _BASE64.sub(
            lambda m: "***" if any(s in _decoded_base64(m.group()) for s in secrets) else m.group(), text
        )
    for pattern in _SECRET_PATTERNS:
        text = pattern.sub(lambda m: (m.group(1) if m.groups() else "") + "***", text)
    return text
