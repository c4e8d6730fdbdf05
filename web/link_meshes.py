"""The robot's link meshes in the Viser scene: batched meshes made once, re-posed each frame from MuJoCo body poses.

Viser spends ~75 µs of Python per property write, so the handle count is what a frame costs: geometry shared by the
three long fingers is one handle, and all the translucent ghost hands share one handle per hand geometry (colour,
opacity and visibility per instance). A handle is written only when one of its instances moved.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import viser

from controller.world.transforms import matrix_to_quat
from web.geometry import instance_rgb
from web.robot_meshes import MeshPart


@dataclass(frozen=True)
class GhostStyle:
    """A translucent copy of the hand: its colour and opacity."""

    color: tuple[int, int, int]
    opacity: float


@dataclass
class _Batch:
    handle: viser.BatchedMeshHandle
    layers: list[str]  # per instance: which pose set (MjData) places it
    bodies: np.ndarray  # (N,) body ids
    offsets: np.ndarray  # (N, 4, 4) body → mesh
    sent: tuple[np.ndarray, np.ndarray] | None = None  # positions, wxyzs as last written


class LinkMeshes:
    """Opaque robot links (every part) plus translucent ghosts (the parts on hand bodies) as batched meshes."""

    def __init__(self, server: viser.ViserServer, root: str, model: mujoco.MjModel, parts: list[MeshPart],
                 robot: str, ghosts: dict[str, GhostStyle], hand_prefix: str, shadows: bool = False,
                 move_eps: float = 2e-5) -> None:
        self._move_eps = move_eps
        self._robot = robot
        self._ghosts = ghosts
        self.hidden: set[str] = set(ghosts)
        self.batches: dict[str, _Batch] = {}
        self._flat: tuple | None = None  # every instance in one set of arrays (built on the first pose)
        self.bodies = {p.body for p in parts}
        geometry: dict[str, MeshPart] = {}
        robot_of: dict[str, list[MeshPart]] = {}
        for p in parts:
            geometry.setdefault(p.key, p)
            robot_of.setdefault(p.key, []).append(p)
        body_id = {b: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in self.bodies}
        for i, (key, ps) in enumerate(robot_of.items()):
            g = geometry[key]
            self._add(server, f"{root}/robot_mesh/{i:02d}", key, g, [robot] * len(ps),
                      [body_id[p.body] for p in ps], [p.offset for p in ps], np.array([p.rgb for p in ps], np.uint8),
                      None, shadows)
        names = list(ghosts)
        for i, (key, ps) in enumerate(robot_of.items()):
            hand = [p for p in ps if p.body.startswith(hand_prefix)]
            if not hand:
                continue
            layers = [n for n in names for _ in hand]
            colors = np.array([ghosts[n].color for n in names for _ in hand], np.uint8)
            self._add(server, f"{root}/ghost_mesh/{i:02d}", f"ghosts:{key}", geometry[key], layers,
                      [body_id[p.body] for _ in names for p in hand], [p.offset for _ in names for p in hand],
                      colors, np.array([ghosts[n].opacity for n in names for _ in hand], np.float32), False)
        self._apply_hidden()

    def _add(self, server, name, key, g: MeshPart, layers, bodies, offsets, colors, opacities, shadows) -> None:
        n = len(layers)
        handle = server.scene.add_batched_meshes_simple(
            name, g.vertices, g.faces, batched_wxyzs=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
            batched_positions=np.zeros((n, 3), np.float32), batched_colors=instance_rgb(colors),
            batched_opacities=opacities, opacity=None if opacities is None else 1.0, lod="off",
            cast_shadow=shadows, receive_shadow=shadows)
        self.batches[key] = _Batch(handle, list(layers), np.asarray(bodies, int), np.asarray(offsets, float))

    @property
    def handles(self) -> dict[str, viser.BatchedMeshHandle]:
        return {k: b.handle for k, b in self.batches.items()}

    def set_visible(self, ghost: str, visible: bool) -> None:
        """Show or hide one ghost's instances (scale 0), without touching the others in the same handles."""
        if (ghost not in self.hidden) == visible:
            return
        (self.hidden.discard if visible else self.hidden.add)(ghost)
        self._apply_hidden()

    def visible(self, ghost: str) -> bool:
        return ghost not in self.hidden

    def _apply_hidden(self) -> None:
        for b in self.batches.values():
            if b.layers[0] == self._robot:
                continue
            shown = np.array([layer not in self.hidden for layer in b.layers])
            b.handle.batched_scales = np.repeat(shown.astype(np.float32)[:, None], 3, axis=1)
            if b.handle.visible != bool(shown.any()):
                b.handle.visible = bool(shown.any())

    def pose(self, data: dict[str, mujoco.MjData]) -> None:
        """Re-pose every instance from its pose set's body poses (all at once: per-batch numpy calls cost more than
        the maths); a handle whose instances all stayed put, or are all hidden, is not written."""
        if self._flat is None:
            self._flatten()
        layers, bodies, offsets, slices = self._flat
        pos = np.empty((len(bodies), 3))
        rot = np.empty((len(bodies), 3, 3))
        for name, idx in layers.items():
            d = data[name]
            R = d.xmat[bodies[idx]].reshape(-1, 3, 3)
            rot[idx] = R @ offsets[idx, :3, :3]
            pos[idx] = d.xpos[bodies[idx]] + np.einsum("nij,nj->ni", R, offsets[idx, :3, 3])
        positions, wxyzs = pos.astype(np.float32), matrix_to_quat(rot).astype(np.float32)
        for b, sl in zip(self.batches.values(), slices):
            if all(layer in self.hidden for layer in b.layers):
                continue
            p, q = positions[sl], wxyzs[sl]
            if b.sent is not None and np.abs(p - b.sent[0]).max() < self._move_eps \
                    and np.abs(q - b.sent[1]).max() < self._move_eps:
                continue  # nothing moved: no message to every tab
            b.handle.batched_positions = p
            b.handle.batched_wxyzs = q
            b.sent = (p, q)

    def _flatten(self) -> None:
        names = [n for b in self.batches.values() for n in b.layers]
        layers = {n: np.array([i for i, m in enumerate(names) if m == n]) for n in dict.fromkeys(names)}
        bounds = np.cumsum([0] + [len(b.layers) for b in self.batches.values()])
        self._flat = (layers, np.concatenate([b.bodies for b in self.batches.values()]),
                      np.concatenate([b.offsets for b in self.batches.values()]),
                      [slice(int(a), int(c)) for a, c in zip(bounds[:-1], bounds[1:])])

    def world_positions(self, ghost: str) -> np.ndarray:
        """(N, 3) where a layer's mesh instances are, as last written (tests compare them with MuJoCo)."""
        out = [b.sent[0][[i for i, n in enumerate(b.layers) if n == ghost]] for b in self.batches.values()
               if b.sent is not None and ghost in b.layers]
        return np.concatenate(out) if out else np.zeros((0, 3))

    def remove(self) -> None:
        for b in self.batches.values():
            b.handle.remove()
        self.batches.clear()
