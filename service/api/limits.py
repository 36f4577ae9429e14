"""Request limits checked before a body is read: its size (413) and its content type (415).

A pure ASGI middleware, so that an oversized body is refused from its ``Content-Length``
before any of it is read, and a streamed one as soon as it passes the limit; nothing is
parsed, stored or logged from it. A request with a body must say it is JSON or YAML: a
browser's cross-site form post (``application/x-www-form-urlencoded``, ``multipart``,
``text/plain``) is refused whatever it targets.
"""

from __future__ import annotations

import json
from typing import Any

from service.api.errors import error_body

ACCEPTED_TYPES = frozenset(
    {"application/json", "application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml"}
)


class BodyTooLarge(Exception):
    """Raised inside the app's ``receive`` when a streamed body passes the limit."""


class RequestLimits:
    """Refuse bodies over ``max_body_bytes`` (413) and of other types than JSON/YAML (415)."""

    def __init__(self, app: Any, max_body_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS", "DELETE"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        length = headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > self.max_body_bytes:
            await _refuse(send, 413, "too_large", self._too_large(int(length)))
            return
        has_body = (length is not None and length != "0") or "transfer-encoding" in headers
        kind = headers.get("content-type", "").split(";")[0].strip().lower()
        if has_body and kind not in ACCEPTED_TYPES:
            await _refuse(
                send,
                415,
                "unsupported_media_type",
                f"unsupported Content-Type {kind or '(none)'!r}: expected application/json "
                "or application/yaml",
                [("headers.content-type", "expected application/json or application/yaml")],
            )
            return
        seen = 0

        async def counted() -> dict:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_body_bytes:
                    raise BodyTooLarge
            return message

        started = False

        async def tracked(message: dict) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, counted, tracked)
        except BodyTooLarge:
            if not started:
                await _refuse(send, 413, "too_large", self._too_large(seen))

    def _too_large(self, size: int) -> str:
        return f"request body of {size} bytes or more is over the {self.max_body_bytes} limit"


async def _refuse(
    send: Any, status: int, kind: str, message: str, problems: list[tuple[str, str]] = ()
) -> None:
    body = json.dumps(error_body(kind, message, problems)).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
