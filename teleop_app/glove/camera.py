"""Camera glove source: MediaPipe Hands on a webcam or a video file, turned into ordinary glove frames.

A lost hand, a low-confidence one or a hand of the wrong side gives no frame (counted): the consumer sees a stale
glove and the robot holds. MediaPipe and OpenCV are imported here only, so the rest of the app runs without them.
"""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from teleop_app.glove.base import GloveSource
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.hand_pose import (
    WristPoseEstimator,
    WristSmoothingConfig,
    camera_position,
    focal_from_fov,
    keypoints_in_wrist_frame,
    palm_rotation,
)

log = logging.getLogger(__name__)

HANDS = ("right", "left")
TWO_HAND_SEARCH = ("wrong_hand", "always", "never")
MAX_SKIP = 4  # video frames dropped at most per tracked frame when tracking falls behind real time
OUTCOMES = ("tracked", "no_hand", "low_confidence", "wrong_hand")
INSTALL_HINT = "camera input needs mediapipe==0.10.14 and opencv-python-headless (`pip install -e '.[camera]'`)"


class CameraError(OSError):
    """The camera or video cannot be used (absent, unreadable, not a video); the message says which and why."""


@dataclasses.dataclass
class CameraConfig:
    """Where frames come from and how a hand becomes a glove frame."""

    device: int = 0  # camera index (/dev/videoN), used when `video` is empty
    video: str = ""  # a video file instead of a camera
    handedness: str = "right"  # the robot's hand: the operator's hand of this side drives it
    mirror: bool = False  # the operator drives with the other hand instead, its landmarks mirrored
    selfie_view: bool = False  # the device delivers a mirrored picture (a "selfie" preview): flip it back first
    width: int = 640  # frames are fitted into width x height (aspect kept, black borders) before tracking
    height: int = 480
    hfov_deg: float = 60.0  # horizontal field of view: the focal length used for the wrist's depth and position
    model_complexity: int = 0  # MediaPipe Hands landmark model: 0 (fast, the live default) or 1 (full)
    # Two-hand search: "always" tracks up to two hands every frame (MediaPipe then runs its palm detector on every
    # frame: ~2x the CPU); "wrong_hand" tracks one and looks for two only while the one it has is not the driving
    # hand, until the driving hand has been alone for `single_hand_frames`; "never" tracks one.
    two_hands: str = "wrong_hand"
    single_hand_frames: int = 30
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    min_confidence: float = 0.8  # handedness score below this: no frame (counted low_confidence)
    realtime: bool = True  # video: play at its own frame rate, skipping frames when tracking falls behind
    loop: bool = False  # video: start over at the end
    no_frames_timeout_s: float = 2.0  # an open device that delivers nothing for this long is reported
    smoothing: WristSmoothingConfig = dataclasses.field(default_factory=WristSmoothingConfig)

    def check(self) -> None:
        if self.handedness not in HANDS:
            raise ValueError(f"camera handedness must be one of {HANDS}, got {self.handedness!r}")
        if self.width < 64 or self.height < 64:
            raise ValueError(f"camera frame size {self.width}x{self.height} is too small")
        if self.model_complexity not in (0, 1):
            raise ValueError("camera model_complexity must be 0 or 1")
        if self.two_hands not in TWO_HAND_SEARCH:
            raise ValueError(f"camera two_hands must be one of {TWO_HAND_SEARCH}, got {self.two_hands!r}")

    @property
    def driving_hand(self) -> str:
        """The operator's hand that drives the robot: `handedness`, or the other one with `mirror`."""
        return _other(self.handedness) if self.mirror else self.handedness

    def describe(self) -> str:
        return f"video {Path(self.video).name}" if self.video else f"camera {self.device}"


def _other(hand: str) -> str:
    return "left" if hand == "right" else "right"


def _import_cv2():
    try:
        import cv2
    except ImportError as exc:
        raise CameraError(f"{INSTALL_HINT}: {exc}") from None
    return cv2


def fit_frame(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Scale `image` to fit width x height with its aspect kept, padded with black (a no-op at that size)."""
    cv2 = _import_cv2()
    h, w = image.shape[:2]
    if (w, h) == (width, height):
        return image
    s = min(width / w, height / h)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    img = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    top, left = (height - nh) // 2, (width - nw) // 2
    return cv2.copyMakeBorder(img, top, height - nh - top, left, width - nw - left, cv2.BORDER_CONSTANT, value=0)


class FrameReader:
    """Opens a camera or a video file and reads BGR frames fitted to the configured size."""

    def __init__(self, cfg: CameraConfig, capture_factory: Callable[[Any], Any] | None = None) -> None:
        cv2 = _import_cv2()
        self.cfg = cfg
        if cfg.video:
            path = Path(cfg.video)
            if not path.is_file():
                raise CameraError(f"video {cfg.video!r} not found")
            target: Any = str(path)
        else:
            target = int(cfg.device)
        self._cap = (capture_factory or cv2.VideoCapture)(target)
        if not self._cap.isOpened():
            self._cap.release()
            if cfg.video:
                raise CameraError(f"{cfg.video!r} is not a video OpenCV can read (unknown format or damaged)")
            raise CameraError(f"no camera at device {cfg.device} (nothing answers at /dev/video{cfg.device}); "
                              "choose another --device or a --video file")
        if not cfg.video:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
            self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest image, not one queued while we tracked
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if 1.0 <= fps <= 240.0 else 30.0  # webcams often report 0: assume the common 30
        n = float(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0) if cfg.video else 0.0
        self.frame_count = int(n) if n > 0 else 0
        self._cv2 = cv2
        if cfg.video:  # a file that opens but has no decodable frame is not a video either
            ok, _ = self._cap.read()
            if not ok:
                self._cap.release()
                raise CameraError(f"{cfg.video!r} opened but holds no readable video frame")
            self.rewind()

    def read(self) -> np.ndarray | None:
        ok, image = self._cap.read()
        if not ok or image is None:
            return None
        if self.cfg.selfie_view:
            image = self._cv2.flip(image, 1)
        return fit_frame(image, self.cfg.width, self.cfg.height)

    def skip(self) -> bool:
        """Drop one frame without decoding it (a video falling behind real time)."""
        return bool(self._cap.grab())

    def rewind(self) -> None:
        self._cap.set(self._cv2.CAP_PROP_POS_FRAMES, 0)

    def close(self) -> None:
        self._cap.release()


@dataclasses.dataclass
class TrackedHand:
    """The driving hand as the robot will see it (mirrored with `mirror`), camera axes."""

    handedness: str  # the operator's hand: "right" or "left"
    confidence: float  # MediaPipe's handedness score, 0..1
    world_m: np.ndarray  # (21, 3) metric landmarks, camera axes, origin near the hand's centre
    image_px: np.ndarray  # (21, 2) pixel positions (mirrored with the hand)
    mirrored: bool


@dataclasses.dataclass
class TrackResult:
    outcome: str  # one of OUTCOMES
    hand: TrackedHand | None
    hands_seen: int
    image_px: list[np.ndarray]  # every detected hand's landmarks in the image as shown (for drawing)
    labels: list[str]


class HandTracker:
    """MediaPipe Hands, with the choice of which hand drives the robot.

    MediaPipe labels handedness as if the picture were mirrored (a selfie view); FrameReader un-mirrors a selfie
    device, so every frame here is a plain camera view and a label names the opposite hand. With two-hand search
    "wrong_hand" (the default) a one-hand graph runs until it holds the wrong hand; a two-hand graph then runs
    until the driving hand has been alone for `single_hand_frames` (see CameraConfig.two_hands).
    """

    def __init__(self, cfg: CameraConfig) -> None:
        cfg.check()
        try:
            import mediapipe as mp
        except ImportError as exc:
            raise CameraError(f"{INSTALL_HINT}: {exc}") from None
        self._cv2 = _import_cv2()
        self.cfg = cfg

        def hands(n: int):
            return mp.solutions.hands.Hands(
                static_image_mode=False, max_num_hands=n, model_complexity=cfg.model_complexity,
                min_detection_confidence=cfg.min_detection_confidence,
                min_tracking_confidence=cfg.min_tracking_confidence)

        self._make = hands
        self._one = hands(1) if cfg.two_hands != "always" else None
        # The two-hand graph is built when first needed (building one takes a second or more).
        self._two = hands(2) if cfg.two_hands == "always" else None
        self.searching_two = cfg.two_hands == "always"
        self._alone = 0  # frames the two-hand graph saw the driving hand alone

    def _detect(self, rgb: np.ndarray, w: int, h: int) -> list[tuple[str, float, np.ndarray, np.ndarray]]:
        if self.searching_two and self._two is None:
            self._two = self._make(2)
        graph = self._two if self.searching_two else self._one
        res = graph.process(rgb)
        if not res.multi_hand_landmarks:
            return []
        out = []
        for lm, wl, cls in zip(res.multi_hand_landmarks, res.multi_hand_world_landmarks, res.multi_handedness):
            c = cls.classification[0]
            hand = "right" if c.label == "Left" else "left"  # plain (unmirrored) camera view: see the class doc
            px = np.array([[p.x * w, p.y * h] for p in lm.landmark])
            world = np.array([[p.x, p.y, p.z] for p in wl.landmark])
            out.append((hand, float(c.score), world, px))
        return out

    def process(self, bgr: np.ndarray) -> TrackResult:
        h, w = bgr.shape[:2]
        rgb = self._cv2.cvtColor(bgr, self._cv2.COLOR_BGR2RGB)
        want = self.cfg.driving_hand
        candidates = self._detect(rgb, w, h)
        if (not self.searching_two and self.cfg.two_hands == "wrong_hand" and candidates
                and all(c[0] != want for c in candidates)):
            self.searching_two, self._alone = True, 0  # holding the wrong hand: look for the other one too
            candidates = self._detect(rgb, w, h)
        elif self.searching_two and self.cfg.two_hands == "wrong_hand":
            alone = len(candidates) == 1 and candidates[0][0] == want
            self._alone = self._alone + 1 if alone else 0
            if self._alone >= self.cfg.single_hand_frames:
                self.searching_two = False
        if not candidates:
            return TrackResult("no_hand", None, 0, [], [])
        shown = [c[3] for c in candidates]
        labels = [c[0] for c in candidates]
        pick = next((c for c in candidates if c[0] == want), None)
        if pick is None:
            return TrackResult("wrong_hand", None, len(candidates), shown, labels)
        hand, score, world, px = pick
        if self.cfg.mirror:  # the mirror image of the other hand: x flips in the landmarks and in the picture
            world = world * np.array([-1.0, 1.0, 1.0])
            px = np.column_stack([w - px[:, 0], px[:, 1]])
        tracked = TrackedHand(hand, score, world, px, self.cfg.mirror)
        if score < self.cfg.min_confidence:
            return TrackResult("low_confidence", tracked, len(candidates), shown, labels)
        return TrackResult("tracked", tracked, len(candidates), shown, labels)

    def close(self) -> None:
        for graph in (self._one, self._two):
            if graph is not None:
                graph.close()


@dataclasses.dataclass
class CameraStats:
    """Per-frame outcomes; `two_hands` counts frames with more than one hand (the configured one was taken)."""

    captured: int = 0
    tracked: int = 0
    no_hand: int = 0
    low_confidence: int = 0
    wrong_hand: int = 0
    two_hands: int = 0
    read_failures: int = 0
    skipped: int = 0  # video frames dropped to keep up with real time
    track_ms_total: float = 0.0

    @property
    def tracked_fraction(self) -> float:
        return self.tracked / self.captured if self.captured else 0.0

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("track_ms_total")
        d["tracked_fraction"] = self.tracked_fraction
        return d


class HandFramer:
    """TrackResults to GloveFrames: wrist-frame keypoints, smoothed wrist pose, counters and one-time warnings."""

    def __init__(self, cfg: CameraConfig, source: str) -> None:
        self.cfg = cfg
        self.source = source
        self.stats = CameraStats()
        self._wrist = WristPoseEstimator(cfg.smoothing)
        self._focal = focal_from_fov(cfg.width, cfg.hfov_deg)
        self._centre = (cfg.width / 2.0, cfg.height / 2.0)
        self._warned: set[str] = set()

    def _warn_once(self, what: str, msg: str, *args: Any) -> None:
        if what not in self._warned:
            self._warned.add(what)
            log.warning(msg, *args)

    def frame(self, result: TrackResult, t_s: float, seq: int, track_ms: float = 0.0) -> GloveFrame | None:
        st = self.stats
        st.captured += 1
        st.track_ms_total += track_ms
        if result.hands_seen > 1:
            st.two_hands += 1
            self._warn_once("two", "camera: %d hands in view; following the %s hand, ignoring the other",
                            result.hands_seen, self.cfg.driving_hand)
        if result.outcome == "wrong_hand":
            st.wrong_hand += 1
            want = self.cfg.driving_hand
            hint = (f"show your {want} hand, or drop --mirror to drive with the {_other(want)} one" if self.cfg.mirror
                    else f"show your {want} hand, or pass --mirror to drive with the {_other(want)} one")
            self._warn_once("wrong", "camera: only a %s hand is in view and the %s hand drives: no frames (%s)",
                            _other(want), want, hint)
            return None
        if result.outcome == "no_hand":
            st.no_hand += 1
            return None
        hand = result.hand
        assert hand is not None
        if result.outcome == "low_confidence":
            st.low_confidence += 1
            return None
        if hand.mirrored:
            self._warn_once("mirror", "camera: the %s hand is mirrored onto the robot's %s hand (--mirror)",
                            hand.handedness, self.cfg.handedness)
        r = palm_rotation(hand.world_m)
        keypoints = keypoints_in_wrist_frame(hand.world_m, r)
        pos_cam = camera_position(hand.world_m, hand.image_px, self._focal, self._centre)
        wrist_pos, wrist_quat = self._wrist.update(t_s, pos_cam, r)
        st.tracked += 1
        return GloveFrame(t_s=t_s, seq=seq, source=self.source, keypoints=keypoints, wrist_pos=wrist_pos,
                          wrist_quat=wrist_quat, handedness=hand.handedness, confidence=hand.confidence)


def source_name(cfg: CameraConfig) -> str:
    return f"camera:video:{Path(cfg.video).name}" if cfg.video else f"camera:device{cfg.device}"


@dataclasses.dataclass
class VideoFrame:
    """One frame of a video tracked offline (`track_video`)."""

    index: int
    t_video_s: float
    image: np.ndarray
    result: TrackResult
    glove: GloveFrame | None
    track_ms: float


def track_video(cfg: CameraConfig, capture_factory: Callable[[Any], Any] | None = None
                ) -> tuple[FrameReader, HandFramer, Iterator[VideoFrame]]:
    """Every frame of `cfg.video` tracked as fast as it goes (no real-time pacing), stamped with video time."""
    if not cfg.video:
        raise ValueError("track_video needs a video file (CameraConfig.video)")
    reader = FrameReader(cfg, capture_factory)
    tracker = HandTracker(cfg)
    framer = HandFramer(cfg, source_name(cfg))

    def frames() -> Iterator[VideoFrame]:
        try:
            k = 0
            while True:
                image = reader.read()
                if image is None:
                    return
                t = k / reader.fps
                t0 = time.perf_counter()
                result = tracker.process(image)
                ms = (time.perf_counter() - t0) * 1e3
                glove = framer.frame(result, t, k, ms)
                yield VideoFrame(k, t, image, result, glove, ms)
                k += 1
        finally:
            tracker.close()
            reader.close()

    return reader, framer, frames()


@dataclasses.dataclass
class CameraView:
    """What the console shows: the newest image with its landmarks, the tracking state and rate."""

    image: np.ndarray  # BGR, as tracked
    hands_px: list[np.ndarray]
    labels: list[str]
    outcome: str
    seq: int


class CameraSource(GloveSource):
    """A GloveSource that tracks a camera or video on its own thread and serves the newest frame.

    `t_s` is the capture time on `clock` (the input node's monotonic clock), `seq` counts captured images, so a
    frame without a hand leaves a gap. A device that stops delivering, or a video's end, is reported in `status`.
    """

    shows_view = True  # the console's camera picture (camera/view)

    def __init__(self, cfg: CameraConfig, clock: Callable[[], float] = time.monotonic,
                 capture_factory: Callable[[Any], Any] | None = None) -> None:
        cfg.check()
        self.cfg = cfg
        self._clock = clock
        self.reader = FrameReader(cfg, capture_factory)  # raises CameraError before any thread starts
        try:
            self.tracker = HandTracker(cfg)
        except BaseException:
            self.reader.close()
            raise
        self.framer = HandFramer(cfg, source_name(cfg))
        self.rate_hz = self.reader.fps
        self.finished = False
        self.error = ""
        self._lock = threading.Lock()
        self._latest: GloveFrame | None = None
        self._served_seq = -1
        self._view: CameraView | None = None
        self._rate_window: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    @property
    def stats(self) -> CameraStats:
        return self.framer.stats

    # ---- the capture thread -----------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # noqa: BLE001 - a tracker crash must show, not kill the node silently
            log.exception("camera: capture thread failed")
            self.error = f"camera failed: {exc}"[:200]

    def _loop(self) -> None:
        cfg, reader = self.cfg, self.reader
        period = 1.0 / reader.fps
        seq = 0
        start = self._clock()
        last_image = start
        while not self._stop.is_set():
            image = reader.read()
            now = self._clock()
            if image is None:
                if cfg.video:
                    if cfg.loop and seq > 0:
                        reader.rewind()
                        start = now - seq * period  # the timeline goes on: frame seq is due one period later
                        continue
                    self.finished = True
                    log.info("camera: end of %s", cfg.describe())
                    return
                self.stats.read_failures += 1
                if now - last_image > cfg.no_frames_timeout_s and not self.error:
                    self.error = (f"camera {cfg.device} opened but delivered no frame for "
                                  f"{cfg.no_frames_timeout_s:.0f} s (in use by another program, or not a camera?)")
                    log.error("camera: %s; waiting for frames", self.error)
                self._stop.wait(0.05)
                continue
            if self.error and not cfg.video:
                log.info("camera: frames again from camera %d", cfg.device)
                self.error = ""
            last_image = now
            t0 = time.perf_counter()
            result = self.tracker.process(image)
            ms = (time.perf_counter() - t0) * 1e3
            frame = self.framer.frame(result, now, seq, ms)
            with self._lock:
                if frame is not None:
                    self._latest = frame
                    self._rate_window.append(now)
                self._view = CameraView(image, result.image_px, result.labels, result.outcome, seq)
            seq += 1
            if cfg.video and cfg.realtime:
                # Real time: sleep until this video frame's successor is due; when tracking is slower than the
                # video, drop the frames already past due so the hand is never shown late. Dropping still
                # decodes, so at most MAX_SKIP per frame: further behind, the video's clock is re-anchored (it
                # plays slower) instead of spiralling into skipping every frame on a starved CPU.
                due = start + seq * period
                skipped = 0
                while self._clock() > due + period and skipped < MAX_SKIP and reader.skip():
                    self.stats.skipped += 1
                    skipped += 1
                    seq += 1
                    due += period
                if self._clock() > due + period:
                    start = self._clock() - seq * period
                    due = start + seq * period
                delay = due - self._clock()
                if delay > 0:
                    self._stop.wait(delay)

    # ---- GloveSource ------------------------------------------------------------------------------------
    def next_frame(self, now_s: float) -> GloveFrame | None:
        with self._lock:
            frame = self._latest
            if frame is None or frame.seq == self._served_seq:
                return None
            self._served_seq = frame.seq
            return frame

    def view(self) -> CameraView | None:
        with self._lock:
            return self._view

    def tracking_hz(self, now_s: float, window_s: float = 2.0) -> float:
        """Frames with a tracked hand per second over the last window_s."""
        with self._lock:
            self._rate_window = [t for t in self._rate_window if now_s - t <= window_s]
            return len(self._rate_window) / window_s

    def status(self, now_s: float | None = None) -> str:
        """One line for the heartbeat and the console: what is tracked, how fast, what was lost."""
        now = self._clock() if now_s is None else now_s
        st = self.stats
        if self.error:
            return f"error: {self.error}"
        view = self.view()
        state = "waiting for the first image" if view is None else {
            "tracked": "tracking", "no_hand": "no hand in view", "low_confidence": "low confidence",
            "wrong_hand": f"wrong hand (the {self.cfg.driving_hand} one drives)"}[view.outcome]
        if self.finished:
            state = "end of video"
        return (f"{state}, {self.tracking_hz(now):.0f} Hz; {st.tracked}/{st.captured} tracked, lost {st.no_hand}, "
                f"low confidence {st.low_confidence}, wrong hand {st.wrong_hand}, two hands {st.two_hands}")

    def describe(self) -> str:
        return f"{self.cfg.describe()}{' (mirrored)' if self.cfg.mirror else ''}: {self.status()}"

    @property
    def reading(self) -> bool:
        """True while the capture thread runs (it keeps retrying a camera that delivers nothing)."""
        return self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)
        self.tracker.close()
        self.reader.close()
