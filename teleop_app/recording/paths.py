"""Path safety for recordings: replay and writes stay inside the recordings folder (symlinks resolved, `..` refused)."""
from __future__ import annotations

from pathlib import Path

# The repository's recordings/ folder; a deployment passes its own folder instead.
DEFAULT_RECORDINGS_ROOT = Path(__file__).resolve().parents[2] / "recordings"


class UnsafePathError(ValueError):
    """A recording path that escapes the allowed folder."""


def resolve_recording_path(path: str | Path, root: str | Path | None = None, *, must_exist: bool = True) -> Path:
    """The resolved path of recording `path` (relative paths are taken inside `root`); raises UnsafePathError outside it."""
    root_dir = Path(root if root is not None else DEFAULT_RECORDINGS_ROOT).resolve()
    raw = Path(path)
    if ".." in raw.parts:
        raise UnsafePathError(f"refusing recording path {str(path)!r}: '..' components are not allowed")
    candidate = raw if raw.is_absolute() else root_dir / raw
    # strict=False still resolves every existing symlink on the way, so a link pointing out is caught.
    resolved = candidate.resolve(strict=False)
    if not resolved.is_relative_to(root_dir):
        raise UnsafePathError(
            f"refusing recording path {str(path)!r}: it resolves to {resolved}, outside the recordings folder {root_dir}"
        )
    if must_exist and not resolved.is_file():
        raise FileNotFoundError(f"no recording at {resolved} (from {str(path)!r})")
    return resolved
