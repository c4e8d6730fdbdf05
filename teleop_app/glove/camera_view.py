"""The camera input as the console shows it: a small JPEG with the landmarks drawn, the tracking state and rate."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from teleop_app.glove.camera import CameraSource

# MediaPipe's 21-landmark hand skeleton (the bones between keypoints in MANO order).
HAND_BONES = ((0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (5, 9), (9, 10), (10, 11), (11, 12),
              (9, 13), (13, 14), (14, 15), (15, 16), (13, 17), (0, 17), (17, 18), (18, 19), (19, 20))
_COLOURS = {"right": (80, 220, 80), "left": (60, 160, 255)}  # BGR: the driving hand green when right, orange left


def render_jpeg(image: np.ndarray, hands_px: list[np.ndarray], labels: list[str], width: int = 320,
                quality: int = 70) -> tuple[bytes, int, int]:
    """`image` (BGR) scaled to `width` with each hand's skeleton drawn; returns (JPEG bytes, width, height)."""
    import cv2

    h, w = image.shape[:2]
    s = width / w
    out = cv2.resize(image, (width, max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    for px, label in zip(hands_px, labels):
        pts = np.round(np.asarray(px) * s).astype(int)
        colour = _COLOURS.get(label, (200, 200, 200))
        for a, b in HAND_BONES:
            cv2.line(out, tuple(pts[a]), tuple(pts[b]), colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(out, tuple(p), 2, (255, 255, 255), -1, cv2.LINE_AA)
    ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes(), out.shape[1], out.shape[0]


def view_message(source: CameraSource, now_s: float | None = None, width: int = 320) -> dict[str, Any]:
    """Fields of one camera_view message (bus.publisher(CAMERA_VIEW).publish(**fields) adds t_s and seq)."""
    now = time.monotonic() if now_s is None else now_s
    view = source.view()
    state = ("error" if source.error else "finished" if source.finished
             else view.outcome if view is not None else "no_hand")
    fields: dict[str, Any] = dict(source=source.cfg.describe(), state=state, status=source.status(now),
                                  tracking_hz=source.tracking_hz(now))
    if view is not None:
        jpeg, w, h = render_jpeg(view.image, view.hands_px, view.labels, width)
        fields["image"] = {"jpeg": np.frombuffer(jpeg, dtype=np.uint8), "width": w, "height": h}
    return fields
