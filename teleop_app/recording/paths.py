"""Path safety for recordings: replay and writes stay inside the recordings folder (symlinks resolved, `..` refused)."""
from __future__ import annotations

from pathlib import Path

# The repository's recordings/ folder; a deployment passes its own folder instead.
DEFAULT_RECORDINGS_ROOT = Path(__file__).resolve().parents[2] / "recordings"
# A real hand video (dex-retargeting's example, MIT; its licence beside it): the camera bench's and tests' default.
SHIPPED_HAND_VIDEO = str(DEFAULT_RECORDINGS_ROOT / "video" / "human_hand_video.mp4")


class UnsafePathError(ValueError):
    """A recording path that escapes the allowed folder."""


def _relative_candidate(raw: Path, root_dir: Path) -> Path:
    """A relative path is the recordings folder's (`X.dgrec`), or, when that names nothing and the path taken from the
    working directory lies inside the folder, the working directory's: `recordings/X.dgrec` typed at the repository
    root is not `recordings/recordings/X.dgrec`."""
    in_root = root_dir / raw
    if in_root.exists():
        return in_root
    from_cwd = (Path.cwd() / raw).resolve(strict=False)
    return from_cwd if from_cwd.is_relative_to(root_dir) else in_root


def recording_name(path: str | Path, root: str | Path | None = None, *, must_exist: bool = True) -> str:
    """`path` as the recordings folder names it (relative to it): what the console's picker and app_config carry."""
    root_dir = Path(root if root is not None else DEFAULT_RECORDINGS_ROOT).resolve()
    return str(resolve_recording_path(path, root_dir, must_exist=must_exist).relative_to(root_dir))


def resolve_recording_path(path: str | Path, root: str | Path | None = None, *, must_exist: bool = True) -> Path:
    """The resolved path of recording `path` (relative paths are taken inside `root`, or from the working directory when
    that lands inside `root`: `_relative_candidate`); raises UnsafePathError outside it."""
    root_dir = Path(root if root is not None else DEFAULT_RECORDINGS_ROOT).resolve()
    raw = Path(path)
    if ".." in raw.parts:
        raise UnsafePathError(f"refusing recording path {str(path)!r}: '..' components are not allowed")
    candidate = raw if raw.is_absolute() else _relative_candidate(raw, root_dir)
    # strict=False still resolves every existing symlink on the way, so a link pointing out is caught.
    resolved = candidate.resolve(strict=False)
    if not resolved.is_relative_to(root_dir):
        raise UnsafePathError(
            f"refusing recording path {str(path)!r}: it resolves to {resolved}, outside the recordings folder {root_dir}"
        )
    if must_exist and not resolved.is_file():
        raise FileNotFoundError(f"no recording at {resolved} (from {str(path)!r})")
    return resolved
