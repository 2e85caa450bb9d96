"""An access token in front of the app when it is reachable from the network.

viser has no authentication, so when the app binds anything but loopback, viser itself binds
127.0.0.1 on a private port and this gate listens on the public address: every HTTP request
and the websocket must carry the token, either as `?token=...` (the URL printed at start; the
gate then sets an HttpOnly cookie and redirects to the same page without it) or as that
cookie. Requests without it get 403 and never reach the app.
"""

from __future__ import annotations

import asyncio
import hmac
import http
import http.client
import ipaddress
import secrets
import threading
from http.cookies import SimpleCookie
from urllib.parse import parse_qsl, urlencode, urlsplit

COOKIE = "ventura_token"

HOP_BY_HOP = {"connection", "keep-alive", "proxy-authenticate", "proxy-authorization", "te",
              "trailers", "transfer-encoding", "upgrade", "content-length"}


def new_token() -> str:
    return secrets.token_urlsafe(24)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class AccessGate:
    """Serve `host:port`, forwarding authorised traffic to the app on 127.0.0.1:`upstream`."""

    def __init__(self, host: str, port: int, upstream_port: int, token: str):
        self.host, self.port, self.upstream_port, self.token = host, port, upstream_port, token
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True, name="access-gate")
        self._thread.start()
        self._ready.wait(10)
        if self._error is not None:
            raise self._error

    # -- authorisation ---------------------------------------------------------------------------
    def _token_of(self, request) -> tuple[str | None, bool]:
        """(token presented, came in the URL)."""
        query = dict(parse_qsl(urlsplit(request.path).query))
        if "token" in query:
            return query["token"], True
        cookie = SimpleCookie(request.headers.get("Cookie", ""))
        return (cookie[COOKIE].value if COOKIE in cookie else None), False

    def _authorised(self, token: str | None) -> bool:
        return token is not None and hmac.compare_digest(token.encode(), self.token.encode())

    # -- serving ---------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # reported to the constructor
            self._error = exc
            self._ready.set()

    async def _serve(self) -> None:
        from websockets.asyncio.server import serve

        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with serve(self._pipe, self.host, self.port, process_request=self._gate,
                         max_size=None, compression=None,
                         select_subprotocol=lambda _conn, offered: next(
                             (p for p in offered if p.startswith("viser-v")), None)) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    async def _gate(self, connection, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        token, in_url = self._token_of(request)
        if not self._authorised(token):
            body = (b"ventura-viz: this app needs its access token. Open the URL with "
                    b"?token=... that the app printed when it started.\n")
            return Response(http.HTTPStatus.FORBIDDEN, "Forbidden",
                            Headers({"Content-Type": "text/plain; charset=utf-8",
                                     "Content-Length": str(len(body))}), body)
        upgrade = request.headers.get("Upgrade", "").lower() == "websocket"
        if in_url and not upgrade:  # set the cookie, drop the token from the address bar
            parts = urlsplit(request.path)
            rest = urlencode([(k, v) for k, v in parse_qsl(parts.query) if k != "token"])
            location = parts.path + (f"?{rest}" if rest else "")
            return Response(http.HTTPStatus.FOUND, "Found", Headers({
                "Location": location or "/", "Content-Length": "0",
                "Set-Cookie": f"{COOKIE}={self.token}; HttpOnly; SameSite=Strict; Path=/"}), b"")
        if upgrade:
            return None  # the websocket: `_pipe` forwards it
        return await asyncio.to_thread(self._forward_http, request)

    def _forward_http(self, request):
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        conn = http.client.HTTPConnection("127.0.0.1", self.upstream_port, timeout=30)
        try:
            headers = {k: v for k, v in request.headers.raw_items()
                       if k.lower() not in HOP_BY_HOP and k.lower() != "cookie"}
            conn.request("GET", request.path, headers=headers)
            resp = conn.getresponse()
            body = resp.read()
            out = Headers([(k, v) for k, v in resp.getheaders() if k.lower() not in HOP_BY_HOP])
            out["Content-Length"] = str(len(body))
            return Response(resp.status, resp.reason, out, body)
        finally:
            conn.close()

    async def _pipe(self, client) -> None:
        from websockets.asyncio.client import connect

        path = urlsplit(client.request.path).path or "/"
        protocols = [client.subprotocol] if client.subprotocol else None
        async with connect(f"ws://127.0.0.1:{self.upstream_port}{path}", max_size=None,
                           compression=None, subprotocols=protocols) as upstream:

            async def copy(src, dst) -> None:
                async for message in src:
                    await dst.send(message)

            tasks = [asyncio.create_task(copy(client, upstream)),
                     asyncio.create_task(copy(upstream, client))]
            _done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in pending:
                t.cancel()

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(timeout=5)
