"""`dexgen eval WHAT`: evaluations in simulation (`noisy`: the paper's noisy-expert experiment, raw vs DexGen)."""
from __future__ import annotations

import argparse
import json
import logging

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", choices=("noisy",), help="which evaluation")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--out", default="", help="also write the full result (every episode) to this JSON file")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override NoisyEvalConfig, e.g. noise_rad=0.4 episodes=20 guidance_strengths=[0.02,0.05]")


def main(args: argparse.Namespace) -> int:
    from controller.evaluation import NoisyEvalConfig, run_noisy_eval
    from teleop_app.overrides import apply_overrides

    cfg = apply_overrides(NoisyEvalConfig(), args.set)
    cfg.guidance_strengths = tuple(float(a) for a in cfg.guidance_strengths)
    result = run_noisy_eval(cfg, progress=not args.json)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    summary = {k: v for k, v in result.items() if k != "episodes"}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"noisy expert a={cfg.noise_rad} rad, {cfg.episodes} episodes of <= {cfg.episode_len_s:.0f} s, "
              f"{cfg.object_name}")
        print(f"  raw:      {result['raw_duration_s']:.2f} s mean hold")
        for a, row in result["per_alpha"].items():
            print(f"  DexGen α={a}: {row['assisted_duration_s']:.2f} s  (×{row['ratio']:.2f}, "
                  f"correction {row['correction_mm']:.1f} mm)")
    return 0
