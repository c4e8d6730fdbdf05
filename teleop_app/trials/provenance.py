"""What software ran a trial: package version and git commit (with a dirty flag), looked up once per process."""
from __future__ import annotations

import functools
import logging
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=5.0)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def software_info() -> dict[str, Any]:
    """{package, version, commit, dirty, python, platform}; commit/dirty are None outside a git checkout."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        try:
            pkg_version: str | None = version("dexgen-teleop")
        except PackageNotFoundError:
            pkg_version = None
    except ImportError:  # pragma: no cover - importlib.metadata is in every supported Python
        pkg_version = None
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {
        "package": "dexgen-teleop", "version": pkg_version, "commit": commit,
        "dirty": None if status is None else bool(status),
        "python": sys.version.split()[0], "platform": platform.platform(),
    }
