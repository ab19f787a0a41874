"""Atomic writes: ordinary permissions, ownership by stamp, the atomic exchange and its fallback,
recovery of what an interrupted run left behind."""

from __future__ import annotations

import json
import os
import stat

import pytest

from codegen import fsutil
from codegen.errors import ConfigError
from codegen.fsutil import (STAMP, atomic_write_bytes, atomic_write_text, atomic_write_tree, check_output_dir,
                            exchange, read_stamp, recover, stamp_bytes)


def _tree(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_atomic_file_has_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]  # no temporary left behind


def test_atomic_file_refuses_symlinks_and_devices(tmp_path):
    (tmp_path / "t.csv").write_text("keep")
    os.symlink(tmp_path / "t.csv", tmp_path / "l.csv")
    for path in (tmp_path / "l.csv", "/dev/null"):
        with pytest.raises(ConfigError, match="--csv"):
            atomic_write_bytes(path, b"new", "--csv")
        with pytest.raises(ConfigError):
            atomic_write_bytes(path, b"new")
    assert os.path.islink(tmp_path / "l.csv") and (tmp_path / "t.csv").read_text() == "keep"


def test_atomic_file_removes_its_own_strays(tmp_path):
    (tmp_path / ".a.csv.tmp.abc123").write_text("left by a SIGKILL")
    atomic_write_text(tmp_path / "a.csv", "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]


def test_stamp_is_deterministic_and_read_back():
    assert stamp_bytes("emit") == stamp_bytes("emit") != stamp_bytes("report")
    d = json.loads(stamp_bytes("generate"))
    assert (d["format"], d["kind"]) == ("gen-controller-output/1", "generate")


def test_tree_is_stamped_and_failed_write_keeps_the_old_tree(tmp_path):
    out = tmp_path / "out"
    atomic_write_tree(out, {"manifest.json": b"1", "a.c": b"old"})
    assert read_stamp(out) == "emit" and (out / STAMP).read_bytes() == stamp_bytes("emit")

    with pytest.raises(TypeError):
        atomic_write_tree(out, {"manifest.json": b"2", "a.c": b"new", "b.c": None})  # type: ignore[dict-item]
    assert (out / "a.c").read_bytes() == b"old" and not (out / "b.c").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    atomic_write_tree(out, {"manifest.json": b"3", "b.c": b"new"})
    assert sorted(p.name for p in out.iterdir()) == [STAMP, "b.c", "manifest.json"]


def test_marker_named_files_do_not_make_a_folder_ours(tmp_path):
    """Defect 6: a folder that merely holds manifest.json / report.md / summary.json is refused."""
    user = tmp_path / "project"
    (user / "sub").mkdir(parents=True)
    for name in ("manifest.json", "report.md", "summary.json", "notes.md"):
        (user / name).write_text("mine")
    before = _tree(user)
    for marker in ("manifest.json", "report.md", "summary.json"):
        with pytest.raises(ConfigError, match="not written by gen-controller"):
            atomic_write_tree(user, {marker: b"{}"}, marker=marker)
    assert _tree(user) == before and (user / "sub").is_dir()
    # an empty folder is used; an output of another kind is refused
    (tmp_path / "empty").mkdir()
    atomic_write_tree(tmp_path / "empty", {"report.md": b"r"}, kind="report")
    with pytest.raises(ConfigError, match="gen-controller report"):
        atomic_write_tree(tmp_path / "empty", {"manifest.json": b"{}"})
    # a forged stamp (a symlink, another format) does not count
    (user / STAMP).symlink_to(tmp_path / "empty" / STAMP)
    with pytest.raises(ConfigError, match="not written by gen-controller"):
        atomic_write_tree(user, {"report.md": b"{}"}, kind="report")


def test_exchange_swaps_two_folders(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("A")
    (b / "x").write_text("B")
    if not exchange(a, b):
        pytest.fail("renameat2(RENAME_EXCHANGE) unavailable here: Linux >= 3.15 with glibc >= 2.28 expected")
    assert (a / "x").read_text() == "B" and (b / "x").read_text() == "A"


def test_two_rename_fallback_gives_the_same_tree(tmp_path, monkeypatch):
    atomic_write_tree(tmp_path / "o", {"manifest.json": b"1"})
    monkeypatch.setenv("_GEN_CONTROLLER_NO_EXCHANGE", "1")
    assert exchange(tmp_path / "o", tmp_path / "o") is False
    atomic_write_tree(tmp_path / "o", {"manifest.json": b"2", "k/z.c": b"z"})
    assert _tree(tmp_path / "o") == {STAMP: stamp_bytes("emit"), "manifest.json": b"2", "k/z.c": b"z"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_recover_restores_a_missing_output_and_removes_strays(tmp_path):
    """What a SIGKILL between the fallback's two renames leaves: output missing, old aside, new staged."""
    old = tmp_path / ".o.old.k1ll3d"
    old.mkdir()
    (old / STAMP).write_bytes(stamp_bytes("emit"))
    (old / "manifest.json").write_text("old")
    (tmp_path / ".o.new.k1ll3d").mkdir()
    (tmp_path / ".o.probe.k1ll3d").mkdir()
    (tmp_path / ".other.new.keep").mkdir()            # another output's: not ours to touch
    done = recover(tmp_path / "o")
    assert done[0].startswith("restored") and len(done) == 3
    assert (tmp_path / "o" / "manifest.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.new.keep", "o"]
    # the checks before a write do the same
    (tmp_path / ".o.new.again").mkdir()
    check_output_dir(tmp_path / "o")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.new.keep", "o"]


def test_unstamped_old_aside_is_not_restored(tmp_path):
    (tmp_path / ".o.old.x").mkdir()
    (tmp_path / ".o.old.x" / "manifest.json").write_text("{}")
    recover(tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_unwritable_places_are_one_line_errors(tmp_path):
    """Root passes os.access everywhere; /proc cannot hold a new folder whatever the permissions."""
    (tmp_path / "file.txt").write_text("")
    for bad in ("/proc/regen-out", str(tmp_path / "file.txt" / "x"), "", "x" * 300, "/"):
        with pytest.raises(ConfigError) as ei:
            atomic_write_tree(bad, {"manifest.json": b"{}"})
        assert "\n" not in str(ei.value)


def test_lock_is_reentrant_within_a_process(tmp_path):
    with fsutil._parent_lock(tmp_path):
        atomic_write_tree(tmp_path / "o", {"a": b"1"})   # takes the same lock again: must not block
    assert (tmp_path / "o" / "a").read_bytes() == b"1"


@pytest.mark.parametrize("no_exchange", [False, True], ids=["exchange", "two-renames"])
def test_sigkill_at_random_instants_never_loses_or_mixes(tmp_path, monkeypatch, no_exchange):
    """A writer replacing a 40-file tree in a loop is SIGKILLed at random instants (seeded): after
    the next run's recovery the folder is always one complete version, and no stray is left."""
    import random
    import signal
    import time
    if no_exchange:
        monkeypatch.setenv("_GEN_CONTROLLER_NO_EXCHANGE", "1")
    out = tmp_path / "out"

    def tree(version: int) -> dict:
        return {f"f{i:02d}.c": f"version {version}\n".encode() * 50 for i in range(40)}

    atomic_write_tree(out, tree(0))
    rng = random.Random(12)
    seen = set()
    # 25 kills at least; on a loaded machine a writer may finish few trees in 30 ms, so the window
    # widens and more trials run until the kills have landed at more than 5 different versions
    for trial in range(100):
        if trial >= 25 and len(seen) > 5:
            break
        pid = os.fork()
        if pid == 0:  # the writer: never returns
            try:
                v = 1000 * (trial + 1)
                while True:
                    v += 1
                    atomic_write_tree(out, tree(v))
            finally:
                os._exit(0)
        time.sleep(rng.uniform(0.0, 0.03 * (1 + trial // 25)))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        recover(out)
        files = _tree(out)
        versions = {data for name, data in files.items() if name != STAMP}
        assert len(versions) == 1 and len(files) == 41, f"trial {trial}: mixed or incomplete: {len(files)} files"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["out"], f"trial {trial}: strays left"
        seen.add(versions.pop())
    assert len(seen) > 5  # the kills did land at different points of the loop
