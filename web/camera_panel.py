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

from web.panels import ConsoleSettings

log = logging.getLogger(__name__)

STATE_TEXT = {"tracked": "🟢 tracking", "no_hand": "⚪ no hand in view", "low_confidence": "🟡 low confidence",
              "wrong_hand": "🟠 wrong hand", "error": "🔴 error", "finished": "⚪ end of video"}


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
        self.shown_state = ""
        gui = server.gui
        s = settings()
        with gui.add_folder("Camera"):
            self.clutch = gui.add_button("", hint="Engaged: the wrist drives the arm. Out: the arm holds while you "
                                                  "reposition; back in, it continues from where it held")
            self.fingers = gui.add_button("", hint="Paused: the hand holds its targets; the wrist still drives")
            self.image = gui.add_image(np.zeros((120, 160, 3), dtype=np.uint8), label="camera", format="jpeg")
            self.state = gui.add_markdown("*no camera input*")
            self.device = gui.add_number("Camera index", s.camera_device, min=0, max=63, step=1)
            self.video = gui.add_text("Video file", s.camera_video, hint="a video path instead of the camera")
            self.mirror = gui.add_checkbox("Mirror (left hand)", s.camera_mirror,
                                           hint="Drive the right robot hand with your left hand")
            self.use = gui.add_button("Use this camera / video")
        self.clutch.on_click(lambda _e: self._edit(clutch_engaged=not self._settings().clutch_engaged))
        self.fingers.on_click(lambda _e: self._edit(fingers_paused=not self._settings().fingers_paused))
        self.use.on_click(lambda _e: self._edit(
            input_source="camera", camera_device=int(round(float(self.device.value))),
            camera_video=str(self.video.value).strip(), camera_mirror=bool(self.mirror.value)))
        self.show_settings(s)

    def show_settings(self, s: ConsoleSettings) -> None:
        """The buttons' labels say what the operator's switches are now."""
        self.clutch.label = "CLUTCH: engaged (click to hold the arm)" if s.clutch_engaged else \
            "CLUTCH: out, arm held (click to engage)"
        self.clutch.color = "green" if s.clutch_engaged else "orange"
        self.fingers.label = "Pause fingers" if not s.fingers_paused else "Fingers paused (click to follow)"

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
