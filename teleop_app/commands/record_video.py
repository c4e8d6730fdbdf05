"""`dexgen record-video VIDEO OUT`: track the hand in a video and write it as a glove recording (replayable like any)."""
from __future__ import annotations

import argparse
import logging

log = logging.getLogger("dexgen.record_video")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("video", metavar="VIDEO", help="video file with one operator hand in view")
    parser.add_argument("out", metavar="OUT", help="recording to write (relative paths are inside --root)")
    parser.add_argument("--mirror", action="store_true", help="a left hand, mirrored onto the right robot hand")
    parser.add_argument("--model-complexity", type=int, default=1, choices=(0, 1),
                        help="MediaPipe landmark model: 1 (full, default offline) or 0 (the live default)")
    parser.add_argument("--root", default=None, metavar="DIR", help="folder recordings must stay in (default: recordings/)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing file")
    parser.add_argument("--note", default="", help="free text stored in the header's meta (origin, licence)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a CameraConfig field, e.g. --set min_confidence=0.9")


def main(args: argparse.Namespace) -> int:
    # deferred: they pull in mujoco, tqdm, which importing this module does not need
    from teleop_app.glove.camera import CameraConfig, CameraError
    from teleop_app.glove.video_recording import summary, write_video_recording
    from teleop_app.overrides import apply_overrides
    from teleop_app.recording import UnsafePathError, resolve_recording_path

    try:
        cfg = apply_overrides(CameraConfig(video=args.video, mirror=args.mirror,
                                           model_complexity=args.model_complexity), args.set)
        cfg.check()
        path = resolve_recording_path(args.out, args.root, must_exist=False)
        if path.exists():
            if not args.overwrite:
                log.error("%s exists (use --overwrite to replace it)", path)
                return 2
            path.unlink()
        path.parent.mkdir(parents=True, exist_ok=True)
        stats = write_video_recording(cfg, path, meta={"note": args.note} if args.note else None, progress=True)
    except (CameraError, UnsafePathError, ValueError) as exc:
        log.error("%s", exc)
        return 2
    if stats.tracked == 0:
        path.unlink(missing_ok=True)
        log.error("no hand tracked in %s (%s): nothing written", args.video, summary(stats))
        return 1
    log.info("wrote %s: %s (%d bytes)", path, summary(stats), path.stat().st_size)
    return 0
