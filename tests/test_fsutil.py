"""Atomic writes: ordinary permissions, and a failed tree write leaves the old tree untouched."""

from __future__ import annotations

import os
import stat

import pytest

from codegen.fsutil import atomic_write_text, atomic_write_tree


def test_atomic_file_has_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]  # no temporary left behind


def test_failed_tree_write_keeps_the_old_tree(tmp_path):
    out = tmp_path / "out"
    atomic_write_tree(out, {"manifest.json": b"1", "a.c": b"old"})

    with pytest.raises(TypeError):
        atomic_write_tree(out, {"manifest.json": b"2", "a.c": b"new", "b.c": None})  # type: ignore[dict-item]
    assert (out / "a.c").read_bytes() == b"old" and not (out / "b.c").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    atomic_write_tree(out, {"manifest.json": b"3", "b.c": b"new"})
    assert sorted(p.name for p in out.iterdir()) == ["b.c", "manifest.json"]


def test_unrelated_folder_is_refused_not_wiped(tmp_path):
    from codegen.errors import ConfigError
    user = tmp_path / "project"
    (user / "sub").mkdir(parents=True)
    (user / "notes.md").write_text("mine")
    with pytest.raises(ConfigError, match="not an output of gen-controller"):
        atomic_write_tree(user, {"manifest.json": b"{}"})
    assert (user / "notes.md").read_text() == "mine" and (user / "sub").is_dir()
    # an earlier output (it has the marker) is replaced; an empty folder is used
    atomic_write_tree(tmp_path / "out", {"manifest.json": b"1", "a.c": b""})
    atomic_write_tree(tmp_path / "out", {"manifest.json": b"2"})
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["manifest.json"]


def test_unwritable_places_are_one_line_errors(tmp_path):
    """Root passes os.access everywhere; /proc cannot hold a new folder whatever the permissions."""
    from codegen.errors import ConfigError
    for bad in ("/proc/regen-out", str(tmp_path / "file.txt" / "x")):
        (tmp_path / "file.txt").write_text("")
        with pytest.raises(ConfigError) as ei:
            atomic_write_tree(bad, {"manifest.json": b"{}"})
        assert "\n" not in str(ei.value)
