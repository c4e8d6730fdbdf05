"""Who may open the console: requests must name one of the console's own hosts, a websocket must come from the
page the console served (its Origin), and with an access token every request must carry it.

Why: the console drives a robot and has no login. Without these checks any web page the operator opens could
open a websocket to it (browsers let any page connect to ws://127.0.0.1), and a DNS-rebinding page could even
read it. The token works like Jupyter's: the URL printed at start carries `?token=...`; the first page load
sets it as a cookie, which the page's own websocket then sends.

Viser (1.1.1) has no hook for this, so the check is installed as the `process_request` of the websockets server
it starts (`guarded_viser_server`); that hook sees every HTTP request and every websocket upgrade before the
handshake, so a refused client gets a 403 and never a byte of the scene or a chance to send a message.
"""
from __future__ import annotations

import contextlib
import hmac
import ipaddress
import logging
import secrets
import socket
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from http import HTTPStatus
from http.cookies import SimpleCookie
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

log = logging.getLogger(__name__)

TOKEN_PARAM = "token"
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")


def is_loopback(host: str) -> bool:
    """Whether binding `host` serves this machine only ("" and 0.0.0.0 serve every interface)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    return secrets.token_urlsafe(24)


def load_or_create_token(path: str | Path) -> str:
    """The token saved at path (so a restarted console keeps the operator's tab working), or a new one saved
    there readable by this user only."""
    p = Path(path)
    try:
        saved = p.read_text().strip()
        if saved:
            return saved
    except OSError:
        pass
    token = new_token()
    p.parent.mkdir(parents=True, exist_ok=True)
    fd = p.open("w")
    try:
        p.chmod(0o600)
        fd.write(token)
    finally:
        fd.close()
    return token


def _split_host(netloc: str) -> str:
    """The host name of `host[:port]` / `[v6]:port`, lower case."""
    netloc = netloc.strip().lower()
    if netloc.startswith("["):
        return netloc[1:].split("]", 1)[0]
    return netloc.rsplit(":", 1)[0] if netloc.count(":") == 1 else netloc


@dataclass
class AccessPolicy:
    """What the console accepts: requests naming `hosts` (plus loopback), websockets from those origins, and the
    token when one is set."""

    bind_host: str
    token: str | None = None
    hosts: tuple[str, ...] = ()  # further names the console is reached by (a LAN name or address)
    _own_hosts: set[str] = field(default_factory=set, init=False, repr=False)

    def __post_init__(self) -> None:
        if not is_loopback(self.bind_host) and not self.token:
            raise ValueError(f"refusing to serve the console on {self.bind_host!r} (beyond this machine) without an "
                             "access token: set one, or bind 127.0.0.1")
        names = {*LOOPBACK_NAMES, *(h.lower() for h in self.hosts)}
        if self.bind_host and self.bind_host not in ("0.0.0.0", "::"):
            names.add(self.bind_host.lower().strip("[]"))
        if not is_loopback(self.bind_host):
            # Reached from the LAN: this machine's own names and addresses are its hosts too.
            with contextlib.suppress(OSError):
                hostname = socket.gethostname()
                names.update({hostname.lower(), socket.getfqdn().lower()})
                names.update(socket.gethostbyname_ex(hostname)[2])
        self._own_hosts = names

    @property
    def allowed_hosts(self) -> frozenset[str]:
        return frozenset(self._own_hosts)

    def refusal(self, path: str, headers) -> str | None:
        """Why a request (path with query, its headers) is refused, or None to serve it."""
        host_header = headers.get("Host", "")
        if _split_host(host_header) not in self._own_hosts:
            return f"unknown host {host_header[:80]!r}"
        if headers.get("Upgrade", "").lower() == "websocket":
            origin = headers.get("Origin")
            # No Origin: not a browser (browsers always send one on a websocket), so no page is behind it.
            if origin is not None:
                parts = urlsplit(origin)
                if parts.scheme not in ("http", "https") or parts.netloc.lower() != host_header.strip().lower():
                    return f"websocket from a foreign origin {origin[:80]!r}"
        if self.token and not self._has_token(path, headers):
            return "missing or wrong access token: open the console with the URL it printed (…/?token=…)"
        return None

    def cookie_name(self, headers) -> str:
        # Cookies are per host, not per port: a port in the name keeps two consoles on one machine apart.
        port = headers.get("Host", "").rsplit(":", 1)[-1] if ":" in headers.get("Host", "") else "80"
        return f"dexgen_console_token_{port}"

    def _query_token(self, path: str) -> str | None:
        values = parse_qs(urlsplit(path).query).get(TOKEN_PARAM)
        return values[0] if values else None

    def _has_token(self, path: str, headers) -> bool:
        assert self.token is not None
        candidates = [self._query_token(path)]
        cookie = SimpleCookie()
        with contextlib.suppress(Exception):
            cookie.load(headers.get("Cookie", ""))
        morsel = cookie.get(self.cookie_name(headers))
        candidates.append(morsel.value if morsel is not None else None)
        return any(c is not None and hmac.compare_digest(c.encode(), self.token.encode()) for c in candidates)

    def process_request(self, inner: Callable | None) -> Callable:
        """A websockets `process_request` that refuses by this policy, then serves with `inner` (viser's)."""

        def process_request(connection, request):
            reason = self.refusal(request.path, request.headers)
            if reason is not None:
                log.warning("console: refused %s %s: %s", "websocket" if request.headers.get("Upgrade") else "request",
                            request.path.split("?", 1)[0][:80], reason)
                return connection.respond(HTTPStatus.FORBIDDEN, f"Forbidden: {reason}\n")
            response = inner(connection, request) if inner is not None else None
            if response is not None and self.token and self._query_token(request.path) == self.token:
                # The page was opened with the token: remember it for the page's own websocket.
                response.headers["Set-Cookie"] = (f"{self.cookie_name(request.headers)}={self.token}; Path=/; "
                                                  "HttpOnly; SameSite=Strict")
            return response

        return process_request


_PATCH_LOCK = threading.Lock()


@contextlib.contextmanager
def guarded_viser_server(policy: AccessPolicy) -> Iterator[None]:
    """While a `viser.ViserServer` is constructed inside this block, its websockets server checks `policy`.

    Viser starts its server (websockets.asyncio.server.serve with its own `process_request`) before the
    constructor returns; this wraps that hook for the servers started meanwhile, one construction at a time.
    """
    import websockets.asyncio.server as ws_server

    with _PATCH_LOCK:
        original = ws_server.serve

        def serve(*args, process_request=None, **kwargs):
            return original(*args, process_request=policy.process_request(process_request), **kwargs)

        ws_server.serve = serve
        try:
            yield
        finally:
            ws_server.serve = original
