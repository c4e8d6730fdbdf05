"""The console's camera panel: the live picture with its landmarks, the tracking state and rate, the choice of
camera or video, and the clutch and finger-pause buttons. It edits ConsoleSettings through a callback."""
from __future__ import annotations

import io
import logging
import threading
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import viser

from web.settings import ConsoleSettings
from web.viser_private import run_javascript

log = logging.getLogger(__name__)

CLUTCH_KEY, FINGERS_KEY = "c", "f"
# Keyboard shortcuts: viser has no key events for the server, so the page gets a small listener that clicks the
# button (the same path as a mouse click). Keys typed into a text field are left alone.
_KEYS_JS = """
if (!window.__dexgenCameraKeys) {
  window.__dexgenCameraKeys = true;
  const click = (prefix) => {
    const b = Array.from(document.querySelectorAll("button")).find((el) => el.innerText.trim().startsWith(prefix));
    if (b) b.click();
  };
  window.addEventListener("keydown", (e) => {
    const t = e.target;
    if (e.repeat || e.ctrlKey || e.metaKey || e.altKey) return;
    if (t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.isContentEditable)) return;
    const k = e.key.toLowerCase();
    if (k === "%CLUTCH%") click("CLUTCH");
    else if (k === "%FINGERS%") click("FINGERS");
  });
}
""".replace("%CLUTCH%", CLUTCH_KEY).replace("%FINGERS%", FINGERS_KEY)

STATE_TEXT = {"tracked": "🟢 tracking", "no_hand": "⚪ no hand in view", "low_confidence": "🟡 low confidence",
              "wrong_hand": "🟠 wrong hand", "error": "🔴 error", "finished": "⚪ end of video"}


def _install_keys(server: viser.ViserServer) -> None:
    """Send the key listener to every page (kept in the scene state, so tabs opened later get it too)."""
    run_javascript(server, _KEYS_JS)


def decode_jpeg(data: bytes) -> np.ndarray:
    """RGB array of a JPEG (Pillow comes with matplotlib: the console needs no OpenCV)."""
    from PIL import Image

    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"))


class CameraPanel:
    """A "Camera" folder: picture, state line, source choice, clutch. `update` shows the newest camera_view."""

    def __init__(self, server: viser.ViserServer, settings: Callable[[], ConsoleSettings],
                 edit: Callable[..., None]) -> None:
        self._settings = settings
        self._edit = edit
        self._lock = threading.Lock()
        self._shown_seq: int | None = None
        self._shown_switches: tuple[bool, bool] | None = None
        self.shown_state = ""
        gui = server.gui
        s = settings()
        with gui.add_folder("Camera"):
            self.clutch = gui.add_button("", hint=f"Key {CLUTCH_KEY.upper()}. Engaged: the wrist drives the arm. "
                                                  "Out: the arm holds while you reposition; back in, it continues "
                                                  "from where it held")
            self.fingers = gui.add_button("", hint=f"Key {FINGERS_KEY.upper()}. Paused: the hand holds its targets; "
                                                   "the wrist still drives")
            self.image = gui.add_image(np.zeros((120, 160, 3), dtype=np.uint8), label="camera", format="jpeg")
            self.state = gui.add_markdown("*no camera input*")
            self.device = gui.add_number("Camera index", s.camera_device, min=0, max=63, step=1)
            self.video = gui.add_text("Video file", s.camera_video, hint="a video path instead of the camera")
            self.mirror = gui.add_checkbox("Mirror (left hand)", s.camera_mirror,
                                           hint="Drive the right robot hand with your left hand")
            self.use = gui.add_button("Use this camera / video")
        # client_id: the tab clicked; the edit is refused unless that tab holds control (web.control).
        self.clutch.on_click(lambda e: self._edit(client_id=e.client_id,
                                                  clutch_engaged=not self._settings().clutch_engaged))
        self.fingers.on_click(lambda e: self._edit(client_id=e.client_id,
                                                   fingers_paused=not self._settings().fingers_paused))
        self.use.on_click(lambda e: self._edit(
            client_id=e.client_id,
            input_source="camera", camera_device=int(round(float(self.device.value))),
            camera_video=str(self.video.value).strip(), camera_mirror=bool(self.mirror.value)))
        self.show_settings(s)
        _install_keys(server)

    def show_settings(self, s: ConsoleSettings) -> None:
        """The buttons' labels say what the operator's switches are now."""
        switches = (s.clutch_engaged, s.fingers_paused)
        if switches == self._shown_switches:  # called every frame: send the page only what changed
            return
        self._shown_switches = switches
        key, fkey = CLUTCH_KEY.upper(), FINGERS_KEY.upper()
        self.clutch.label = (f"CLUTCH: engaged ({key} to hold the arm)" if s.clutch_engaged
                             else f"CLUTCH: out, arm held ({key} to engage)")
        self.clutch.color = "green" if s.clutch_engaged else "orange"
        self.fingers.label = (f"FINGERS: following ({fkey} to pause)" if not s.fingers_paused
                              else f"FINGERS: paused ({fkey} to follow)")

    def update(self, view: Mapping[str, Any] | None, settings: ConsoleSettings) -> None:
        """Show a fresh camera_view message (None: the camera input is silent or not in use)."""
        self.show_settings(settings)
        with self._lock:
            if view is None:
                if self.shown_state != "none":
                    self.state.content = ("*no camera input*" if settings.input_source != "camera"
                                          else "🔴 no picture from the input node")
                    self.shown_state = "none"
                return
            seq = int(view["seq"])
            if seq == self._shown_seq:
                return
            self._shown_seq = seq
            state = str(view["state"])
            self.state.content = (f"**{STATE_TEXT.get(state, state)}** · {float(view['tracking_hz']):.0f} Hz  \n"
                                  f"{view['source']}: {view['status']}")
            self.shown_state = state
            image = view.get("image")
            if image is not None:
                try:
                    self.image.image = decode_jpeg(bytes(np.asarray(image["jpeg"], dtype=np.uint8)))
                except (OSError, ValueError, KeyError, TypeError) as exc:
                    log.warning("console: camera picture not shown: %s", exc)
