"""Physics-verified exploration: grow a tree of held states by random joint-target actions, keeping only held steps."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from controller.vocabulary import MODE_PRECISION_ROTATION
from controller.world import (
    HAND_Q_LOWER,
    HAND_Q_UPPER,
    PALM_UP_QUAT,
    PROPRIO_STEP_DIM,
    RandomizationConfig,
    World,
    WorldConfig,
)
from controller.world.transforms import (
    axis_angle_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_to_matrix,
    quat_to_rotvec,
)

from .held import HandObjectProbe, HeldTestConfig, Verdict, check_held, grasp_ok, vec_norm
from .seeds import GraspSeed
from .shards import FIELDS

log = logging.getLogger(__name__)

ORIENTATIONS: tuple[str, ...] = ("up", "side", "down")  # palm normal up, horizontal, down
PRECISION_OBJECTS: tuple[str, ...] = ("pen", "screwdriver", "syringe")  # objects whose axial rotations get mode 1
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION  # full physics + ctrl + applied forces + mocap + warmstart


@dataclass
class ExplorationConfig:
    """How a tree grows: node choice, actions, wrist motion, seeds, labels (defaults measured in docs/data.md)."""

    action_scale_rad: float = 0.2  # joint-target perturbation U(±scale) per joint per step
    p_grasp_bias: float = 0.15  # chance an action moves the targets toward a nearby seed grasp
    grasp_step_fraction: float = 0.3  # ... by this fraction of the way (clipped to ±action_scale)
    p_uniform: float = 0.5  # start a chain at a uniformly chosen node; else RRT: node nearest a random orientation
    p_precision_target: float = 0.5  # precision objects: RRT target = a node's pose turned about the object axis
    max_chain: int = 20  # consecutive expansions from one chosen node before choosing again
    max_node_failures: int = 4  # a node whose expansions failed this often is no longer chosen
    max_roots: int = 50  # a tree whose nodes all died restarts from another seed grasp, up to this many roots
    seed_tries: int = 32  # seed grasps tried (placed and settled) for a tree start or restart
    failure_scale_decay: float = 0.5  # after each failed expansion of a node, its next actions are this much smaller
    wrist_angular_speed_rps: float = 0.2  # std of the random wrist angular velocity, per axis
    wrist_linear_speed_mps: float = 0.02  # std of the random wrist velocity, per axis
    max_wrist_tilt_rad: float = 0.5  # wrist stays within this of the tree's palm orientation
    max_wrist_offset_m: float = 0.05  # ... and within this of its start position
    initial_tilt_rad: float = 0.3  # random tilt of the tree's palm orientation about a random axis
    settle_s: float = 0.5  # a seed grasp is settled (wrist fixed) this long before the tree starts
    seed_squeeze_rad: float = 0.1  # cache seeds without targets: flexion targets this far past the positions
    drop_filter_steps: int = 20  # a chain that ends in a drop loses its last 20 steps (2 s)
    precision_min_rotation_rad: float = 0.03  # mode 1: axial rotation over the two steps at least this ...
    precision_max_off_axis_ratio: float = 0.5  # ... with off-axis rotation at most this fraction of it ...
    precision_max_translation_m: float = 0.005  # ... and the object staying in place
    randomize: bool = True  # domain randomization (the paper's table) on
    # Sparse constraint Jacobian for the explorer's model: the same physics to round-off (≤ 3e-14 m over a period,
    # measured) but ≈ 1.5× faster per step for these grasps than MuJoCo's "auto" (dense below nv = 60) choice.
    sparse_jacobian: bool = True
    held: HeldTestConfig = field(default_factory=HeldTestConfig)


def palm_quat(orientation: str, rng: np.random.Generator, tilt_rad: float) -> np.ndarray:
    """World quaternion of the wrist for a palm orientation class, with a random tilt of up to `tilt_rad`."""
    if orientation == "up":
        roll = 0.0
    elif orientation == "side":
        roll = float(rng.choice([-1.0, 1.0])) * np.pi / 2  # thumb underneath or on top
    elif orientation == "down":
        roll = np.pi
    else:
        raise ValueError(f"unknown palm orientation {orientation!r}; known: {ORIENTATIONS}")
    # Rolling about the world x axis (the finger direction of PALM_UP_QUAT) turns the palm normal over.
    quat = quat_multiply(axis_angle_to_quat([1, 0, 0], roll), PALM_UP_QUAT)
    axis = rng.normal(size=3)
    return quat_multiply(axis_angle_to_quat(axis, rng.uniform(0, tilt_rad)), quat)


def _random_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _mocap_path(pos0: np.ndarray, quat0: np.ndarray, pos1: np.ndarray, quat1: np.ndarray, ends: np.ndarray,
                substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """Mocap targets at the end of each check interval: linear in position, normalized lerp of the quaternion."""
    s = (ends / substeps)[:, None]
    qm = quat0 + (quat1 - quat0) * s
    return pos0 + (pos1 - pos0) * s, qm / np.sqrt(np.einsum("ij,ij->i", qm, qm))[:, None]


class Tree:
    """Nodes are held states; node i was reached from parent[i] by one control period with target[i]."""

    def __init__(self, capacity: int, nstate: int) -> None:
        self.capacity = capacity
        self.n = 0
        self.state = np.empty((capacity, nstate))
        self.hist = np.empty((capacity, 4 * PROPRIO_STEP_DIM), np.float32)
        self.keypoints = np.empty((capacity, 8, 3))  # true keypoints (site positions) in the hand frame
        self.target = np.empty((capacity, 16))  # commanded target of the step that led here (root: seed target)
        self.ctrl = np.empty((capacity, 16))  # executed (noisy) ctrl of that step, for replay
        self.force = np.zeros((capacity, 3))  # random force on the object during that step
        self.obj_pos = np.empty((capacity, 3))  # object pose in the hand frame
        self.obj_quat = np.empty((capacity, 4))
        self.wrist = np.empty((capacity, 7))  # hand base world pose (pos, wxyz)
        self.mocap = np.empty((capacity, 7))  # wrist (mocap) target at the end of the step that led here
        self.contact_bits = np.zeros(capacity, np.int64)
        self.parent = np.full(capacity, -1, np.int64)
        self.depth = np.zeros(capacity, np.int64)
        self.failures = np.zeros(capacity, np.int64)
        self.alive = np.zeros(capacity, bool)
        self.drop_flag = np.zeros(capacity, bool)
        self.stats: dict[str, int] = {"attempts": 0, "kept": 0, "drops": 0, "chains": 0, "chains_dropped": 0,
                                      "roots": 1}
        for v in Verdict:
            self.stats[f"reject_{v.name.lower()}"] = 0
        self.object_name = ""
        self.orientation = ""
        self.palm_quat = np.array([1.0, 0, 0, 0])
        self.start_wrist_pos = np.zeros(3)

    def add(self) -> int:
        if self.n >= self.capacity:
            raise RuntimeError("tree is full")
        self.n += 1
        return self.n - 1


class Explorer:
    """Grows exploration trees for one object on the mocap wrist (one World reused, re-randomized per tree)."""

    def __init__(self, object_name: str, cfg: ExplorationConfig | None = None,
                 seeds: list[GraspSeed] | None = None) -> None:
        self.cfg = cfg or ExplorationConfig()
        self.object_name = object_name
        self.world = World(WorldConfig(with_arm=False, object_name=object_name,
                                       randomization=RandomizationConfig(enabled=self.cfg.randomize)))
        self.model, self.data = self.world.model, self.world.data
        if self.cfg.sparse_jacobian:
            self.model.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
        self.probe = HandObjectProbe(self.model, self.data)
        self.nstate = mujoco.mj_stateSize(self.model, STATE_SPEC)
        self.substeps = self.world.substeps_per_control
        self.check_every = max(1, min(self.cfg.held.check_every_substeps, self.substeps))
        self.dt_s = self.model.opt.timestep
        # Substeps between held checks (the last piece may be shorter) and the substep each piece ends at.
        self._chunks = [min(self.check_every, self.substeps - done) for done in range(0, self.substeps, self.check_every)]
        self._chunk_ends = np.cumsum(self._chunks)
        self.set_seeds(seeds or [])
        self.precision = object_name in PRECISION_OBJECTS
        self.rng = np.random.default_rng(0)
        self._obs_bias = np.zeros(16)

    def set_seeds(self, seeds: list[GraspSeed]) -> None:
        """The grasps trees start from (and actions are biased toward)."""
        self.seeds = list(seeds)
        self._seed_targets = np.array([s.target(self.cfg.seed_squeeze_rad) for s in self.seeds]).reshape(-1, 16)

    # ---- tree start ----------------------------------------------------------------------------
    def start_tree(self, seed: int, orientation: str, capacity: int, max_seed_tries: int | None = None) -> Tree | None:
        """Randomize the world (`seed`), place a seed grasp at the palm orientation, settle, check it holds.

        Returns a tree holding the root, or None if no seed held at this orientation after `max_seed_tries`.
        """
        if not self.seeds:
            raise ValueError(f"{self.object_name}: no grasp seeds to start from")
        rng = self.rng = np.random.default_rng(seed)
        for _ in range(max_seed_tries or self.cfg.seed_tries):
            quat = palm_quat(orientation, rng, self.cfg.initial_tilt_rad)
            wrist_pos = np.array([0.45, 0.0, 0.55]) + rng.uniform(-0.02, 0.02, size=3)
            target = self._place_seed(wrist_pos, quat, randomize=True)
            if target is None:
                continue
            tree = Tree(capacity, self.nstate)
            tree.object_name, tree.orientation, tree.palm_quat = self.object_name, orientation, quat
            tree.start_wrist_pos = wrist_pos
            w = self.world
            self._obs_bias = w.episode.joint_obs_bias if w.episode is not None else np.zeros(16)
            self._force_scale = w.episode.random_force_scale if w.episode is not None else 0.0
            self._add_root(tree, target)
            return tree
        return None

    def restart(self, tree: Tree, max_seed_tries: int | None = None) -> bool:
        """Add a new root to a tree whose nodes all died: another seed grasp at the tree's wrist pose, with the same
        domain-randomization draw (so every node of the tree was simulated with one model). False if none held."""
        for _ in range(max_seed_tries or self.cfg.seed_tries):
            target = self._place_seed(tree.start_wrist_pos, tree.palm_quat, randomize=False)
            if target is not None:
                self._add_root(tree, target)
                tree.stats["roots"] += 1
                return True
        return False

    def _place_seed(self, wrist_pos: np.ndarray, quat: np.ndarray, randomize: bool) -> np.ndarray | None:
        """Put a random seed grasp in the hand at this wrist pose and settle it; its targets if it holds, else None."""
        w, cfg, rng = self.world, self.cfg, self.rng
        grasp = self.seeds[int(rng.integers(len(self.seeds)))]
        obj_pos = wrist_pos + quat_to_matrix(quat) @ grasp.object_pos_in_hand
        obj_quat = quat_multiply(quat, grasp.object_quat_in_hand)
        w.reset(seed=int(rng.integers(2**31)), hand_q=grasp.hand_q, object_pose=(obj_pos, obj_quat),
                wrist_pose=(wrist_pos, quat), randomize=randomize)
        target = w.set_hand_target(grasp.target(cfg.seed_squeeze_rad))
        self.data.xfrc_applied[:] = 0.0  # settle without the random force; exploration steps add it
        for _ in range(max(1, round(cfg.settle_s / w.cfg.control_dt_s))):
            w.step()
            if not self._settled_ok():
                return None
        return target

    def _add_root(self, tree: Tree, target: np.ndarray) -> None:
        i = tree.add()
        self._record_node(tree, i, target, target, np.zeros(3))
        tree.hist[i] = self.world.history.flat()
        tree.alive[i] = True

    def _settled_ok(self) -> bool:
        bits, touching = self.probe.contact_bits()
        pos, _ = self.probe.object_in_hand()
        return touching and grasp_ok(bits, self.cfg.held) and self.probe.palm_distance(pos) < self.cfg.held.max_palm_distance_m

    def _record_node(self, tree: Tree, i: int, target: np.ndarray, ctrl: np.ndarray, force: np.ndarray) -> None:
        d, p = self.data, self.probe
        mujoco.mj_getState(self.model, d, tree.state[i], STATE_SPEC)
        q = d.qpos[p.hand_qadr]
        tree.keypoints[i] = self.world.kinematics.keypoints(q)
        tree.target[i] = target
        tree.ctrl[i] = ctrl
        tree.force[i] = force
        tree.obj_pos[i], tree.obj_quat[i] = p.object_in_hand()
        tree.wrist[i] = d.qpos[p.wrist_qadr : p.wrist_qadr + 7]
        tree.mocap[i, :3], tree.mocap[i, 3:] = d.mocap_pos[p.mocap], d.mocap_quat[p.mocap]
        tree.contact_bits[i] = p.contact_bits()[0]

    # ---- growth --------------------------------------------------------------------------------
    def grow(self, tree: Tree, max_nodes: int | None = None, max_attempts: int | None = None,
             deadline: float | None = None) -> Tree:
        """Expand until the tree has `max_nodes` nodes, `max_attempts` expansions were tried, or `deadline`."""
        cfg = self.cfg
        max_nodes = min(max_nodes or tree.capacity, tree.capacity)
        max_attempts = max_attempts or 20 * max_nodes
        chain_node, chain = -1, []
        while tree.n < max_nodes and tree.stats["attempts"] < max_attempts:
            if deadline is not None and tree.stats["attempts"] % 16 == 0 and time.monotonic() > deadline:
                break
            if chain_node < 0 or len(chain) >= cfg.max_chain:
                chain_node = self._select(tree)
                if chain_node < 0:
                    # Every node is retired (fragile grasps, e.g. the tools): start again from another seed.
                    if tree.stats["roots"] >= cfg.max_roots or not self.restart(tree):
                        break
                    chain_node = tree.n - 1
                chain = []
                tree.stats["chains"] += 1
            child, verdict = self.expand(tree, chain_node)
            tree.stats["attempts"] += 1
            if child >= 0:
                tree.stats["kept"] += 1
                chain.append(child)
                chain_node = child
                continue
            tree.stats[f"reject_{verdict.name.lower()}"] += 1
            tree.failures[chain_node] += 1
            if tree.failures[chain_node] >= cfg.max_node_failures:
                tree.alive[chain_node] = False
            if verdict == Verdict.DROPPED:
                # The paper's filter: the steps leading to a drop are not trusted as data (nor expanded again).
                tree.stats["drops"] += 1
                tree.stats["chains_dropped"] += 1
                flagged = chain[-cfg.drop_filter_steps:]
                tree.drop_flag[flagged] = True
                tree.alive[flagged] = False
            chain_node = -1
        return tree

    def _select(self, tree: Tree) -> int:
        """Uniform over live nodes, or RRT: the live node whose in-hand object orientation is nearest a target."""
        alive = np.flatnonzero(tree.alive[: tree.n])
        if alive.size == 0:
            return -1
        rng = self.rng
        if rng.random() < self.cfg.p_uniform:
            return int(rng.choice(alive))
        if self.precision and rng.random() < self.cfg.p_precision_target:
            # Precision rotation: aim at a small turn about the object's own long (body x) axis.
            base = tree.obj_quat[int(rng.choice(alive))]
            turn = axis_angle_to_quat([1.0, 0, 0], rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.4))
            target = quat_multiply(base, turn)
        else:
            target = _random_quat(rng)
        return int(alive[np.argmax(np.abs(tree.obj_quat[alive] @ target))])

    def sample_action(self, tree: Tree, node: int) -> np.ndarray:
        """The next hand target from `node`: a uniform step (shrunk by the node's failures), biased toward a seed grasp."""
        cfg, rng = self.cfg, self.rng
        base = tree.target[node]
        scale = cfg.action_scale_rad * cfg.failure_scale_decay ** tree.failures[node]
        if len(self._seed_targets) and rng.random() < cfg.p_grasp_bias:
            # Toward one of the three seed grasps nearest the current targets: explores between known grasps.
            dist = np.linalg.norm(self._seed_targets - base, axis=1)
            near = np.argsort(dist)[:3]
            goal = self._seed_targets[int(rng.choice(near))]
            step = np.clip(cfg.grasp_step_fraction * (goal - base), -scale, scale)
            target = base + step + rng.uniform(-scale / 2, scale / 2, size=16)
        else:
            target = base + rng.uniform(-scale, scale, size=16)
        return np.clip(target, HAND_Q_LOWER, HAND_Q_UPPER)

    def _sample_wrist(self, tree: Tree, node: int, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Slow random wrist motion, pulled back when it strays from the tree's palm orientation or position."""
        cfg, rng = self.cfg, self.rng
        pos, quat = tree.wrist[node, :3], tree.wrist[node, 3:]
        omega = rng.normal(0.0, cfg.wrist_angular_speed_rps, size=3)
        # The world-frame rotation back to the nominal palm orientation.
        off = quat_to_rotvec(quat_multiply(tree.palm_quat, quat_conjugate(quat)))
        n_off = vec_norm(off)
        if n_off > cfg.max_wrist_tilt_rad:
            omega += off / n_off * 2 * cfg.wrist_angular_speed_rps
        vel = rng.normal(0.0, cfg.wrist_linear_speed_mps, size=3)
        back = tree.start_wrist_pos - pos
        n_back = vec_norm(back)
        if n_back > cfg.max_wrist_offset_m:
            vel += back / n_back * 2 * cfg.wrist_linear_speed_mps
        n_omega = vec_norm(omega)
        angle = n_omega * dt_s
        if angle < 1e-12:
            new_quat = quat
        else:
            half = angle / 2  # axis_angle_to_quat(omega, angle), inlined
            new_quat = quat_multiply(np.concatenate([[math.cos(half)], math.sin(half) * (omega / n_omega)]), quat)
        return pos + vel * dt_s, new_quat / vec_norm(new_quat)

    def expand(self, tree: Tree, node: int) -> tuple[int, Verdict]:
        """One physics-verified step from `node`: returns (child index, HELD) or (-1, the failed verdict)."""
        m, d, p, cfg, rng = self.model, self.data, self.probe, self.cfg, self.rng
        mujoco.mj_setState(m, d, tree.state[node], STATE_SPEC)
        target = self.sample_action(tree, node)
        dr = self.world.cfg.randomization
        if cfg.randomize:
            ctrl = np.clip(target + rng.normal(0.0, dr.action_noise_std, size=16), HAND_Q_LOWER, HAND_Q_UPPER)
            # The paper's random force on the object: decays each period, redrawn with probability p.
            force = tree.force[node] * dr.random_force_decay
            if rng.random() < dr.random_force_prob:
                scale = self._force_scale * (m.body_mass[p.obj_body] if dr.random_force_mass_scaled else 1.0)
                force = rng.normal(size=3) * scale
        else:
            ctrl, force = target, np.zeros(3)
        d.ctrl[p.hand_act] = ctrl
        d.xfrc_applied[p.obj_body, :3] = force
        period_s = self.substeps * self.dt_s
        pos0, quat0 = tree.wrist[node, :3].copy(), tree.wrist[node, 3:].copy()
        pos1, quat1 = self._sample_wrist(tree, node, period_s)
        start_pos, start_quat = tree.obj_pos[node], tree.obj_quat[node]
        prev_pos, prev_quat = start_pos, start_quat
        # The mocap target moves in pieces of one check interval; the weld smooths it for the hand.
        mpos, mquat = _mocap_path(pos0, quat0, pos1, quat1, self._chunk_ends, self.substeps)
        mocap_pos, mocap_quat, held_cfg = d.mocap_pos[p.mocap], d.mocap_quat[p.mocap], cfg.held
        last = len(self._chunks) - 1
        for k, n in enumerate(self._chunks):
            mocap_pos[:] = mpos[k]
            mocap_quat[:] = mquat[k]
            mujoco.mj_step(m, d, nstep=n)
            verdict, prev_pos, prev_quat, _ = check_held(
                p, held_cfg, start_pos, start_quat, prev_pos, prev_quat, n * self.dt_s, final=k == last)
            if verdict != Verdict.HELD:
                return -1, verdict
        child = tree.add()
        self._record_node(tree, child, target, ctrl, force)
        tree.parent[child] = node
        tree.depth[child] = tree.depth[node] + 1
        tree.alive[child] = True
        tree.hist[child, :-PROPRIO_STEP_DIM] = tree.hist[node, PROPRIO_STEP_DIM:]
        tree.hist[child, -PROPRIO_STEP_DIM:] = self._observe(target)
        return child, Verdict.HELD

    def _observe(self, target: np.ndarray) -> np.ndarray:
        """One proprioception step as World.observation makes it: noisy joints, FK keypoints, target, error."""
        q = self.data.qpos[self.probe.hand_qadr]
        if self.cfg.randomize:
            q = q + self._obs_bias + self.rng.normal(0.0, self.world.cfg.randomization.joint_obs_noise_white_std, size=16)
        kp = self.world.kinematics.keypoints(q)
        return np.concatenate([kp.ravel(), q, target, target - q]).astype(np.float32)

    def replay(self, tree: Tree, child: int) -> np.ndarray:
        """Re-simulate the step parent(child) -> child from the saved parent state; returns the resulting state."""
        m, d, p = self.model, self.data, self.probe
        node = int(tree.parent[child])
        mujoco.mj_setState(m, d, tree.state[node], STATE_SPEC)
        d.ctrl[p.hand_act] = tree.ctrl[child]
        d.xfrc_applied[p.obj_body, :3] = tree.force[child]
        pos0, quat0 = tree.wrist[node, :3], tree.wrist[node, 3:]
        pos1, quat1 = tree.mocap[child, :3], tree.mocap[child, 3:]
        mpos, mquat = _mocap_path(pos0, quat0, pos1, quat1, self._chunk_ends, self.substeps)
        for k, n in enumerate(self._chunks):
            d.mocap_pos[p.mocap] = mpos[k]
            d.mocap_quat[p.mocap] = mquat[k]
            mujoco.mj_step(m, d, nstep=n)
        out = np.empty(self.nstate)
        mujoco.mj_getState(m, d, out, STATE_SPEC)
        return out

    def hold_check(self, tree: Tree, nodes: np.ndarray, seconds: float = 1.0) -> dict[str, float]:
        """How strict the held test is: from kept nodes, keep the same targets (wrist still, no new random force)
        for `seconds` and report the fraction still held (strict contacts) and still in hand (within 2 cm, touching)."""
        m, d, p = self.model, self.data, self.probe
        strict = loose = 0
        for node in nodes:
            mujoco.mj_setState(m, d, tree.state[node], STATE_SPEC)
            d.ctrl[p.hand_act] = tree.target[node]
            d.xfrc_applied[p.obj_body, :3] = 0.0
            mujoco.mj_step(m, d, nstep=int(round(seconds / self.dt_s)))
            pos, _ = p.object_in_hand()
            bits, touching = p.contact_bits()
            near = float(np.linalg.norm(pos - tree.obj_pos[node])) < 0.02
            loose += bool(touching and near)
            strict += bool(near and grasp_ok(bits, self.cfg.held))
        n = max(len(nodes), 1)
        return {"still_held_strict": strict / n, "still_in_hand": loose / n, "checked": len(nodes)}

    # ---- labels --------------------------------------------------------------------------------
    def samples(self, tree: Tree, tree_id: int, object_id: int) -> dict[str, np.ndarray]:
        """Training rows (g, p, c): every node c whose parent p has a parent g gives state at g and Δx over 2 steps."""
        n = tree.n
        c = np.arange(n)
        par = tree.parent[:n]
        has_p = par >= 0
        gp = np.full(n, -1)
        gp[has_p] = tree.parent[par[has_p]]
        c = c[gp >= 0]
        p_, g = par[c], gp[gp >= 0]
        kp = tree.keypoints
        offsets = np.stack([kp[p_] - kp[g], kp[c] - kp[g]], axis=1)
        targets = np.stack([tree.target[p_], tree.target[c]], axis=1)
        mode = self._modes(tree, g, c)
        return {
            "state": tree.hist[g],
            "mode": mode.astype(np.int8),
            "keypoint_offsets": offsets.astype(np.float32),
            "hand_q_target": targets.astype(np.float32),
            "object_id": np.full(len(c), object_id, np.int16),
            "tree_id": np.full(len(c), tree_id, np.int64),
            "node_id": c.astype(np.int32),
            "wrist_pose": tree.wrist[g].astype(np.float32),
            "object_pose_in_hand": np.concatenate([tree.obj_pos[g], tree.obj_quat[g]], axis=1).astype(np.float32),
            "palm_orientation": np.full(len(c), ORIENTATIONS.index(tree.orientation), np.int8),
            "drop_flag": (tree.drop_flag[g] | tree.drop_flag[p_] | tree.drop_flag[c]).astype(np.uint8),
        }

    def empty_samples(self) -> dict[str, np.ndarray]:
        """Zero rows with the shard schema (a unit whose tree could not start)."""
        return {k: np.zeros((0, *shape), dtype) for k, (dtype, shape) in FIELDS.items()}

    def _modes(self, tree: Tree, g: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Mode 1 (precision rotation): a precision object turning about its own axis in place over the 2 steps."""
        mode = np.zeros(len(c), np.int64)
        if not self.precision:
            return mode
        cfg = self.cfg
        for k, (a, b) in enumerate(zip(g, c)):
            # The turn from a to b in the object's body frame.
            rel = quat_to_rotvec(quat_multiply(quat_conjugate(tree.obj_quat[a]), tree.obj_quat[b]))
            axial, off = abs(rel[0]), float(np.linalg.norm(rel[1:]))
            moved = float(np.linalg.norm(tree.obj_pos[b] - tree.obj_pos[a]))
            if (axial >= cfg.precision_min_rotation_rad and off <= cfg.precision_max_off_axis_ratio * axial
                    and moved <= cfg.precision_max_translation_m):
                mode[k] = MODE_PRECISION_ROTATION
        return mode
