"""A Leap Motion recording (LeapJS Playback's `.json.lz`) turned into a glove recording.

LeapJS Playback stores frames as LZString base64 text of a JSON document: `metadata`, then `frames`, whose first
entry names the fields of a hand and of a pointable (finger) and whose others are [id, timestamp (µs), hands,
pointables, ...]. Each finger carries its joint positions (mm, the device's frame: y up, right-handed):
carpPosition, mcpPosition, pipPosition, dipPosition, btipPosition; the hand its wrist. The thumb's metacarpal has
zero length (carp = mcp), so its MANO CMC/MCP/IP/tip are the Leap thumb's mcp/pip/dip/btip. The keypoints go
through the same palm fit as the camera's (`hand_pose.palm_rotation`), so the retargeter sees the same frame.

    python -m teleop_app.glove.leap_recording SRC.json.lz OUT.dgrec [--note TEXT]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import logging
from pathlib import Path

import numpy as np

from controller.world.transforms import matrix_to_quat
from teleop_app.bus import keys
from teleop_app.glove.frame import GloveFrame
from teleop_app.glove.hand_pose import WORLD_FROM_CAMERA, keypoints_in_wrist_frame, palm_rotation
from teleop_app.recording import RecordingHeader, RecordingWriter, resolve_recording_path

log = logging.getLogger(__name__)

_B64 = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/="
# MANO order per finger (Leap finger type 0 thumb .. 4 little): the joints of recordings/FORMAT.md.
_THUMB_JOINTS = ("mcpPosition", "pipPosition", "dipPosition", "btipPosition")
_FINGER_JOINTS = ("mcpPosition", "pipPosition", "dipPosition", "btipPosition")


class LeapRecordingError(ValueError):
    """The file is not a LeapJS Playback recording this reader understands (the message says what is wrong)."""


def lzstring_decompress_base64(text: str) -> str:
    """LZString.decompressFromBase64 (lz-string 1.x), which LeapJS Playback writes its recordings with."""
    text = text.strip()
    if not text:
        return ""
    try:
        values = [_B64.index(c) for c in text]
    except ValueError as exc:
        raise LeapRecordingError("not LZString base64 text") from exc
    pos, bit, n = 0, 32, len(values)

    def bits(count: int) -> int:
        nonlocal pos, bit
        out = 0
        for k in range(count):
            if pos >= n:
                raise LeapRecordingError("LZString stream ends early")
            if values[pos] & bit:
                out |= 1 << k
            bit >>= 1
            if bit == 0:
                bit, pos = 32, pos + 1
        return out

    dictionary: list[str] = ["", "", ""]
    enlarge_in, num_bits = 4, 3
    kind = bits(2)
    if kind == 2:
        return ""
    w = chr(bits(8 if kind == 0 else 16))
    dictionary.append(w)
    result = [w]
    while True:
        c = bits(num_bits)
        if c in (0, 1):
            dictionary.append(chr(bits(8 if c == 0 else 16)))
            c = len(dictionary) - 1
            enlarge_in -= 1
        elif c == 2:
            return "".join(result)
        if enlarge_in == 0:
            enlarge_in, num_bits = 1 << num_bits, num_bits + 1
        if c < len(dictionary):
            entry = dictionary[c]
        elif c == len(dictionary):
            entry = w + w[0]
        else:
            raise LeapRecordingError("corrupt LZString stream")
        result.append(entry)
        dictionary.append(w + entry[0])
        enlarge_in -= 1
        w = entry
        if enlarge_in == 0:
            enlarge_in, num_bits = 1 << num_bits, num_bits + 1


def leap_keypoints(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str], dict]:
    """(world keypoints (N, 21, 3) m in the device frame, times (N,) s from the first frame, handedness per frame,
    the recording's metadata) of the frames that hold exactly one hand with all five fingers."""
    raw = Path(path).read_text(encoding="ascii", errors="strict")
    try:
        doc = json.loads(lzstring_decompress_base64(raw) if not raw.lstrip().startswith("{") else raw)
        layout, frames = doc["frames"][0], doc["frames"][1:]
        hand_keys = layout[2]["hands"][0]
        finger_keys = layout[3]["pointables"][0]
    except (KeyError, IndexError, TypeError, json.JSONDecodeError) as exc:
        raise LeapRecordingError(f"{path}: not a LeapJS Playback recording ({exc})") from exc
    kps, times, sides = [], [], []
    for fr in frames:
        hands = [dict(zip(hand_keys, h)) for h in fr[2]]
        if len(hands) != 1:
            continue
        hand = hands[0]
        fingers = {f["type"]: f for f in (dict(zip(finger_keys, p)) for p in fr[3]) if f["handId"] == hand["id"]}
        if set(fingers) != {0, 1, 2, 3, 4}:
            continue
        pts = [hand["wrist"]] + [fingers[0][j] for j in _THUMB_JOINTS]
        pts += [fingers[t][j] for t in (1, 2, 3, 4) for j in _FINGER_JOINTS]
        kps.append(np.asarray(pts, dtype=np.float64) / 1000.0)
        times.append(float(fr[1]) * 1e-6)
        sides.append(str(hand["type"]))
    if not kps:
        raise LeapRecordingError(f"{path}: no frame with one whole hand")
    t = np.asarray(times)
    return np.stack(kps), t - t[0], sides, dict(doc.get("metadata", {}))


def write_leap_recording(src: str | Path, out: str | Path, *, meta: dict | None = None) -> int:
    """Write the glove frames of the Leap recording `src` to `out` (which must not exist); returns the frame count.

    Frames are stamped with the device's own times (t_s = recv_s, from 0); a left hand is mirrored (x) onto a
    right one, as the camera's `--mirror` does. The wrist pose maps the device's axes (y up, z toward the
    user) like a camera's: only motion relative to the retargeter's anchor matters (docs/wrist_ik.md).
    """
    src = Path(src)
    world, t_s, sides, leap_meta = leap_keypoints(src)
    rate = float(leap_meta.get("frameRate") or (len(t_s) - 1) / max(t_s[-1], 1e-9))
    header = RecordingHeader(
        source=f"leap:recording:{src.name}", rate_hz=rate, hand_model=None, topics=[keys.GLOVE_FRAME],
        meta={"generator": "teleop_app.glove.leap_recording", "recording": src.name,
              "recording_sha256": hashlib.sha256(src.read_bytes()).hexdigest(), "leap_metadata": leap_meta,
              **(meta or {})})
    # Leap (x right, y up, z toward the user) as camera axes (x right, y down, z away): flip y and z.
    cam_from_leap = np.diag([1.0, -1.0, -1.0])
    with RecordingWriter(out, header) as writer:
        for i, (p, t, side) in enumerate(zip(world, t_s, sides)):
            p = p @ cam_from_leap.T
            if side == "left":
                p = p * np.array([-1.0, 1.0, 1.0])
            r = palm_rotation(p)
            frame = GloveFrame(t_s=float(t), seq=i, source=header.source, keypoints=keypoints_in_wrist_frame(p, r),
                               wrist_pos=WORLD_FROM_CAMERA @ p[0], wrist_quat=matrix_to_quat(WORLD_FROM_CAMERA @ r),
                               handedness=side if side in ("right", "left") else None, confidence=1.0)
            writer.write(keys.GLOVE_FRAME, frame.to_message(), recv_s=float(t))
    return len(world)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", help="a LeapJS Playback recording (.json.lz, or its decompressed .json)")
    ap.add_argument("out", help="recording to write (inside recordings/)")
    ap.add_argument("--note", default="", help="free text stored in the header's meta (origin, licence)")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        path = resolve_recording_path(args.out, None, must_exist=False)
        if path.exists():
            if not args.overwrite:
                log.error("%s exists (use --overwrite to replace it)", path)
                return 2
            path.unlink()
        n = write_leap_recording(args.src, path, meta={"note": args.note} if args.note else None)
    except (LeapRecordingError, OSError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    log.info("wrote %s: %d frames", path, n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
