"""The 3D scene: the robot's own link meshes (example-robot-data's URDFs, web.robot_meshes) and the MuJoCo model's
other geoms (table, object, mount) as batched Viser meshes created once, re-posed each frame from mj_kinematics, plus
the ghost hands (teleop, guided, the task's target grasp with its object) and fingertip arrows."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import mujoco
import numpy as np
import viser

from controller.world import ARM_JOINT_NAMES, HAND_JOINT_NAMES
from controller.world.allegro import FINGERTIP_GEOM_NAMES
from controller.world.transforms import matrix_to_quat, quat_to_matrix
from web.geometry import TriMesh, instance_rgb, unit_box, unit_cylinder, unit_sphere
from web.link_meshes import GhostStyle, LinkMeshes
from web.robot_meshes import robot_mesh_parts

log = logging.getLogger(__name__)

Rgb = tuple[int, int, int]

ROBOT = "robot"
GHOST_TELEOP = "ghost_teleop"
GHOST_GUIDED = "ghost_guided"
GHOSTS = (GHOST_TELEOP, GHOST_GUIDED)
GHOST_TARGET = "ghost_target"  # the task's target grasp: hand and object, where the operator must bring them
PRIMITIVES = ("box", "sphere", "cylinder")
_INFINITE_PLANE_HALF_M = 2.0  # MuJoCo's size 0 plane is infinite; draw it this big
_PLANE_THICKNESS_M = 0.002


@dataclass
class SceneViewConfig:
    """How the scene looks and which model names it reads (defaults: the controller.world model)."""

    ghost_opacity: float = 0.35
    # The robot's own meshes (example-robot-data) where the model has its bodies; False: the MJCF's primitives.
    robot_meshes: bool = True
    # Triangles per link after decimation: a browser without a GPU (SwiftShader) draws every one, the hand's four
    # times (robot and ghosts). Below ~1000 the Panda's decimated shells shade in dark blotches.
    arm_mesh_max_faces: int = 1500
    hand_mesh_max_faces: int = 600
    mesh_cache_dir: str | None = "runs/mesh_cache"
    # Shadow maps double the rendering cost; a software-rendered browser (or a weak laptop) can't spare it.
    shadows: bool = False
    teleop_color: Rgb = (255, 140, 0)  # raw teleop command: orange
    guided_color: Rgb = (30, 110, 255)  # DexGen-guided command: blue
    target_color: Rgb = (40, 190, 90)  # the task's target grasp: green
    target_opacity: float = 0.25
    # Δx over the 0.2 s lookahead is a few millimetres: drawn this many times longer so it can be seen.
    arrow_scale: float = 3.0
    arrow_thickness_m: float = 0.002
    root: str = "/dexgen"
    hand_body_prefix: str = "allegro/"
    hand_base_body: str = "allegro/hand_base"
    hand_joint_names: tuple[str, ...] = HAND_JOINT_NAMES
    arm_joint_names: tuple[str, ...] = ARM_JOINT_NAMES
    hand_free_joint: str = "allegro/wrist_free"  # only in the mocap-wrist model
    object_free_joint: str = "object/freejoint"
    object_body_prefix: str = "object"
    # Each ghost's label hangs from one of its own fingertips (index for teleop, ring for guided) on a leader line in
    # the ghost's colour: teleop's above the hand (text above its point), guided's below (text below its point). At
    # the same spot, as before issue 25.2, the two read "raw teleop cocontroller passthrough"; split vertically about
    # one point they cannot overlap in a view whose up is +z (the console's) unless it looks straight down.
    label_tips: tuple[str, str] = (FINGERTIP_GEOM_NAMES[0], FINGERTIP_GEOM_NAMES[2])
    label_lift_m: tuple[float, float] = (0.06, -0.06)  # world z from the fingertip to the label: teleop, guided
    # Text to the left of its point (right-anchored): the control panel covers the page's right side.
    label_anchors: tuple[str, str] = ("bottom-right", "top-right")
    label_font_scale: float = 0.8
    label_move_m: float = 0.002  # a label and its leader are sent again once they moved this far
    tip_keypoints: tuple[int, ...] = (4, 5, 6, 7)  # fingertip rows of the (8, 3) keypoints


@dataclass
class RobotPose:
    """What places the robot: joint positions, the object pose, and (mocap-wrist model only) the hand base pose."""

    hand_q: np.ndarray
    arm_q: np.ndarray | None = None
    object_pos: np.ndarray | None = None
    object_quat: np.ndarray | None = None
    hand_base_pos: np.ndarray | None = None
    hand_base_quat: np.ndarray | None = None


@dataclass
class SceneStats:
    """Counters the tests and the status line read: meshes created (once per model) and frames pushed."""

    meshes_created: int = 0
    frames: int = 0
    last_update_ms: float = 0.0


@dataclass
class _Instances:
    """One primitive's instances in a layer: which geom each follows, its local offset, scale and colour."""

    geom: np.ndarray  # (N,) int
    offset: np.ndarray  # (N, 3) in the geom frame
    scale: np.ndarray  # (N, 3)
    color: np.ndarray  # (N, 3) uint8


def _primitive_instances(model: mujoco.MjModel, geoms: list[int]) -> dict[str, _Instances]:
    """Split geoms into unit-primitive instances; a capsule is a cylinder plus two end spheres (scaling can't make one)."""
    rows: dict[str, list[tuple[int, tuple[float, float, float], tuple[float, float, float]]]] = {
        p: [] for p in PRIMITIVES
    }
    G = mujoco.mjtGeom
    for g in geoms:
        t, s = int(model.geom_type[g]), model.geom_size[g]
        if t == G.mjGEOM_BOX:
            rows["box"].append((g, (0, 0, 0), (2 * s[0], 2 * s[1], 2 * s[2])))
        elif t == G.mjGEOM_SPHERE:
            rows["sphere"].append((g, (0, 0, 0), (s[0], s[0], s[0])))
        elif t == G.mjGEOM_ELLIPSOID:
            rows["sphere"].append((g, (0, 0, 0), (s[0], s[1], s[2])))
        elif t == G.mjGEOM_CYLINDER:
            rows["cylinder"].append((g, (0, 0, 0), (s[0], s[0], 2 * s[1])))
        elif t == G.mjGEOM_CAPSULE:
            rows["cylinder"].append((g, (0, 0, 0), (s[0], s[0], 2 * s[1])))
            rows["sphere"].append((g, (0, 0, s[1]), (s[0], s[0], s[0])))
            rows["sphere"].append((g, (0, 0, -s[1]), (s[0], s[0], s[0])))
        elif t == G.mjGEOM_PLANE:
            hx = s[0] if s[0] > 0 else _INFINITE_PLANE_HALF_M
            hy = s[1] if s[1] > 0 else _INFINITE_PLANE_HALF_M
            rows["box"].append((g, (0, 0, -_PLANE_THICKNESS_M / 2), (2 * hx, 2 * hy, _PLANE_THICKNESS_M)))
        else:  # meshes and height fields: our models have none; say so once rather than draw nonsense
            log.warning("scene: geom %d (%s) has type %d, not drawn", g, model.geom(g).name, t)
    out = {}
    for p, r in rows.items():
        if r:
            geom = np.array([x[0] for x in r], dtype=int)
            color = np.clip(np.round(model.geom_rgba[geom, :3] * 255), 0, 255).astype(np.uint8)
            out[p] = _Instances(geom, np.array([x[1] for x in r], float), np.array([x[2] for x in r], float), color)
    return out


_UNIT: dict[str, TriMesh] = {}


def _unit(primitive: str) -> TriMesh:
    if not _UNIT:
        _UNIT.update(box=unit_box(), sphere=unit_sphere(), cylinder=unit_cylinder())
    return _UNIT[primitive]


class _Layer:
    """A set of geoms drawn as one batched mesh per primitive; `pose(data)` re-poses every instance."""

    def __init__(self, server: viser.ViserServer, name: str, model: mujoco.MjModel, geoms: list[int],
                 data: mujoco.MjData, color: Rgb | None, opacity: float | None, stats: SceneStats,
                 shadows: bool = False) -> None:
        self.name = name
        self.instances = _primitive_instances(model, geoms)
        self.handles: dict[str, viser.BatchedMeshHandle] = {}
        positions, wxyzs = self._poses(data)
        for p, inst in self.instances.items():
            mesh = _unit(p)
            self.handles[p] = server.scene.add_batched_meshes_simple(
                f"{name}/{p}", mesh.vertices, mesh.faces,
                batched_wxyzs=wxyzs[p], batched_positions=positions[p], batched_scales=inst.scale.astype(np.float32),
                batched_colors=instance_rgb(inst.color if color is None else np.tile(color, (len(inst.geom), 1))),
                opacity=opacity, lod="off", cast_shadow=shadows and opacity is None,
                receive_shadow=shadows and opacity is None,
                flat_shading=p == "box",
            )
            stats.meshes_created += 1

    def _poses(self, data: mujoco.MjData) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        xmat = data.geom_xmat.reshape(-1, 3, 3)
        positions, wxyzs = {}, {}
        for p, inst in self.instances.items():
            R = xmat[inst.geom]
            positions[p] = (data.geom_xpos[inst.geom] + np.einsum("nij,nj->ni", R, inst.offset)).astype(np.float32)
            wxyzs[p] = matrix_to_quat(R).astype(np.float32)
        return positions, wxyzs

    def pose(self, data: mujoco.MjData) -> None:
        positions, wxyzs = self._poses(data)
        for p, h in self.handles.items():
            h.batched_positions = positions[p]
            h.batched_wxyzs = wxyzs[p]

    @property
    def visible(self) -> bool:
        return all(h.visible for h in self.handles.values())

    @visible.setter
    def visible(self, value: bool) -> None:
        for h in self.handles.values():
            if h.visible != value:
                h.visible = value

    def remove(self) -> None:
        for h in self.handles.values():
            h.remove()
        self.handles.clear()


def _qpos_addresses(model: mujoco.MjModel, names: tuple[str, ...]) -> np.ndarray | None:
    """qpos addresses of hinge/slide joints by name; None if the model lacks any of them."""
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names]
    if any(i < 0 for i in ids):
        return None
    return np.array([model.jnt_qposadr[i] for i in ids], dtype=int)


def _free_address(model: mujoco.MjModel, name: str) -> int | None:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
    return None if i < 0 else int(model.jnt_qposadr[i])


class SceneView:
    """The robot, object, table and two transparent ghost hands of one MjModel in a Viser scene.

    Meshes are created once (per model); `update` only re-poses them. Every handle is in `nodes` (name → handle),
    so tests and the console can check what the scene holds.
    """

    def __init__(self, server: viser.ViserServer, model: mujoco.MjModel, cfg: SceneViewConfig | None = None) -> None:
        self.server = server
        self.cfg = cfg or SceneViewConfig()
        self.stats = SceneStats()
        self._layers: dict[str, _Layer] = {}
        self.nodes: dict[str, object] = {}
        self._build(model)

    # ---- construction ---------------------------------------------------------------------------
    def _build(self, model: mujoco.MjModel) -> None:
        cfg = self.cfg
        self.model = model
        self._hand_adr = _qpos_addresses(model, cfg.hand_joint_names)
        if self._hand_adr is None:
            raise ValueError("the model lacks the hand joints named in SceneViewConfig.hand_joint_names")
        self._arm_adr = _qpos_addresses(model, cfg.arm_joint_names)
        self._wrist_adr = _free_address(model, cfg.hand_free_joint)
        self._object_adr = _free_address(model, cfg.object_free_joint)
        self._hand_base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, cfg.hand_base_body)
        # One MjData per pose set: the robot, and each ghost (robot pose with other finger joints).
        self._data = {n: mujoco.MjData(model) for n in (ROBOT, *GHOSTS, GHOST_TARGET)}
        for d in self._data.values():
            mujoco.mj_kinematics(model, d)
        body_of = model.geom_bodyid
        static = [g for g in range(model.ngeom) if model.body_weldid[body_of[g]] == 0]
        moving = [g for g in range(model.ngeom) if model.body_weldid[body_of[g]] != 0]
        hand = [g for g in moving if model.body(int(body_of[g])).name.startswith(cfg.hand_body_prefix)]
        self._hand_geoms = np.array(hand, int)
        r = cfg.root
        rd = self._data[ROBOT]
        self.meshes = self._link_meshes(model)
        if self.meshes is not None:  # a link drawn as its mesh is not drawn again as the MJCF's primitives
            meshed = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in self.meshes.bodies}
            moving = [g for g in moving if int(body_of[g]) not in meshed]
            hand = [g for g in hand if int(body_of[g]) not in meshed]
            self.meshes.pose(self._data)
        self._static = _Layer(self.server, f"{r}/static", model, static, rd, None, None, self.stats, cfg.shadows)
        self._layers[ROBOT] = _Layer(self.server, f"{r}/robot", model, moving, rd, None, None, self.stats,
                                     cfg.shadows)
        for name, color in ((GHOST_TELEOP, cfg.teleop_color), (GHOST_GUIDED, cfg.guided_color)):
            self._layers[name] = _Layer(self.server, f"{r}/{name}", model, hand, self._data[name], color,
                                        cfg.ghost_opacity, self.stats)
        obj = [g for g in moving if model.body(int(body_of[g])).name.startswith(cfg.object_body_prefix)]
        self._layers[GHOST_TARGET] = _Layer(self.server, f"{r}/{GHOST_TARGET}", model, hand + obj,
                                            self._data[GHOST_TARGET], cfg.target_color, cfg.target_opacity, self.stats)
        self._layers[GHOST_TARGET].visible = False
        self._shown = {GHOST_TELEOP: True, GHOST_GUIDED: True, GHOST_TARGET: False}
        for ghost, shown in self._shown.items():
            self._set_shown(ghost, shown)
        self._label_geoms = {ghost: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)
                             for ghost, n in zip(GHOSTS, cfg.label_tips)}
        empty = np.zeros((1, 2, 3), np.float32)
        self._arrows = {
            GHOST_TELEOP: self.server.scene.add_line_segments(
                f"{r}/arrows/commanded", empty, cfg.teleop_color, thickness=cfg.arrow_thickness_m, visible=False),
            GHOST_GUIDED: self.server.scene.add_line_segments(
                f"{r}/arrows/guided", empty, cfg.guided_color, thickness=cfg.arrow_thickness_m, visible=False),
        }
        self._labels = {
            ghost: self.server.scene.add_label(f"{r}/labels/{short}", text, font_screen_scale=cfg.label_font_scale,
                                               anchor=anchor)
            for ghost, short, text, anchor in zip(GHOSTS, ("teleop", "guided"), ("raw teleop", "DexGen: no controller"),
                                                  cfg.label_anchors)
        }
        self._leaders = {
            ghost: self.server.scene.add_line_segments(f"{r}/labels/{short}_leader", empty, color, thickness=0.001)
            for ghost, short, color in zip(GHOSTS, ("teleop", "guided"), (cfg.teleop_color, cfg.guided_color))
        }
        self._label_seg: dict[str, np.ndarray] = {}  # each label's leader as last sent
        self.stats.meshes_created += 6
        self.nodes = {f"static/{p}": h for p, h in self._static.handles.items()}
        for name, layer in self._layers.items():
            self.nodes.update({f"{name}/{p}": h for p, h in layer.handles.items()})
        if self.meshes is not None:
            self.nodes.update({f"mesh/{k}": h for k, h in self.meshes.handles.items()})
        self.nodes.update({"arrows/commanded": self._arrows[GHOST_TELEOP], "arrows/guided": self._arrows[GHOST_GUIDED],
                           "labels/teleop": self._labels[GHOST_TELEOP], "labels/guided": self._labels[GHOST_GUIDED],
                           "labels/teleop_leader": self._leaders[GHOST_TELEOP],
                           "labels/guided_leader": self._leaders[GHOST_GUIDED]})
        log.info("scene: %d geoms (%d static, %d moving, %d hand) as %d batched meshes", model.ngeom, len(static),
                 len(moving), len(hand), sum(len(layer.handles) for layer in (self._static, *self._layers.values())))

    def _link_meshes(self, model: mujoco.MjModel) -> LinkMeshes | None:
        cfg = self.cfg
        if not cfg.robot_meshes:
            return None
        try:
            parts = robot_mesh_parts(model, cfg.arm_mesh_max_faces, cfg.hand_mesh_max_faces, cfg.mesh_cache_dir)
        except (FileNotFoundError, ValueError, OSError) as exc:
            log.warning("scene: the robot's meshes are unavailable (%s); drawing the MJCF's primitives", exc)
            return None
        if not parts:
            return None
        ghosts = {GHOST_TELEOP: GhostStyle(cfg.teleop_color, cfg.ghost_opacity),
                  GHOST_GUIDED: GhostStyle(cfg.guided_color, cfg.ghost_opacity),
                  GHOST_TARGET: GhostStyle(cfg.target_color, cfg.target_opacity)}
        meshes = LinkMeshes(self.server, cfg.root, model, parts, ROBOT, ghosts, cfg.hand_body_prefix, cfg.shadows)
        self.stats.meshes_created += len(meshes.batches)
        log.info("scene: robot meshes %d parts, %d vertices, %d triangles per robot, %d batched handles", len(parts),
                 sum(len(p.vertices) for p in parts), sum(len(p.faces) for p in parts), len(meshes.batches))
        return meshes

    def _set_shown(self, ghost: str, shown: bool) -> None:
        self._shown[ghost] = shown
        self._layers[ghost].visible = shown
        if self.meshes is not None:
            self.meshes.set_visible(ghost, shown)

    def set_model(self, model: mujoco.MjModel) -> None:
        """Replace the model (another object was loaded): the only time meshes are created again."""
        self.remove()
        self._build(model)

    def remove(self) -> None:
        for layer in (self._static, *self._layers.values()):
            layer.remove()
        for h in (*self._arrows.values(), *self._labels.values(), *self._leaders.values()):
            h.remove()
        if self.meshes is not None:
            self.meshes.remove()
        self._layers.clear()
        self.nodes = {}

    # ---- per frame ---------------------------------------------------------------------------------
    def _set_robot_qpos(self, d: mujoco.MjData, pose: RobotPose) -> None:
        d.qpos[self._hand_adr] = np.asarray(pose.hand_q, float).reshape(-1)[: len(self._hand_adr)]
        if self._arm_adr is not None and pose.arm_q is not None:
            d.qpos[self._arm_adr] = np.asarray(pose.arm_q, float).reshape(-1)[: len(self._arm_adr)]
        if self._wrist_adr is not None and pose.hand_base_pos is not None and pose.hand_base_quat is not None:
            d.qpos[self._wrist_adr: self._wrist_adr + 3] = pose.hand_base_pos
            d.qpos[self._wrist_adr + 3: self._wrist_adr + 7] = _unit_quat(pose.hand_base_quat)
        if self._object_adr is not None and pose.object_pos is not None and pose.object_quat is not None:
            d.qpos[self._object_adr: self._object_adr + 3] = pose.object_pos
            d.qpos[self._object_adr + 3: self._object_adr + 7] = _unit_quat(pose.object_quat)

    def posed(self, layer: str) -> mujoco.MjData:
        """The MjData a layer (ROBOT, a ghost) was last posed with."""
        return self._data[layer]

    def primitive_instances(self, layer: str) -> dict[str, np.ndarray]:
        """Geom ids a layer draws as MuJoCo primitives, per batched shape ("static": table, mount, …), in the
        order of that shape's batched colours and poses."""
        drawn = self._static if layer == "static" else self._layers[layer]
        return {shape: np.asarray(inst.geom) for shape, inst in drawn.instances.items()}

    def hand_centre(self) -> np.ndarray:
        """The mean of the robot hand's geom positions, as last posed (the console aims its first view there)."""
        return self._data[ROBOT].geom_xpos[self._hand_geoms].mean(axis=0)

    def hand_base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and rotation matrix of the robot's hand base, as last posed."""
        d = self._data[ROBOT]
        return d.xpos[self._hand_base].copy(), d.xmat[self._hand_base].reshape(3, 3).copy()

    def update(
        self,
        robot: RobotPose,
        teleop_q: np.ndarray | None = None,
        guided_q: np.ndarray | None = None,
        keypoints: np.ndarray | None = None,
        input_offsets: np.ndarray | None = None,
        guided_offsets: np.ndarray | None = None,
        target: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """Re-pose everything for one frame; a ghost (or arrow set) given None is hidden.

        target: the task's target grasp (object pos, quat wxyz in the hand base frame, hand q), drawn as a third
        ghost (hand and object) on the robot's hand base.

        keypoints (8, 3) and offsets (T, 8, 3) are in the hand base frame; the arrows run from each fingertip to
        fingertip + arrow_scale · Δx at the end of the lookahead.
        """
        t0 = time.perf_counter()
        m = self.model
        rd = self._data[ROBOT]
        self._set_robot_qpos(rd, robot)
        mujoco.mj_kinematics(m, rd)
        with self.server.atomic():
            self._layers[ROBOT].pose(rd)
            base_pos, base_R = self.hand_base_pose()
            for name, q in ((GHOST_TELEOP, teleop_q), (GHOST_GUIDED, guided_q)):
                layer = self._layers[name]
                if q is None:
                    self._set_shown(name, False)
                    continue
                d = self._data[name]
                d.qpos[:] = rd.qpos
                d.qpos[self._hand_adr] = np.asarray(q, float).reshape(-1)[: len(self._hand_adr)]
                mujoco.mj_kinematics(m, d)
                layer.pose(d)
                self._set_shown(name, True)
            self._pose_target(target, rd, base_pos, base_R)
            if self.meshes is not None:
                self.meshes.pose(self._data)
            for name, offsets in ((GHOST_TELEOP, input_offsets), (GHOST_GUIDED, guided_offsets)):
                self._pose_arrows(name, keypoints, offsets, base_pos, base_R)
            tips = {name: self.label_tip(name if q is not None else ROBOT, name)
                    for name, q in ((GHOST_TELEOP, teleop_q), (GHOST_GUIDED, guided_q))}
            for name, at in self.label_anchors(tips).items():
                seg = np.array([[tips[name], at]], np.float32)
                last = self._label_seg.get(name)
                if last is not None and np.abs(seg - last).max() < self.cfg.label_move_m:
                    continue  # moved less than a few mm: not worth a message to every tab
                self._label_seg[name] = seg
                self._labels[name].position = at
                self._leaders[name].points = seg
        self.stats.frames += 1
        self.stats.last_update_ms = (time.perf_counter() - t0) * 1e3

    def label_tip(self, data_of: str, ghost: str) -> np.ndarray:
        """The fingertip a ghost's label hangs from (label_tips), on the ghost, or on the robot hand while hidden."""
        g = self._label_geoms[ghost]
        if g < 0:
            return self.hand_base_pose()[0]
        return self._data[data_of].geom_xpos[g].copy()

    def label_anchors(self, tips: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Where the labels go: label_lift_m above (teleop) and below (guided) the point between the two fingertips.
        One common point, not each its own tip: seen from above, the ring tip can sit higher on the screen than
        the index tip, and the split would flip."""
        mid = np.mean([tips[g] for g in GHOSTS], axis=0)
        return {g: mid + np.array([0.0, 0.0, self.cfg.label_lift_m[i]]) for i, g in enumerate(GHOSTS)}

    def _pose_target(self, target, rd: mujoco.MjData, base_pos: np.ndarray, base_R: np.ndarray) -> None:
        layer = self._layers[GHOST_TARGET]
        if target is None:
            self._set_shown(GHOST_TARGET, False)
            return
        obj_pos, obj_quat, hand_q = (np.asarray(x, float).reshape(-1) for x in target)
        d = self._data[GHOST_TARGET]
        d.qpos[:] = rd.qpos
        d.qpos[self._hand_adr] = hand_q[: len(self._hand_adr)]
        if self._object_adr is not None:
            R = base_R @ quat_to_matrix(_unit_quat(obj_quat))
            d.qpos[self._object_adr: self._object_adr + 3] = base_pos + base_R @ obj_pos
            d.qpos[self._object_adr + 3: self._object_adr + 7] = matrix_to_quat(R)
        mujoco.mj_kinematics(self.model, d)
        layer.pose(d)
        self._set_shown(GHOST_TARGET, True)

    def _pose_arrows(self, name: str, keypoints: np.ndarray | None, offsets: np.ndarray | None,
                     base_pos: np.ndarray, base_R: np.ndarray) -> None:
        h = self._arrows[name]
        if keypoints is None or offsets is None:
            if h.visible:
                h.visible = False
            return
        kp = np.asarray(keypoints, float).reshape(-1, 3)
        tip_rows = list(self.cfg.tip_keypoints)
        dx = np.asarray(offsets, float).reshape(-1, kp.shape[0], 3)[-1, tip_rows]  # end of the lookahead
        tips = kp[tip_rows]
        start = tips @ base_R.T + base_pos
        end = (tips + self.cfg.arrow_scale * dx) @ base_R.T + base_pos
        h.points = np.stack([start, end], axis=1).astype(np.float32)
        if not h.visible:
            h.visible = True

    def set_label(self, ghost: str, text: str) -> None:
        """The floating label of a ghost (GHOST_TELEOP or GHOST_GUIDED)."""
        h = self._labels[ghost]
        if h.text != text:
            h.text = text

    def label(self, ghost: str) -> str:
        return str(self._labels[ghost].text)

    def has_ghost(self, ghost: str) -> bool:
        """The ghost's layer exists (the target ghost: once the scene has an object)."""
        return ghost in self._layers

    def ghost_visible(self, ghost: str) -> bool:
        return self._shown[ghost]

    def ghost_geom_positions(self, ghost: str, posed_as: str | None = None) -> np.ndarray:
        """World positions of a ghost's hand geoms as last posed (tests measure label-to-ghost distances with it);
        `posed_as` another layer ("robot"): where those geoms are on that layer's pose (a hidden ghost's label
        hangs from the robot hand)."""
        return self._data[posed_as or ghost].geom_xpos[self._hand_geoms].copy()

    def legend_html(self) -> str:
        """HTML for the GUI legend: which colour is which."""
        def swatch(rgb: Rgb, alpha: float = 1.0) -> str:
            return (f'<span style="display:inline-block;width:0.9em;height:0.9em;border-radius:2px;'
                    f'background:rgba({rgb[0]},{rgb[1]},{rgb[2]},{alpha});margin-right:0.4em"></span>')
        c = self.cfg
        rows = [
            (swatch((60, 60, 60)), "robot hand (simulated, what is executed)"),
            (swatch(c.teleop_color, 0.6), "ghost: raw teleop command (retargeter output)"),
            (swatch(c.guided_color, 0.6), "ghost: DexGen-guided command (controller/action)"),
            (swatch(c.target_color, 0.6), "ghost: the task's target grasp (hand and object)"),
            (f'<span style="color:rgb{c.teleop_color};margin-right:0.4em">━</span>',
             f"fingertip motion commanded, Δx_input × {c.arrow_scale:g}"),
            (f'<span style="color:rgb{c.guided_color};margin-right:0.4em">━</span>',
             f"fingertip motion guided, Δx × {c.arrow_scale:g}"),
        ]
        body = "".join(f"<div>{s}{t}</div>" for s, t in rows)
        return f'<div id="dexgen-legend" style="font-size:0.85em;line-height:1.5">{body}</div>'


def _unit_quat(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float).reshape(4)
    n = np.linalg.norm(q)
    return q / n if n > 1e-9 else np.array([1.0, 0.0, 0.0, 0.0])
