import pytest

from teleop_app.glove.replay import ReplaySource
from teleop_app.recording import DEFAULT_RECORDINGS_ROOT, UnsafePathError, resolve_recording_path


@pytest.fixture
def root(tmp_path):
    r = tmp_path / "recs"
    r.mkdir()
    (r / "ok.dgrec").write_bytes(b"x")
    (r / "sub").mkdir()
    (r / "sub" / "deep.dgrec").write_bytes(b"x")
    (tmp_path / "secret.dgrec").write_bytes(b"x")
    return r


def test_paths_inside_the_root_resolve(root):
    assert resolve_recording_path("ok.dgrec", root) == (root / "ok.dgrec").resolve()
    assert resolve_recording_path(root / "sub" / "deep.dgrec", root) == (root / "sub" / "deep.dgrec").resolve()
    assert resolve_recording_path("new.dgrec", root, must_exist=False).parent == root.resolve()


def test_dotdot_is_refused_even_when_it_would_land_inside(root):
    with pytest.raises(UnsafePathError, match=r"'\.\.'"):
        resolve_recording_path("../secret.dgrec", root)
    with pytest.raises(UnsafePathError, match=r"'\.\.'"):
        resolve_recording_path("sub/../ok.dgrec", root)


def test_absolute_paths_and_symlinks_out_of_the_root_are_refused(root, tmp_path):
    with pytest.raises(UnsafePathError, match="outside the recordings folder"):
        resolve_recording_path(tmp_path / "secret.dgrec", root)
    (root / "link.dgrec").symlink_to(tmp_path / "secret.dgrec")
    with pytest.raises(UnsafePathError, match="outside the recordings folder"):
        resolve_recording_path("link.dgrec", root)
    (root / "linkdir").symlink_to(tmp_path)
    with pytest.raises(UnsafePathError):
        resolve_recording_path("linkdir/secret.dgrec", root)


def test_missing_file_is_a_clear_error(root):
    with pytest.raises(FileNotFoundError, match="no recording"):
        resolve_recording_path("nope.dgrec", root)


def test_replay_refuses_a_path_outside_the_recordings_root(tmp_path):
    with pytest.raises(UnsafePathError):
        ReplaySource.from_file("/etc/passwd")
    with pytest.raises(UnsafePathError):
        ReplaySource.from_file(tmp_path / "secret.dgrec")
    assert DEFAULT_RECORDINGS_ROOT.name == "recordings"


def test_a_path_relative_to_the_working_directory_inside_the_root_is_taken(root, tmp_path, monkeypatch):
    """Issue 25.7: `dexgen replay recordings/X.dgrec` at the repository root looked for recordings/recordings/X."""
    from teleop_app.recording.paths import recording_name

    monkeypatch.chdir(tmp_path)
    assert resolve_recording_path("recs/ok.dgrec", root) == (root / "ok.dgrec").resolve()
    assert resolve_recording_path("recs/sub/deep.dgrec", root) == (root / "sub" / "deep.dgrec").resolve()
    assert resolve_recording_path("recs/new.dgrec", root, must_exist=False) == (root / "new.dgrec").resolve()
    assert recording_name("recs/sub/deep.dgrec", root) == "sub/deep.dgrec"
    assert resolve_recording_path("ok.dgrec", root) == (root / "ok.dgrec").resolve()  # the folder's own name too
    with pytest.raises(FileNotFoundError):  # there from the working directory, but outside the root: not taken
        resolve_recording_path("secret.dgrec", root)
    with pytest.raises(FileNotFoundError):
        resolve_recording_path("recs/nope.dgrec", root)
    monkeypatch.chdir(root)
    assert resolve_recording_path("sub/deep.dgrec", root) == (root / "sub" / "deep.dgrec").resolve()


def test_run_passes_recordings_to_its_nodes_by_their_name_in_the_folder(monkeypatch):
    """`dexgen run --input replay recordings/X.dgrec --record recordings/out.dgrec` from the repository root."""
    from teleop_app.cli import build_parser
    from teleop_app.commands.run import build_nodes, record_path_problem

    monkeypatch.chdir(DEFAULT_RECORDINGS_ROOT.parent)
    sample = next(p.name for p in sorted(DEFAULT_RECORDINGS_ROOT.glob("*.dgrec")))
    args = build_parser().parse_args(["run", "--input", "replay", f"recordings/{sample}", "--record",
                                      "recordings/issue25-never-written.dgrec", "--headless"])
    assert record_path_problem(args.record) == ""
    nodes = {n.name: n for n in build_nodes(args)}
    assert f"recording={sample}" in nodes["input"].overrides
    assert nodes["recorder"].overrides[0] == "out=issue25-never-written.dgrec"
