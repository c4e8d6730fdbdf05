"""`dexgen bench WHAT`: benchmarks that print their figures (`--json` for machines)."""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys

BENCHES = ("sim", "bus", "retarget", "round_trip", "wrist_ik", "datagen", "controller", "e2e", "faults")
# Not in `all`: it needs a hand video (--video FILE).
ALONE = ("camera",)

# Defaults for one benchmark run alone, and the shorter ones `bench all` uses (a few minutes in all) for every option
# not given on the command line. Options default to None so the two can be told apart.
DEFAULTS = {"seconds": 10.0, "n_rtt": 2000, "burst": 10000, "n_ik": 10000, "datagen_seconds": 30.0,
            "n_calls": 200, "e2e_raw_seconds": 20.0, "e2e_assisted_seconds": 30.0}
ALL_DEFAULTS = {"seconds": 3.0, "n_rtt": 1000, "burst": 5000, "n_ik": 5000, "datagen_seconds": 20.0,
                "n_calls": 100, "e2e_raw_seconds": 10.0, "e2e_assisted_seconds": 20.0}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", choices=BENCHES + ALONE + ("all",), help="which benchmark")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--seconds", type=float, default=None, help="sim: simulated seconds per round (7 rounds)")
    p.add_argument("--no-arm", action="store_true",
                   help="sim, e2e: mocap wrist instead of the Panda; faults: skip the mocap-wrist rig")
    p.add_argument("--n-rtt", type=int, default=None, help="bus: round trips to time")
    p.add_argument("--burst", type=int, default=None, help="bus: messages in the BLOCK burst")
    p.add_argument("--no-baseline", action="store_true", help="retarget: skip the SLSQP baseline")
    p.add_argument("--n-ik", type=int, default=None, help="wrist_ik: IK calls on a moving target")
    p.add_argument("--datagen-seconds", type=float, default=None, help="datagen: wall seconds of collection")
    p.add_argument("--workers", type=int, default=2, help="datagen: worker processes")
    p.add_argument("--config", default="default", help="controller: model configuration (default | paper | toy)")
    p.add_argument("--steps", type=int, default=10, help="controller: DDIM steps")
    p.add_argument("--threads", type=int, default=1, help="controller: torch threads")
    p.add_argument("--precision", default="fp32", help="controller: fp32 | bf16 | int8")
    p.add_argument("--n-calls", type=int, default=None, help="controller: timed act() calls")
    p.add_argument("--e2e-raw-seconds", type=float, default=None, help="e2e: measured seconds, assist off")
    p.add_argument("--e2e-assisted-seconds", type=float, default=None, help="e2e: measured seconds, assist on")
    p.add_argument("--checkpoint", default="", help="e2e: guidance checkpoint folder (default: the shipped one)")
    p.add_argument("--video", default="", metavar="FILE",
                   help="camera: the hand video to track; e2e: glove frames from it, tracked (capture -> applied)")
    p.add_argument("--cores", type=int, default=1, help="camera: pin to this many CPUs (0 = all)")
    p.add_argument("--max-frames", type=int, default=0, help="camera: time only the first N frames (0 = all)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="camera: override a CameraConfig field, e.g. --set model_complexity=1")
    p.epilog = (f"alone: {DEFAULTS}; with `all`: {ALL_DEFAULTS} (for options not given)")


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill every option left at None with its default for this run (`all` takes the short ones)."""
    table = ALL_DEFAULTS if args.what == "all" else DEFAULTS
    for k, v in table.items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
    return args


def run(what: str, args: argparse.Namespace) -> dict:
    if what == "sim":
        from controller.bench_sim import run_bench

        return run_bench(seconds=args.seconds, with_arm=not args.no_arm)
    if what == "bus":
        from teleop_app.bus_bench import run_bench

        return run_bench(n_rtt=args.n_rtt, burst=args.burst)
    if what == "retarget":
        from retarget.bench import fk_timings, quality_figures, run_bench

        result = run_bench(sample_glove_streams(), baseline=not args.no_baseline)
        result["fk_timings"] = fk_timings()
        # Quality per stream: the synthetic samples, and the real human hand tracked from a video.
        result["quality"] = {name: quality_figures(kps, rate) for name, (kps, rate) in glove_streams().items()}
        real = glove_streams(real=True)
        if real:
            result["real_hand"] = run_bench([kps for kps, _ in real.values()], baseline=not args.no_baseline)
            result["quality"].update({name: quality_figures(kps, rate) for name, (kps, rate) in real.items()})
        return result
    if what == "round_trip":
        from teleop_app.round_trip_bench import run_bench

        return run_bench(sample_glove_streams())
    if what == "wrist_ik":
        from retarget.wrist_ik import run_bench

        return run_bench(n=args.n_ik)
    if what == "datagen":
        from controller.data.bench import run_bench

        return run_bench(seconds=args.datagen_seconds, workers=args.workers)
    if what == "controller":
        from controller.bench_controller import run_bench

        return run_bench(config=args.config, steps=args.steps, n=args.n_calls, threads=args.threads,
                         precision=args.precision)
    if what == "e2e":
        from teleop_app.e2e_bench import run_bench

        return run_bench(seconds_raw=args.e2e_raw_seconds, seconds_assisted=args.e2e_assisted_seconds,
                         with_arm=not args.no_arm, checkpoint=args.checkpoint, camera_video=args.video)
    if what == "faults":
        from teleop_app.faults_bench import run_bench

        return run_bench(with_wrist=not args.no_arm)
    if what == "camera":
        from teleop_app.camera_bench import run_bench
        from teleop_app.glove.camera import CameraConfig
        from teleop_app.overrides import apply_overrides

        if not args.video:
            raise SystemExit("dexgen bench camera needs --video FILE (a hand video, e.g. dex-retargeting's "
                             "example/vector_retargeting/data/human_hand_video.mp4)")
        return run_bench(args.video, cores=args.cores, max_frames=args.max_frames,
                         camera=apply_overrides(CameraConfig(), args.set))
    raise ValueError(what)


@contextlib.contextmanager
def _stdout_to_stderr(enabled: bool):
    """Send file descriptor 1 (this process's and any child's prints) to stderr while the benchmarks run."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def glove_streams(real: bool = False) -> dict:
    """{name: (keypoints (N, 21, 3), rate_hz)} of the synthetic sample recordings in recordings/, or (`real`) of
    the ones tracked from a real hand (header source `camera:...`)."""
    import numpy as np

    from teleop_app.glove.replay import load_glove_recording
    from teleop_app.recording import DEFAULT_RECORDINGS_ROOT

    out = {}
    for p in sorted(DEFAULT_RECORDINGS_ROOT.glob("*.dgrec")):
        frames, _, rec = load_glove_recording(p.name)
        if rec.header.source.startswith("camera") == real and frames:
            out[p.stem] = (np.stack([f.keypoints for f in frames]), float(rec.header.rate_hz or 60.0))
    return out


def sample_glove_streams() -> list:
    """Keypoint streams (N, 21, 3) of every synthetic sample recording in recordings/."""
    streams = [kps for kps, _ in glove_streams().values()]
    if not streams:
        from teleop_app.recording import DEFAULT_RECORDINGS_ROOT

        raise SystemExit(f"no sample recordings in {DEFAULT_RECORDINGS_ROOT}")
    return streams


def main(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(1)  # benchmarks run on one pinned thread so figures compare across runs
    resolve_defaults(args)
    names = BENCHES if args.what == "all" else (args.what,)
    with _stdout_to_stderr(args.json):  # --json: stdout carries the one JSON object, nothing else
        results = {name: run(name, args) for name in names}
    out = results if args.what == "all" else results[args.what]
    if args.json:
        print(json.dumps(out))
    else:
        for name, res in results.items():
            print(f"[{name}]")
            for k, v in res.items():
                print(f"  {k}: {v}")
    # faults: a promise that did not hold is a failure of the run, not just a figure.
    return 1 if "faults" in results and not results["faults"]["ok"] else 0
