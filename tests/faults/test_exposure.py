"""Exposure (issue 16, items 11 and 13): the console's websocket refuses a foreign Origin (a web page the operator
happens to open), a foreign Host (DNS rebinding) and, with a token, anyone without it; it refuses to bind beyond
loopback without a token; the recordings picker lists only what replay would open."""
from __future__ import annotations

import http.client
import http.server
import shutil
import threading
from pathlib import Path
from urllib.parse import urlsplit

import pytest
import viser
import websockets.exceptions
from websockets.sync.client import connect

from helpers import wait_for
from node_process import REPO
from teleop_app.bus import Bus, find_free_base_port
from teleop_app.glove.replay import ReplaySource
from teleop_app.nodes.console import ConsoleNode, ConsoleNodeConfig, list_recordings
from teleop_app.recording import UnsafePathError
from teleop_app.topology import NODE_TABLE, TopologyConfig
from web.access import AccessPolicy

SUBPROTOCOL = f"viser-v{viser.__version__}"
CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="module")
def consoles(tmp_path_factory):
    """Two console nodes on one bus: no token (loopback default) and access_token=on."""
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    bus = Bus(topo.bus_for("console"), node="console")
    common = dict(port=0, state_file="", adopt_wait_s=0.1, study="", render_hz=10.0)
    plain = ConsoleNode(ConsoleNodeConfig(**common), bus)
    token_file = tmp_path_factory.mktemp("tok") / "console_token"
    guarded = ConsoleNode(ConsoleNodeConfig(access_token="on", token_file=str(token_file), **common), bus)
    yield plain, guarded, token_file
    for node in (plain, guarded):
        node.close()
    bus.close()


def _ws(url: str, **kw):
    parts = urlsplit(url)
    return connect(f"ws://{parts.netloc}/", subprotocols=[SUBPROTOCOL], open_timeout=10, **kw)


def _refused(url: str, **kw) -> int:
    with pytest.raises(websockets.exceptions.InvalidStatus) as err:
        with _ws(url, **kw):
            pass
    return err.value.response.status_code


def _get(url: str, path: str, headers: dict | None = None) -> http.client.HTTPResponse:
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=10)
    conn.request("GET", path, headers=headers or {})
    resp = conn.getresponse()
    resp.read()
    conn.close()
    return resp


@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1:1", "file://"])
def test_websocket_from_a_foreign_origin_is_refused(consoles, origin):
    plain, _, _ = consoles
    # Refused in the handshake: the client never gets a byte of the scene nor a chance to send a message.
    assert _refused(plain.url, origin=origin) == 403


def test_websocket_from_the_page_origin_connects(consoles):
    plain, _, _ = consoles
    netloc = urlsplit(plain.url).netloc
    with _ws(plain.url, origin=f"http://{netloc}") as ws:
        assert ws.recv(timeout=10)  # accepted: the scene starts streaming
    # localhost is the same machine: a page opened as http://localhost:PORT works too.
    port = urlsplit(plain.url).port
    with connect(f"ws://localhost:{port}/", subprotocols=[SUBPROTOCOL], origin=f"http://localhost:{port}") as ws:
        ws.recv(timeout=10)


def test_dns_rebinding_host_is_refused(consoles):
    plain, _, _ = consoles
    port = urlsplit(plain.url).port
    assert _get(plain.url, "/", {"Host": f"evil.example:{port}"}).status == 403
    assert _get(plain.url, "/").status == 200


def test_token_is_required_and_set_as_a_cookie(consoles):
    _, guarded, token_file = consoles
    token = token_file.read_text().strip()
    assert token and f"?token={token}" in guarded.url
    assert (token_file.stat().st_mode & 0o777) == 0o600
    netloc = urlsplit(guarded.url).netloc
    origin = f"http://{netloc}"
    assert _get(guarded.url, "/").status == 403
    assert _get(guarded.url, "/?token=wrong").status == 403
    ok = _get(guarded.url, f"/?token={token}")
    assert ok.status == 200
    cookie = ok.getheader("Set-Cookie")
    assert cookie and token in cookie and "HttpOnly" in cookie
    # The page's own websocket: same origin, the cookie from the page load.
    assert _refused(guarded.url, origin=origin) == 403
    with _ws(guarded.url, origin=origin, additional_headers={"Cookie": cookie.split(";")[0]}) as ws:
        ws.recv(timeout=10)
    # The token does not make a foreign origin acceptable.
    assert _refused(guarded.url, origin="http://evil.example", additional_headers={"Cookie": cookie.split(";")[0]}) == 403


def test_refuses_to_bind_beyond_loopback_without_a_token():
    with pytest.raises(ValueError, match="token"):
        AccessPolicy("0.0.0.0", token=None)
    AccessPolicy("0.0.0.0", token="t")  # with one it may
    cfg = ConsoleNodeConfig(host="0.0.0.0", access_token="off", port=0, state_file="", study="")
    bus = Bus(TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE))).bus_for("console"), node="console")
    try:
        with pytest.raises(ValueError, match="token"):
            ConsoleNode(cfg, bus)
    finally:
        bus.close()


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is not installed (make browser-deps)")
def test_a_foreign_web_page_in_the_browser_cannot_open_the_console_websocket(consoles):
    """The attack as it happens: the operator's browser opens some other page, whose script dials the console."""
    sync_api = pytest.importorskip("playwright.sync_api")
    plain, guarded, _ = consoles
    console_port = urlsplit(plain.url).port
    page_html = f"""<html><body><script>
      window.result = "pending";
      const ws = new WebSocket("ws://127.0.0.1:{console_port}/", "{SUBPROTOCOL}");
      ws.onopen = () => {{ window.result = "open"; }};
      ws.onerror = () => {{ window.result = "refused"; }};
    </script></body></html>""".encode()

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - http.server's name
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(page_html)

        def log_message(self, *args):
            pass

    evil = http.server.HTTPServer(("127.0.0.1", 0), Page)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                                         args=["--no-sandbox", "--disable-gpu", "--no-first-run"])
            try:
                page = browser.new_page()
                page.goto(f"http://127.0.0.1:{evil.server_address[1]}/")
                page.wait_for_function("window.result !== 'pending'", timeout=15000)
                assert page.evaluate("window.result") == "refused"
                # The console's own page, opened with its token URL, connects (the cookie reaches the websocket).
                n = guarded.app.clients
                own = browser.new_page()
                own.goto(guarded.url)
                assert wait_for(lambda: guarded.app.clients > n, 30.0), "the console's own page did not connect"
            finally:
                browser.close()
    finally:
        evil.shutdown()


def test_picker_lists_only_what_replay_opens(tmp_path):
    root, outside = tmp_path / "recordings", tmp_path / "elsewhere"
    root.mkdir()
    outside.mkdir()
    sample = REPO / "recordings" / "pinch_regrasp.dgrec"
    shutil.copy(sample, root / "good.dgrec")
    shutil.copy(sample, outside / "secret.dgrec")
    (root / "escape.dgrec").symlink_to(outside / "secret.dgrec")  # a link pointing out of the folder
    (root / "inside_link.dgrec").symlink_to(root / "good.dgrec")  # a link that stays inside is fine
    (root / "linked_dir").symlink_to(outside, target_is_directory=True)
    names = {e.name for e in list_recordings(root)}
    assert names == {"good.dgrec", "inside_link.dgrec"}
    with pytest.raises(UnsafePathError):
        ReplaySource.from_file("escape.dgrec", root)
    for name in names:  # and everything listed does open
        ReplaySource.from_file(name, root)
