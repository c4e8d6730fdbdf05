"""Closed-form forward kinematics and site Jacobians of serial hinge chains, read generically from a MuJoCo model.

A hand is a few disjoint serial chains (fingers) hanging from one base body. Every chain is padded to the same
number of joints so that FK of all fingers is a handful of batched numpy operations: per joint a rotation
about its (local) z axis, per depth one batched 4×4 product. For a revolute joint k the Jacobian column of a point x is
ω_k × (x − o_k) (world axis ω_k, joint origin o_k), so Jacobians come with FK at almost no extra cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from controller.world.transforms import quat_to_matrix


@dataclass(frozen=True)
class ChainInfo:
    """What was read from the model: per chain its joint names, and per site (chain, depth)."""

    chains: tuple[tuple[str, ...], ...]
    site_chain: tuple[int, ...]
    site_depth: tuple[int, ...]


class ChainKinematics:
    """FK and Jacobians of `sites` (base-frame positions) as functions of the joints `joint_names` (q order)."""

    def __init__(self, model: mujoco.MjModel, base_body: str, joint_names: tuple[str, ...] | list[str],
                 sites: tuple[str, ...] | list[str]) -> None:
        self.joint_names = tuple(joint_names)
        self.site_names = tuple(sites)
        n = len(self.joint_names)
        self.n_joints = n
        base_id = _named(model, mujoco.mjtObj.mjOBJ_BODY, base_body)
        joint_ids = [_named(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in self.joint_names]
        q_index_of_joint = {jid: i for i, jid in enumerate(joint_ids)}
        self.q_lower = np.empty(n)
        self.q_upper = np.empty(n)
        for i, jid in enumerate(joint_ids):
            if int(model.jnt_type[jid]) != int(mujoco.mjtJoint.mjJNT_HINGE):
                raise ValueError(f"joint {self.joint_names[i]!r} is not a hinge; only revolute chains are supported")
            lo, hi = model.jnt_range[jid] if model.jnt_limited[jid] else (-np.pi, np.pi)
            self.q_lower[i], self.q_upper[i] = lo, hi

        # Per site: the list of "steps" from the base body down to the site's body. A step is a fixed transform
        # followed by a joint rotation (or none for the final site offset).
        paths: list[list[int]] = []  # joint ids, base → site
        fixed: list[list[tuple[np.ndarray, np.ndarray]]] = []  # (R, p) before each joint, then the site offset
        axes: list[list[np.ndarray]] = []
        for s in self.site_names:
            sid = _named(model, mujoco.mjtObj.mjOBJ_SITE, s)
            bodies = []
            b = int(model.site_bodyid[sid])
            while b != base_id:
                if b == 0:
                    raise ValueError(f"site {s!r} does not hang below base body {base_body!r}")
                bodies.append(b)
                b = int(model.body_parentid[b])
            bodies.reverse()
            R, p = np.eye(3), np.zeros(3)  # accumulated fixed transform since the last joint rotation
            jpath, fpath, apath = [], [], []
            for b in bodies:
                Rb = quat_to_matrix(model.body_quat[b])
                p = p + R @ model.body_pos[b]
                R = R @ Rb
                for jid in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
                    if jid not in q_index_of_joint:
                        raise ValueError(f"joint {model.joint(jid).name!r} on the way to site {s!r} "
                                         "is not in joint_names")
                    anchor = model.jnt_pos[jid]
                    fpath.append((R.copy(), p + R @ anchor))
                    apath.append(model.jnt_axis[jid] / np.linalg.norm(model.jnt_axis[jid]))
                    jpath.append(jid)
                    # After the rotation about the anchor, the body frame is the rotated frame shifted by −anchor.
                    R, p = np.eye(3), -anchor.astype(np.float64)
            if not jpath:
                raise ValueError(f"site {s!r} is not moved by any joint (fixed to the base)")
            fpath.append((R @ quat_to_matrix(model.site_quat[sid]), p + R @ model.site_pos[sid]))
            paths.append(jpath)
            fixed.append(fpath)
            axes.append(apath)

        # Chains: maximal joint paths; every site path is a prefix of exactly one chain.
        order = sorted(range(len(paths)), key=lambda i: -len(paths[i]))
        chains: list[list[int]] = []
        chain_src: list[int] = []  # the site whose path defines the chain (its fixed transforms are used)
        site_chain = [0] * len(paths)
        for i in order:
            for c, ch in enumerate(chains):
                if ch[: len(paths[i])] == paths[i]:
                    site_chain[i] = c
                    break
            else:
                chains.append(paths[i])
                chain_src.append(i)
                site_chain[i] = len(chains) - 1
        used = [j for ch in chains for j in ch]
        if len(used) != len(set(used)):
            raise ValueError("chains share joints (a branching finger); only disjoint serial chains are supported")
        if set(used) != set(joint_ids):
            missing = [model.joint(j).name for j in set(joint_ids) - set(used)]
            raise ValueError(f"joints {missing} move none of the sites")

        C = len(chains)
        K = max(len(ch) for ch in chains)
        self.n_chains, self.depth = C, K
        self.info = ChainInfo(
            chains=tuple(tuple(model.joint(j).name for j in ch) for ch in chains),
            site_chain=tuple(site_chain), site_depth=tuple(len(p) - 1 for p in paths),
        )
        # Each joint frame is re-oriented so its axis is its local z: then the rotation is a cos/sin mix of two
        # columns of the fixed transform and the world axis ω_k is the frame's third column, both without a product.
        # Layout (K, C, ...) so that one depth of all chains is contiguous. Padding joints read q's extra slot (0),
        # which makes them identity rotations; their Jacobian columns land in a dummy column that is dropped.
        self._qidx = np.full((K, C), n, dtype=np.intp)
        F = np.tile(np.eye(4), (K, C, 1, 1))  # homogeneous fixed transform into each (re-oriented) joint frame
        for c, ch in enumerate(chains):
            src = chain_src[c]
            Q_prev = np.eye(3)
            for k, jid in enumerate(ch):
                self._qidx[k, c] = q_index_of_joint[jid]
                Rf, pf = fixed[src][k]
                Q = _frame_with_z(axes[src][k])
                F[k, c, :3, :3] = Q_prev.T @ Rf @ Q
                F[k, c, :3, 3] = Q_prev.T @ pf
                Q_prev = Q
            # Only the chain's own last frame needs Q_prev undone, and that is done per site below.
        self._F_const = F.copy()
        self._F_const[..., :, :2] = 0.0
        self._F_cos = np.zeros_like(F)
        self._F_cos[..., :, :2] = F[..., :, :2]
        self._F_sin = np.zeros_like(F)
        self._F_sin[..., :, 0] = F[..., :, 1]
        self._F_sin[..., :, 1] = -F[..., :, 0]
        S = len(self.site_names)
        self._site_c = np.array(site_chain, dtype=np.intp)
        self._site_d = np.array([len(p) - 1 for p in paths], dtype=np.intp)
        off = np.zeros((S, 4, 1))
        self._site_R = np.empty((S, 3, 3))
        for i in range(S):
            Q_last = _frame_with_z(axes[i][-1])  # the site's own last joint is the same joint as in its chain
            Rs, ps = fixed[i][-1]
            off[i, :3, 0] = Q_last.T @ ps
            off[i, 3, 0] = 1.0
            self._site_R[i] = Q_last.T @ Rs
        self._site_off = off
        self._site_mask = (np.arange(K)[None, :] <= self._site_d[:, None]).astype(np.float64)[..., None]  # (S,K,1)
        self._site_cols = self._qidx[:, self._site_c].T.copy()  # (S, K) q columns of each site's chain joints
        self._rows = np.repeat(np.arange(S), K).reshape(S, K)
        self._q_ext = np.zeros(n + 1)
        self._T = np.empty((K, C, 4, 4))

    # ---- core ----------------------------------------------------------------------------------------------

    def _frames(self, q: np.ndarray) -> np.ndarray:
        """Joint frames T (K, C, 4, 4) after each joint's rotation, in the base frame (z column = joint axis)."""
        qe = self._q_ext
        qe[: self.n_joints] = q
        th = qe[self._qidx][..., None, None]
        M = self._F_const + np.cos(th) * self._F_cos + np.sin(th) * self._F_sin
        T = self._T
        T[0] = M[0]
        for k in range(1, self.depth):
            np.matmul(T[k - 1], M[k], out=T[k])
        return T

    def _sites(self, T: np.ndarray) -> np.ndarray:
        return (T[self._site_d, self._site_c] @ self._site_off)[:, :3, 0]

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Site positions (S, 3) in the base frame at joint positions q (n,)."""
        return self._sites(self._frames(q))

    def forward_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Site positions (S, 3) and their Jacobians (S, 3, n): d x_s / d q."""
        T = self._frames(q)
        X = self._sites(T)
        Ts = T[:, self._site_c]  # (K, S, 4, 4)
        w = Ts[..., :3, 2]
        d = X[None] - Ts[..., :3, 3]  # (K, S, 3)
        cross = np.empty((len(self.site_names), self.depth, 3))
        ct = cross.transpose(1, 0, 2)
        ct[..., 0] = w[..., 1] * d[..., 2] - w[..., 2] * d[..., 1]
        ct[..., 1] = w[..., 2] * d[..., 0] - w[..., 0] * d[..., 2]
        ct[..., 2] = w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]
        cross *= self._site_mask
        J = np.zeros((len(self.site_names), 3, self.n_joints + 1))
        J[self._rows, :, self._site_cols] = cross
        return X, J[:, :, : self.n_joints]

    def joint_origins(self, q: np.ndarray) -> np.ndarray:
        """Joint anchor positions (n, 3) in the base frame, in q order (for calibration and viewers)."""
        T = self._frames(q)
        out = np.empty((self.n_joints + 1, 3))
        out[self._qidx.ravel()] = T[..., :3, 3].reshape(-1, 3)
        return out[: self.n_joints]

    def site_rotations(self, q: np.ndarray) -> np.ndarray:
        """Site orientations (S, 3, 3) in the base frame (for tests and viewers; the solver uses positions)."""
        T = self._frames(q)
        return T[self._site_d, self._site_c, :3, :3] @ self._site_R


def _frame_with_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit `axis` (any completion of the frame will do)."""
    z = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _named(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise ValueError(f"the model has no {obj.name.removeprefix('mjOBJ_').lower()} named {name!r}")
    return i


def load_model(xml_or_path: str, is_path: bool) -> mujoco.MjModel:
    """A MuJoCo model from MJCF text or from an MJCF/URDF file."""
    return mujoco.MjModel.from_xml_path(xml_or_path) if is_path else mujoco.MjModel.from_xml_string(xml_or_path)


class MujocoKinematics:
    """The same interface as ChainKinematics, computed by MuJoCo (mj_kinematics + mj_jacSite): measured ~3×
    faster for FK + Jacobians of 8 sites than our batched numpy chain (docs/retarget.md), and any joint type.

    Joints of the model not in `joint_names` stay at the model's qpos0. Positions are in the base body's frame.
    """

    def __init__(self, model: mujoco.MjModel, base_body: str, joint_names: tuple[str, ...] | list[str],
                 sites: tuple[str, ...] | list[str]) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.joint_names = tuple(joint_names)
        self.site_names = tuple(sites)
        self.n_joints = len(self.joint_names)
        jids = [_named(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in self.joint_names]
        for name, jid in zip(self.joint_names, jids):
            if int(model.jnt_type[jid]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise ValueError(f"joint {name!r} is not a hinge or slide joint")
        self._qadr = np.array([model.jnt_qposadr[j] for j in jids], dtype=np.intp)
        self._dadr = np.array([model.jnt_dofadr[j] for j in jids], dtype=np.intp)
        self._identity_dofs = model.nv == self.n_joints and np.array_equal(self._dadr, np.arange(model.nv))
        limited = model.jnt_limited[jids].astype(bool)
        rng = model.jnt_range[jids]
        self.q_lower = np.where(limited, rng[:, 0], -np.pi)
        self.q_upper = np.where(limited, rng[:, 1], np.pi)
        self._sites = np.array([_named(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in self.site_names], dtype=np.intp)
        self._base = _named(model, mujoco.mjtObj.mjOBJ_BODY, base_body)
        self._J = np.zeros((len(self._sites), 3, model.nv))
        self.data.qpos[:] = model.qpos0
        mujoco.mj_kinematics(model, self.data)
        # A base welded at the world origin (the standalone hand) needs no frame change per call.
        self._base_is_world = (np.allclose(self.data.xpos[self._base], 0.0)
                               and np.allclose(self.data.xmat[self._base], np.eye(3).ravel()))

    def _set(self, q: np.ndarray) -> None:
        self.data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self.data)

    def _to_base(self, X: np.ndarray) -> np.ndarray:
        if self._base_is_world:
            return X
        R = self.data.xmat[self._base].reshape(3, 3)
        return (X - self.data.xpos[self._base]) @ R

    def forward(self, q: np.ndarray) -> np.ndarray:
        """Site positions (S, 3) in the base frame at joint positions q (n,)."""
        self._set(q)
        return self._to_base(self.data.site_xpos[self._sites])

    def forward_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Site positions (S, 3) and their Jacobians (S, 3, n): d x_s / d q."""
        self._set(q)
        mujoco.mj_comPos(self.model, self.data)  # mj_jacSite reads the com-based frames this computes
        J = self._J
        for i, s in enumerate(self._sites):
            mujoco.mj_jacSite(self.model, self.data, J[i], None, int(s))
        X = self.data.site_xpos[self._sites]
        Jq = J.copy() if self._identity_dofs else J[:, :, self._dadr]
        if not self._base_is_world:
            R = self.data.xmat[self._base].reshape(3, 3)
            Jq = np.einsum("ji,sjk->sik", R, Jq)
        return self._to_base(X), Jq


def make_kinematics(backend: str, model: mujoco.MjModel, base_body: str, joint_names: tuple[str, ...],
                    sites: list[str] | tuple[str, ...]) -> ChainKinematics | MujocoKinematics:
    """"mujoco" (the default, fastest here) or "numpy" (our closed-form chains)."""
    if backend == "mujoco":
        return MujocoKinematics(model, base_body, joint_names, sites)
    if backend == "numpy":
        return ChainKinematics(model, base_body, joint_names, sites)
    raise ValueError(f"unknown kinematics backend {backend!r} (mujoco or numpy)")
