"""Exposure (issue 16 items 11-13): the console's websocket and pages refuse foreign origins, hosts and tokenless
requests, and it will not bind beyond loopback without a token; a stranger's glove frames never drive the hand; the
recordings picker lists exactly what replay opens."""
from __future__ import annotations

import http.client
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import websockets.exceptions
from websockets.sync.client import connect

from teleop_app.benchmarks.faults.report import elapsed_ms, fault_result
from teleop_app.benchmarks.faults.rig import COUNTER_PROMISE_MS, GLOVE_RATE_HZ, HealthLog, ProcessRig, Rig, node_command
from teleop_app.bus import Bus, find_free_base_port, keys
from teleop_app.glove.replay import ReplaySource
from teleop_app.glove.scripts import named_script
from teleop_app.glove.synthetic import SyntheticGloveConfig, SyntheticSource
from teleop_app.launcher import NodeSpec
from teleop_app.nodes.lifecycle import Pacer
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT
from teleop_app.topology import NODE_TABLE, TopologyConfig


def fault_console_exposure(root: str) -> list[dict[str, Any]]:
    """A console process (access_token=on) under the Launcher: its websocket refuses foreign Origins (also with the
    token), a request without the token and a foreign Host; the page's own origin with the token connects. A console
    asked to bind beyond loopback without a token refuses to start."""
    import viser  # deferred: the console's library (about 1 s to import) serves this fault only

    port = find_free_base_port(1)
    token_file = Path(root) / "console_token"
    rig = ProcessRig([NodeSpec("console", [f"port={port}", "access_token=on", f"token_file={token_file}",
                                           f"state_file={Path(root) / 'console_settings.json'}", "study=",
                                           "adopt_wait_s=0"])])
    sub = f"viser-v{viser.__version__}"
    netloc = f"127.0.0.1:{port}"

    def get(path: str, headers: dict | None = None) -> tuple[int, str]:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        try:
            conn.request("GET", path, headers=headers or {})
            resp = conn.getresponse()
            resp.read()
            return resp.status, resp.getheader("Set-Cookie") or ""
        finally:
            conn.close()

    def dial(origin: str, cookie: str = "") -> tuple[str, float]:
        """'open' or the refusal's HTTP status, and the handshake's time in ms."""
        t0 = time.monotonic()
        try:
            with connect(f"ws://{netloc}/", subprotocols=[sub], open_timeout=10, origin=origin,
                         additional_headers={"Cookie": cookie} if cookie else None) as ws:
                ws.recv(timeout=10)
                return "open", (time.monotonic() - t0) * 1e3
        except websockets.exceptions.InvalidStatus as exc:
            return str(exc.response.status_code), (time.monotonic() - t0) * 1e3

    try:
        deadline = time.monotonic() + 90.0
        up = False
        while not up and time.monotonic() < deadline:
            try:
                up = token_file.exists() and get("/")[0] in (200, 403)
            except OSError:
                time.sleep(0.2)
        if not up:
            return [fault_result(11, "console_origin_and_token", "the console refuses foreign origins and tokenless "
                                 "requests", False, error="the console process did not serve")]
        token = token_file.read_text().strip()
        status_no_token, _ = get("/")
        status_token, cookie = get(f"/?token={token}")
        cookie = cookie.split(";")[0]
        status_rebind, _ = get(f"/?token={token}", {"Host": f"evil.example:{port}"})
        dials = {o: dial(o, cookie) for o in ("http://evil.example", "null")}
        no_cookie, _ = dial(f"http://{netloc}")
        own, own_ms = dial(f"http://{netloc}", cookie)
    finally:
        rig.close()
    refused_ms = max(ms for _, ms in dials.values())
    held = status_no_token == 403 and status_token == 200 and status_rebind == 403 and no_cookie == "403" \
        and all(s == "403" for s, _ in dials.values()) and own == "open"
    results = [fault_result(11, "console_origin_and_token", "the websocket refuses foreign Origins (with the token too) "
                            "and tokenless dials; pages need the token; a foreign Host is refused; the page's own origin "
                            "with the token connects", held, refused_ms,
                            foreign_origins={o: s for o, (s, _) in dials.items()}, page_without_token=status_no_token,
                            page_with_token=status_token, foreign_host=status_rebind, own_origin_without_token=no_cookie,
                            own_origin_with_token=own, own_connect_ms=round(own_ms, 1))]
    # Binding beyond loopback without a token: the console process refuses to start, saying why.
    topo = TopologyConfig(base_port=find_free_base_port(len(NODE_TABLE)))
    cmd = node_command("console", topo.base_port, ["host=0.0.0.0", "access_token=off", "port=0",
                                                  f"state_file={Path(root) / 'open_settings.json'}", "study="],
                       log_level="WARNING")
    t0 = time.monotonic()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        rc, out = proc.returncode, proc.stdout + proc.stderr
    except subprocess.TimeoutExpired:
        rc, out = None, "still running after 120 s"
    results.append(fault_result(11, "console_refuses_open_bind_without_token", "a console bound beyond loopback without "
                                "a token refuses to start", rc not in (None, 0) and "token" in out.lower(),
                                elapsed_ms(time.monotonic(), t0), rc=rc))
    return results


def fault_stranger_glove(rig: Rig, seconds: float = 2.0) -> dict[str, Any]:
    """A stranger on the bus sends glove frames (the glove's own source name, higher seqs, later stamps) while the
    glove runs: no command is retargeted from them, and the retargeter counts every one as refused (another
    session's, or stale by its stamp)."""

    def refused(beat: dict[str, Any]) -> int:
        return int(((beat.get("counters") or {}).get(keys.GLOVE_FRAME) or {}).get("rejected_total", 0))

    health = HealthLog(rig.bus, "retargeter")
    stranger = Bus(rig.topo.bus_joining(), node="stranger")
    try:
        rig.console("console").send(estop=False, assist=False)
        rig.glove.resume()
        rig.wait_following()
        pub = stranger.publisher(keys.GLOVE_FRAME)
        pub.wait_matched(5.0)
        health.wait(lambda b: True, 0.0, 5.0)
        base = refused(health.latest())
        fake = SyntheticSource(named_script("power_grasp", loop=True),
                               SyntheticGloveConfig(rate_hz=GLOVE_RATE_HZ, source="bench:faults"))
        t0 = time.monotonic()
        sent, pacer = 0, Pacer(GLOVE_RATE_HZ)
        while time.monotonic() < t0 + seconds:
            pub.put(fake.sample(sent / GLOVE_RATE_HZ, seq=10**9 + sent, t_s=time.time() + 0.001).to_message())
            sent += 1
            time.sleep(pacer.delay())
        counted = health.wait(lambda b: refused(b) > base, t0, 3.0)
        all_counted = health.wait(lambda b: refused(b) >= base + sent, t0, 3.0)
        n_counted = refused(health.latest()) - base
        reasons = (health.latest().get("counters") or {}).get(keys.GLOVE_FRAME, {}).get("rejected", {})
        commands = [m for _, m in rig.log.since(t0, commands=True)]
        pub.close()
    finally:
        stranger.close()
        health.close()
    from_stranger = sum(int(m["glove_seq"]) >= 10**9 for m in commands)
    reaction = elapsed_ms(counted, t0)
    return fault_result(12, "stranger_glove_frames", "a stranger's glove frames never drive the hand and are counted; the "
                        "glove keeps driving it", bool(reaction is not None and reaction <= COUNTER_PROMISE_MS
                                                       and all_counted and from_stranger == 0
                                                       and len(commands) > seconds * 10), reaction,
                        frames_sent=sent, commands_from_stranger=from_stranger, commands_from_glove=len(commands) - from_stranger,
                        counted=n_counted, counted_all=all_counted is not None, refused_by_reason=reasons)


def fault_picker_symlinks(root: str) -> dict[str, Any]:
    """The console's recordings picker on a folder with a symlink that escapes it: it lists exactly what replay
    opens."""
    from teleop_app.nodes.console import list_recordings  # deferred: the console node pulls in viser (about 1 s)

    folder, outside = Path(root) / "recordings", Path(root) / "elsewhere"
    folder.mkdir()
    outside.mkdir()
    sample = next(iter(sorted(DEFAULT_RECORDINGS_ROOT.glob("*.dgrec"))))
    shutil.copy(sample, folder / "good.dgrec")
    shutil.copy(sample, outside / "secret.dgrec")
    (folder / "escape.dgrec").symlink_to(outside / "secret.dgrec")
    (folder / "inside_link.dgrec").symlink_to(folder / "good.dgrec")
    (folder / "linked_dir").symlink_to(outside, target_is_directory=True)
    listed = sorted(e.name for e in list_recordings(folder))
    opens = []
    for name in ("good.dgrec", "inside_link.dgrec", "escape.dgrec", "linked_dir/secret.dgrec"):
        try:
            ReplaySource.from_file(name, folder)
            opens.append(name)
        except Exception:  # noqa: BLE001 - any refusal counts as "replay does not open it"
            pass
    return fault_result(13, "picker_symlinks", "the picker lists exactly what replay opens (no link out of recordings/)",
                        listed == sorted(opens), None, listed=listed, replay_opens=sorted(opens))
