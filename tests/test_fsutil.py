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
    atomic_write_tree(out, {"a.c": b"old"})

    with pytest.raises(TypeError):
        atomic_write_tree(out, {"a.c": b"new", "b.c": None})  # type: ignore[dict-item]
    assert (out / "a.c").read_bytes() == b"old" and not (out / "b.c").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    atomic_write_tree(out, {"b.c": b"new"})
    assert sorted(p.name for p in out.iterdir()) == ["b.c"]
