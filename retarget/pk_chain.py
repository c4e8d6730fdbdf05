"""pytorch-kinematics chains from our MJCF (for cross-checks and timings; the solver does not use torch)."""

from __future__ import annotations

from typing import Any


def build_pk_chain(mjcf_xml: str) -> Any:
    """A pytorch_kinematics Chain; its frames include the MJCF sites.

    pytorch-kinematics 0.10.0 looks MuJoCo joint types up with numpy int32 keys that miss its enum-keyed map
    (KeyError: np.int32(3)); re-keying that map with plain ints fixes the lookup and changes nothing else.
    """
    import pytorch_kinematics as pk

    pk.mjcf.JOINT_TYPE_MAP = {int(key): value for key, value in pk.mjcf.JOINT_TYPE_MAP.items()}
    return pk.build_chain_from_mjcf(mjcf_xml)
