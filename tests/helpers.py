"""Helpers shared by the test modules (import them: `from helpers import wait_for`; tests/conftest.py puts this folder
on sys.path). Plain functions rather than fixtures, so fixtures and helper classes can call them too."""
from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

# The browser tests' Chromium: Debian's (make browser-deps), never a Playwright download.
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--enable-unsafe-swiftshader", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]
# Small: SwiftShader renders on the CPU, and this machine's two cores are shared.
BROWSER_VIEWPORT = {"width": 760, "height": 540}
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"  # screenshots the browser tests leave

T = TypeVar("T")


def wait_for(pred: Callable[[], T], timeout_s: float = 10.0, period_s: float = 0.02) -> T:
    """Poll pred() every period_s until it returns something truthy, for up to timeout_s.

    Args:
        pred: the condition; it may return the value a test wants (a message, a count), not only a bool.
        timeout_s: how long to wait; pred() is asked once more at the deadline.
        period_s: sleep between polls.
    Returns:
        pred()'s first truthy value, else its last (falsy) one, so `assert wait_for(...)` fails on a timeout.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value or time.monotonic() >= deadline:
            return value
        time.sleep(period_s)


def write_toy_dataset(root: Path, shards: int = 4, rows_per_shard: int = 96, seed: int = 0) -> Path:
    """A dataset folder in the datagen format (shards + manifest) holding ToyMixture rows.

    Returns:
        root, with `shards` shard files and the manifest.
    """
    import numpy as np

    from controller.data.shards import build_manifest, shard_name, write_shard
    from controller.model import config_by_name
    from controller.model.toy import ToyMixture

    root.mkdir(parents=True, exist_ok=True)
    toy = ToyMixture(config_by_name("toy"), seed=seed)
    rng = np.random.default_rng(seed)
    for unit in range(shards):
        s = toy.sample(rows_per_shard, rng)
        n = rows_per_shard
        pose = np.zeros((n, 7), np.float32)
        pose[:, 3] = 1.0
        arrays: dict[str, Any] = {
            "state": s["state"], "mode": s["mode"], "keypoint_offsets": s["keypoint_offsets"],
            "hand_q_target": np.stack([s["hand_q_target"]] * 2, axis=1), "object_id": np.zeros(n),
            "tree_id": np.full(n, unit), "node_id": np.arange(n), "wrist_pose": pose,
            "object_pose_in_hand": pose, "palm_orientation": np.zeros(n), "drop_flag": np.zeros(n)}
        write_shard(root / shard_name("toy", 0, unit), arrays, {"job": "toy", "unit": unit, "object": "cube"})
    build_manifest(root, "toy")
    return root


def fake_rows(n: int, offset: int = 0) -> dict:
    """n shard rows of random content (row ids offset.. in state[:, 0]), every field of the shard schema."""
    import numpy as np

    from controller.data.shards import FIELDS

    rng = np.random.default_rng(offset)
    rows = {k: np.zeros((n, *shape), dtype) for k, (dtype, shape) in FIELDS.items()}
    rows["state"] = rng.normal(size=(n, 288)).astype(np.float32)
    rows["state"][:, 0] = np.arange(offset, offset + n)  # a row id the loader tests check
    rows["keypoint_offsets"] = rng.normal(size=(n, 2, 8, 3)).astype(np.float32)
    rows["hand_q_target"] = rng.normal(size=(n, 2, 16)).astype(np.float32)
    rows["mode"] = (np.arange(n) % 2).astype(np.int8)
    rows["node_id"] = np.arange(n, dtype=np.int32)
    return rows


def save_toy_checkpoint(path: Path) -> Path:
    """An untrained "toy" DexGen checkpoint (identity normalizer) at path, for tests that only need one to load;
    its weights come from torch's global RNG, so a caller that wants them fixed seeds torch first.

    Returns:
        path.
    """
    from controller.model import DexGenNetwork, Normalizer, config_by_name, save_checkpoint

    cfg = config_by_name("toy")
    dims = {"state": cfg.state_dim, "keypoint_offsets": cfg.offset_dim, "hand_q_target": 16}
    save_checkpoint(path, DexGenNetwork(cfg), Normalizer.identity(dims))
    return path


def watch_in_hand(states, seconds: float, period_s: float = 0.1) -> dict[str, list]:
    """Watch robot/state (a bus `latest` reader) for `seconds`: per sample, how far the object has turned in the hand
    since the first sample (rad), whether the hand holds it off the table, fingertips touching, command source."""
    import numpy as np

    from controller.world.transforms import quat_conjugate, quat_multiply

    def in_hand(st):
        return quat_multiply(quat_conjugate(st["hand_base_quat"]), st["object_quat"])

    first = in_hand(states.get(0.5))
    out: dict[str, list] = {"turned": [], "held": [], "tips": [], "sources": []}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        time.sleep(period_s)
        st = states.get(0.5)
        rel = quat_multiply(quat_conjugate(first), in_hand(st))
        c = st["contacts"]
        out["turned"].append(2 * float(np.arccos(min(1.0, abs(rel[0])))))
        out["held"].append(bool(c["hand_object_contact"] and not c["object_on_table"]))
        out["tips"].append(int(sum(c["fingertip_contact"])))
        out["sources"].append(st["command_source"])
    return out


class NodeThreads:
    """Nodes run on their own threads (`with NodeThreads(nodes, buses):`); on leaving, each is stopped and joined,
    then the buses are closed."""

    def __init__(self, nodes, buses) -> None:
        import threading

        self.nodes, self.buses = list(nodes), list(buses)
        self.threads = [threading.Thread(target=n.run, daemon=True) for n in self.nodes]

    def __enter__(self) -> "NodeThreads":
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc) -> None:
        for n in self.nodes:
            n.stop()
        for t in self.threads:
            t.join(10)
        for b in self.buses:
            b.close()
