"""Atomic file and directory writes: a reader never sees a half-written output."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from .errors import ConfigError


def cache_dir() -> Path:
    """Per-user folder for build products compiled at run time (kernels, shims), keyed by hash.

    ``$XDG_CACHE_HOME/regen-suspension-codegen`` (default ``~/.cache``), or a per-uid folder in
    the temporary directory when that is not writable.
    """
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    d = Path(base) / "regen-suspension-codegen"
    try:
        d.mkdir(parents=True, exist_ok=True)
        if os.access(d, os.W_OK):
            return d
    except OSError:
        pass
    d = Path(tempfile.gettempdir()) / f"regen-suspension-codegen-{os.getuid()}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file ordinary permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def check_writable_dir(path: str | Path, field: str = "--out") -> Path:
    """Raise ConfigError unless ``path`` is (or can be created as) a writable directory."""
    p = Path(path)
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(field, str(p), "must be a writable directory")
    return p


def atomic_write_tree(out_dir: str | Path, files: dict[str, bytes], field: str = "--out", *,
                      marker: str = "manifest.json") -> None:
    """Replace the directory ``out_dir`` by exactly ``files`` (relative path -> content), atomically.

    The new tree is written into a sibling temporary folder, then swapped in with two renames; on
    any failure the existing ``out_dir`` is left untouched. An existing, non-empty ``out_dir`` is
    replaced only if it holds ``marker`` (the file every output of this kind has), so pointing
    ``--out`` at an unrelated folder is refused instead of wiping it. File-system errors (read-only
    or pseudo file systems, a busy mount point) become one-line :class:`ConfigError`s.
    """
    out = check_output_dir(out_dir, field, marker)
    try:
        _swap_tree(out, files)
    except OSError as exc:
        raise ConfigError(field, str(out), f"cannot be written ({exc.strerror or exc})") from None


def check_output_dir(out_dir: str | Path, field: str = "--out", marker: str = "manifest.json") -> Path:
    """Everything :func:`atomic_write_tree` needs, checked up front (call it before slow work).

    Refuses (one line) a path that is a file, an existing non-empty folder without ``marker``, and a
    place where a sibling temporary folder cannot actually be created (root passes ``os.access``
    checks on read-only and pseudo file systems, so this tries it).
    """
    out = check_writable_dir(out_dir, field)
    if out.exists() and not out.is_dir():
        raise ConfigError(field, str(out), "must be a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / marker).is_file():
        raise ConfigError(field, str(out), f"exists and is not an output of gen-controller (no {marker}); "
                                           "choose another folder or empty it")
    if out.resolve() == Path(out.resolve().anchor) or out.is_mount():
        raise ConfigError(field, str(out), "must not be a mount point or the root folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        os.rmdir(tempfile.mkdtemp(prefix=f".{out.name}.probe.", dir=out.parent))
    except OSError as exc:
        raise ConfigError(field, str(out), f"cannot be written ({exc.strerror or exc})") from None
    return out


def _swap_tree(out: Path, files: dict[str, bytes]) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.new.", dir=out.parent))
    try:
        for rel, data in sorted(files.items()):
            dest = tmp / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
            os.chmod(dest, 0o644)
        os.chmod(tmp, 0o755)
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.rmdir(old)
            os.replace(out, old)
            try:
                os.replace(tmp, out)
            except BaseException:
                os.replace(old, out)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
