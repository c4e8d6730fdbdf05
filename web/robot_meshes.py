"""The robot's own meshes: example-robot-data's Panda and Allegro URDFs (their links, joints and visual meshes), the
URDF's forward kinematics, and each drawn link as decimated single-colour parts fixed to a MuJoCo body of ours."""
from __future__ import annotations

import functools
import importlib.metadata
import json
import logging
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from controller.world import ARM_JOINT_NAMES, FINGERS, HAND_JOINT_NAMES
from controller.world.transforms import rpy_to_matrix

log = logging.getLogger(__name__)

ERD_DIST = "example-robot-data"
_ERD_SHARE = "cmeel.prefix/share/example-robot-data"  # where its wheel puts the robots (a cmeel package)
_PACKAGE_PREFIX = "package://example-robot-data/"
PANDA_URDF = "robots/panda_description/urdf/panda.urdf"
ALLEGRO_RIGHT_URDF = "robots/allegro_hand_description/urdf/allegro_right_hand.urdf"  # our hand is the right one
ALLEGRO_LEFT_URDF = "robots/allegro_hand_description/urdf/allegro_left_hand.urdf"

# URDF link → our MJCF body whose frame it is (tests/web/test_robot_meshes.py checks they coincide). Links fixed to
# one of these (the Allegro tips) ride on its body; links not reached (the Panda gripper: we mount the Allegro there
# instead) are not drawn.
PANDA_BODIES = {f"panda_link{i}": f"panda/link{i}" for i in range(8)}
NOT_DRAWN = ("panda_hand",)  # the Panda's gripper, fixed to its flange: our Allegro is mounted there instead
ALLEGRO_BODIES = {"palm_link": "allegro/hand_base"} | {
    f"link_{4 * f + k}.0": f"allegro/{finger}_link{k}" for f, finger in enumerate(FINGERS) for k in range(4)}
# URDF joint → our joint name, in the same order as HAND_JOINT_NAMES / ARM_JOINT_NAMES.
ALLEGRO_JOINTS = {f"joint_{i}.0": HAND_JOINT_NAMES[i] for i in range(16)}
PANDA_JOINTS = {f"panda_joint{i + 1}": ARM_JOINT_NAMES[i] for i in range(7)}


def erd_root() -> Path:
    """The folder holding example-robot-data's `robots/`; FileNotFoundError says how to install it."""
    try:
        dist = importlib.metadata.distribution(ERD_DIST)
    except importlib.metadata.PackageNotFoundError as exc:
        raise FileNotFoundError(f"{ERD_DIST} is not installed (pip install -e . pins it)") from exc
    root = Path(str(dist.locate_file(_ERD_SHARE)))
    if not (root / "robots").is_dir():
        raise FileNotFoundError(f"{ERD_DIST} is installed but {root / 'robots'} is missing")
    return root


def _transform(el: ET.Element | None) -> np.ndarray:
    t = np.eye(4)
    if el is not None:
        t[:3, :3] = rpy_to_matrix(*(float(x) for x in el.get("rpy", "0 0 0").split()))
        t[:3, 3] = [float(x) for x in el.get("xyz", "0 0 0").split()]
    return t


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    kind: str  # revolute, continuous, prismatic, fixed
    parent: str
    child: str
    origin: np.ndarray  # (4, 4) parent link → joint frame at q = 0
    axis: np.ndarray  # (3,) in the joint frame


@dataclass(frozen=True)
class UrdfVisual:
    link: str
    mesh: Path
    origin: np.ndarray  # (4, 4) link → mesh frame
    scale: np.ndarray  # (3,)
    rgb: tuple[int, int, int] | None  # the URDF material's colour; None: the mesh file's own


@dataclass
class Urdf:
    """The parts of a URDF this project reads: joints, and each link's mesh visuals."""

    name: str
    links: list[str]
    joints: dict[str, UrdfJoint]  # by child link
    visuals: list[UrdfVisual] = field(default_factory=list)

    @property
    def root(self) -> str:
        return next(link for link in self.links if link not in self.joints)


def _rgb(material: ET.Element | None, named: dict[str, tuple[int, int, int]]) -> tuple[int, int, int] | None:
    if material is None:
        return None
    color = material.find("color")
    if color is not None:
        rgba = [float(x) for x in color.get("rgba", "1 1 1 1").split()]
        rgb = tuple(int(round(255 * min(1.0, max(0.0, c)))) for c in rgba[:3])
        named[material.get("name", "")] = rgb  # type: ignore[assignment]
        return rgb  # type: ignore[return-value]
    return named.get(material.get("name", ""))


def parse_urdf(path: Path, package_root: Path | None = None) -> Urdf:
    """Read a URDF; `package://example-robot-data/…` mesh names resolve under package_root (erd_root())."""
    package_root = package_root or erd_root()
    root = ET.parse(path).getroot()
    named: dict[str, tuple[int, int, int]] = {}
    for m in root.findall("material"):
        _rgb(m, named)
    links = [link.get("name", "") for link in root.findall("link")]
    joints = {}
    for j in root.findall("joint"):
        axis = np.array([float(x) for x in (j.find("axis").get("xyz", "1 0 0") if j.find("axis") is not None
                                            else "1 0 0").split()])
        parent, child = j.find("parent").get("link", ""), j.find("child").get("link", "")
        joints[child] = UrdfJoint(j.get("name", ""), j.get("type", "fixed"), parent, child, _transform(j.find("origin")),
                                  axis / np.linalg.norm(axis))
    visuals = []
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            name = mesh.get("filename", "")
            file = package_root / name[len(_PACKAGE_PREFIX):] if name.startswith(_PACKAGE_PREFIX) \
                else (path.parent / name)
            scale = np.array([float(x) for x in mesh.get("scale", "1 1 1").split()])
            visuals.append(UrdfVisual(link.get("name", ""), file, _transform(vis.find("origin")), scale,
                                      _rgb(vis.find("material"), named)))
    return Urdf(root.get("name", ""), links, joints, visuals)


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def urdf_link_poses(urdf: Urdf, q: Mapping[str, float], base: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Forward kinematics: each link's (4, 4) pose in the frame of `base` (the root link's pose; identity)."""
    poses = {urdf.root: np.eye(4) if base is None else np.asarray(base, float)}

    def pose(link: str) -> np.ndarray:
        if link not in poses:
            j = urdf.joints[link]
            t = pose(j.parent) @ j.origin
            motion = np.eye(4)
            if j.kind in ("revolute", "continuous"):
                motion[:3, :3] = _axis_angle(j.axis, float(q.get(j.name, 0.0)))
            elif j.kind == "prismatic":
                motion[:3, 3] = j.axis * float(q.get(j.name, 0.0))
            poses[link] = t @ motion
        return poses[link]

    for link in urdf.links:
        pose(link)
    return poses


def anchor_link(urdf: Urdf, link: str, bodies: Mapping[str, str]) -> tuple[str, np.ndarray] | None:
    """The mapped link a link is fixed to (itself, or up through fixed joints) and the fixed transform from it."""
    offset = np.eye(4)
    while link not in bodies:
        j = urdf.joints.get(link)
        if j is None or j.kind != "fixed":
            return None
        offset = j.origin @ offset
        link = j.parent
    return link, offset


@dataclass(frozen=True)
class MeshPart:
    """One colour of one link's visual mesh, in the frame of the MuJoCo body it is fixed to."""

    key: str  # mesh file and colour: parts with one key share geometry (the three long fingers)
    body: str  # MJCF body name
    offset: np.ndarray  # (4, 4) body → mesh vertices' frame
    vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) uint32
    rgb: tuple[int, int, int]


# The Panda's collada files hold many materials, a few faces each (LEDs, logos): seen from a metre away they are its
# white shells and dark joint caps, so each face takes the nearer of these two and a link is at most two parts.
PALETTE = ((232, 234, 236), (60, 60, 64))


def _nearest(rgb: np.ndarray) -> int:
    return int(np.argmin([np.sum((np.asarray(p, float) - rgb) ** 2) for p in PALETTE]))


@functools.lru_cache(maxsize=64)
def load_mesh_parts(path: Path, max_faces: int, rgb: tuple[int, int, int] | None) -> tuple[
        tuple[np.ndarray, np.ndarray, tuple[int, int, int]], ...]:
    """A mesh file as (vertices, faces, colour) per colour, merged and decimated to about max_faces in all.

    The URDF's colour (rgb) paints the whole mesh when given (the Allegro's STLs carry none); otherwise each face
    takes the nearest PALETTE colour of its material (the Panda's collada files). Cached per process: an object
    change rebuilds the scene but never reloads a file.
    """
    import fast_simplification
    import trimesh

    scene = trimesh.load(str(path), force="scene")
    groups: dict[int | None, list[trimesh.Trimesh]] = {}
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        mesh = scene.geometry[geom_name].copy()
        mesh.apply_transform(transform)
        if rgb is not None:
            key = None
        else:
            material = getattr(mesh.visual, "material", None)
            color = getattr(material, "main_color", None)
            key = _nearest(np.asarray(color[:3] if color is not None else PALETTE[0], float))
        groups.setdefault(key, []).append(trimesh.Trimesh(mesh.vertices, mesh.faces, process=False))
    total = sum(len(m.faces) for ms in groups.values() for m in ms)
    parts = []
    for key, meshes in sorted(groups.items(), key=lambda kv: -1 if kv[0] is None else kv[0]):
        mesh = trimesh.util.concatenate(meshes)
        mesh.merge_vertices()
        v, f = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)
        target = max(32, int(max_faces * len(f) / max(1, total)))
        if len(f) > target:
            v, f = fast_simplification.simplify(v, f, target_reduction=1.0 - target / len(f))
        parts.append((np.asarray(v, np.float32), np.asarray(f, np.uint32), rgb if key is None else PALETTE[key]))
    return tuple(parts)


@functools.lru_cache(maxsize=4)
def _urdf(rel: str) -> Urdf:
    return parse_urdf(erd_root() / rel)


def robot_mesh_parts(model: mujoco.MjModel, arm_max_faces: int = 1500, hand_max_faces: int = 600,
                     cache_dir: str | Path | None = None) -> list[MeshPart]:
    """Every drawn link of the robot in `model` (the Allegro, and the Panda where the model has it) as MeshParts.

    cache_dir: the parts are kept there once made (one .npz per robot and face budget), so a console (re)start reads
    them back in milliseconds instead of parsing collada and decimating (≈ 2 s). Raises FileNotFoundError without
    example-robot-data; a model without the Allegro bodies gets no parts.
    """
    robots = [(rel, bodies, budget) for rel, bodies, budget in ((ALLEGRO_RIGHT_URDF, ALLEGRO_BODIES, hand_max_faces),
                                                                (PANDA_URDF, PANDA_BODIES, arm_max_faces))
              if all(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) >= 0 for b in bodies.values())]
    if not robots:
        return []
    version = importlib.metadata.version(ERD_DIST)
    tag = "+".join(f"{Path(rel).stem}-f{budget}" for rel, _, budget in robots)
    cache = None if cache_dir is None else Path(cache_dir) / f"{tag}-erd{version}-v{_CACHE_FORMAT}.npz"
    if cache is not None and cache.is_file():
        try:
            return _read_parts(cache)
        except (OSError, ValueError, KeyError) as exc:
            log.warning("scene: mesh cache %s unreadable (%s); rebuilding it", cache, exc)
    parts: list[MeshPart] = []
    for rel, bodies, budget in robots:
        urdf = _urdf(rel)
        for vis in urdf.visuals:
            anchor = None if vis.link in NOT_DRAWN else anchor_link(urdf, vis.link, bodies)
            if anchor is None:
                continue
            link, fixed = anchor
            offset = fixed @ vis.origin
            for v, f, rgb in load_mesh_parts(vis.mesh, budget, vis.rgb):
                parts.append(MeshPart(f"{vis.mesh.name}:{rgb}", bodies[link], offset,
                                      (v * vis.scale).astype(np.float32), f, rgb))
    if cache is not None:
        try:
            _write_parts(cache, parts)
        except OSError as exc:
            log.warning("scene: cannot write the mesh cache %s (%s)", cache, exc)
    return parts


_CACHE_FORMAT = 2


def _write_parts(path: Path, parts: list[MeshPart]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps([{"key": p.key, "body": p.body, "rgb": list(p.rgb), "nv": len(p.vertices), "nf": len(p.faces)}
                       for p in parts])
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, meta=np.array(meta), offsets=np.stack([p.offset for p in parts]),
             vertices=np.concatenate([p.vertices for p in parts]), faces=np.concatenate([p.faces for p in parts]))
    tmp.replace(path)  # whole or not at all: a reader never sees half a file


def _read_parts(path: Path) -> list[MeshPart]:
    with np.load(path, allow_pickle=False) as z:
        meta, offsets, vertices, faces = json.loads(str(z["meta"])), z["offsets"], z["vertices"], z["faces"]
    parts, v0, f0 = [], 0, 0
    for i, m in enumerate(meta):
        parts.append(MeshPart(m["key"], m["body"], offsets[i], vertices[v0:v0 + m["nv"]], faces[f0:f0 + m["nf"]],
                              tuple(m["rgb"])))
        v0, f0 = v0 + m["nv"], f0 + m["nf"]
    if v0 != len(vertices) or f0 != len(faces):
        raise ValueError("part sizes do not add up")
    return parts
