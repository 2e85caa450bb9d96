"""An access token for the app when it is reachable from the network.

viser has no authentication. When the app binds anything but loopback, every HTTP request and
the websocket of viser's own server must carry the token: as `?token=...` (the URL printed at
start; the answer sets an HttpOnly cookie and redirects to the same page without it) or as that
cookie. Anything else gets 403 and never reaches the app. There is no second, open port: the
check runs inside viser's server (`gated`), which serves HTTP and the websocket on one port
through the `websockets` library's `process_request` hook.
"""

from __future__ import annotations

import contextlib
import hmac
import http
import ipaddress
import secrets
from http.cookies import SimpleCookie
from typing import Iterator
from urllib.parse import parse_qsl, urlencode, urlsplit

COOKIE = "ventura_token"
FORBIDDEN = (b"ventura-viz: this app needs its access token. Open the URL with ?token=... that "
             b"the app printed when it started.\n")


def new_token() -> str:
    return secrets.token_urlsafe(24)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def token_of(request) -> tuple[str | None, bool]:
    """(token the request presents, whether it came in the URL)."""
    query = dict(parse_qsl(urlsplit(request.path).query))
    if "token" in query:
        return query["token"], True
    cookie = SimpleCookie(request.headers.get("Cookie", ""))
    return (cookie[COOKIE].value if COOKIE in cookie else None), False


def check(request, token: str):
    """None to let the request through; otherwise the response to send instead (403, or the
    redirect that moves a correct URL token into the cookie)."""
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    given, in_url = token_of(request)
    if given is None or not hmac.compare_digest(given.encode(), token.encode()):
        return Response(http.HTTPStatus.FORBIDDEN, "Forbidden",
                        Headers({"Content-Type": "text/plain; charset=utf-8",
                                 "Content-Length": str(len(FORBIDDEN))}), FORBIDDEN)
    upgrade = request.headers.get("Upgrade", "").lower() == "websocket"
    if in_url and not upgrade:
        parts = urlsplit(request.path)
        rest = urlencode([(k, v) for k, v in parse_qsl(parts.query) if k != "token"])
        return Response(http.HTTPStatus.FOUND, "Found", Headers({
            "Location": (parts.path or "/") + (f"?{rest}" if rest else ""),
            "Content-Length": "0",
            "Set-Cookie": f"{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/"}), b"")
    return None


@contextlib.contextmanager
def gated(token: str) -> Iterator[None]:
    """While a `viser.ViserServer` is constructed inside this block, the websocket server it
    starts checks `token` before viser sees any request. (viser calls
    `websockets.asyncio.server.serve` from its server thread and the constructor waits until
    that server runs, so the wrapper is in place exactly for it.)"""
    import websockets.asyncio.server as ws_server

    original = ws_server.serve

    def serve(handler, *args, process_request=None, **kwargs):
        def gate(connection, request):
            verdict = check(request, token)
            if verdict is not None:
                return verdict
            return process_request(connection, request) if process_request else None

        return original(handler, *args, process_request=gate, **kwargs)

    ws_server.serve = serve
    try:
        yield
    finally:
        ws_server.serve = original
