"""Yardstick and MPC diagnostics (`dexgen eval diagnose NAME`): one module per figure of docs/dexgen-diagnostics.md
that is not an `eval noisy` run.

Each module has a `Config` dataclass (its defaults: the settings behind the docs' figure) and `run(cfg) -> dict`.
They share `episodes.py`: plain AnygraspTask loops with hold still, the scripted or the MPC expert.
"""
from __future__ import annotations

import importlib
from types import ModuleType

# name -> what it measures (the module is the name with '-' as '_').
DIAGNOSTICS: dict[str, str] = {
    "margin": "goals per episode of hold still and the scripted expert at each goal-draw margin (unreached_margin)",
    "perturbations": "drop rate and mean hold with each perturbation of the task switched off in turn",
    "squeeze": "hold still with its targets pressed further along the closing direction: mean hold per extra squeeze",
    "mpc-screen": "MPC cost-weight variants (e.g. no grip term) against hold still on the same episodes",
    "prediction": "the MPC's 0.1 s prediction of the object against the simulator, per perturbation condition",
}


def module(name: str) -> ModuleType:
    """The diagnostic module `name` (imported when used)."""
    if name not in DIAGNOSTICS:
        raise KeyError(name)
    return importlib.import_module(f"{__name__}.{name.replace('-', '_')}")
