"""Atomic file and directory writes: a reader never sees a half-written, missing or mixed output.

Output folders (emit, generate, report, can-demo) are **owned by a stamp**: the hidden file
:data:`STAMP` the tool writes into every output folder, holding a format tag and the output's kind
(``emit``, ``generate``, ``report``, ``can-demo``). An existing non-empty folder is replaced only if
it carries the stamp of the same kind; a folder that merely holds a file named like an output
(``manifest.json``, ``report.md``, ``summary.json``) is refused, so nothing of the user's is lost.
A stamped folder is the tool's: it is replaced whole (build products inside it included).

Replacement is one **atomic exchange** of the staged new folder with the old one (Linux
``renameat2(RENAME_EXCHANGE)``), so there is no instant at which the output is missing. Where the
kernel or file system lacks the exchange, two renames are used (old aside, new in). SIGINT, SIGTERM
and SIGHUP are held back during those steps. After a SIGKILL or a power loss the next run, before
writing, restores a missing output from the ``.NAME.old.*`` left aside and removes the strays
(``.NAME.new.*``, ``.NAME.old.*``, ``.NAME.probe.*``, ``.NAME.tmp.*``); a lock on the parent folder
(``flock``) keeps two runs from cleaning each other's staging folders.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import os
import shutil
import signal
import stat
import tempfile
import threading
import time
from pathlib import Path

from .errors import ConfigError

STAMP = ".gen-controller-output"      # the file that makes a folder the tool's output
STAMP_FORMAT = "gen-controller-output/1"
KINDS = ("emit", "generate", "report", "can-demo", "pareto")
# the file name each kind used to be recognised by (callers still pass these as ``marker``)
_LEGACY_MARKERS = {"manifest.json": "emit", "report.md": "report", "summary.json": "can-demo"}
_STRAY_TAGS = ("new", "old", "probe", "tmp")

# test hook: ``_GEN_CONTROLLER_PAUSE=step:FILE`` makes the writer create FILE and sleep at ``step``
# (staged | exchanged | moved-aside) so that a test can kill it there; ``_GEN_CONTROLLER_NO_EXCHANGE=1``
# forces the two-rename fallback. Neither is meant for users.
_PAUSE_ENV = "_GEN_CONTROLLER_PAUSE"
_NO_EXCHANGE_ENV = "_GEN_CONTROLLER_NO_EXCHANGE"


def stamp_bytes(kind: str) -> bytes:
    """Content of :data:`STAMP` for an output of ``kind`` (byte-deterministic: no time, no version)."""
    if kind not in KINDS:
        raise ValueError(f"unknown output kind {kind!r}")
    return (json.dumps({"format": STAMP_FORMAT, "kind": kind,
                        "note": "written by gen-controller; the next run replaces this folder whole"},
                       indent=2) + "\n").encode()


def read_stamp(folder: str | Path) -> str | None:
    """The kind recorded in ``folder``'s stamp, or None (no stamp, not a regular file, unreadable)."""
    p = Path(folder) / STAMP
    try:
        st = os.lstat(p)
        if not stat.S_ISREG(st.st_mode) or st.st_size > 4096:
            return None
        d = json.loads(p.read_bytes())
    except (OSError, ValueError):
        return None
    if isinstance(d, dict) and d.get("format") == STAMP_FORMAT and d.get("kind") in KINDS:
        return d["kind"]
    return None


def _kind_of(marker: str | None, kind: str | None) -> str:
    if kind is not None:
        return kind
    if marker is None:
        return "emit"
    return _LEGACY_MARKERS.get(marker, marker)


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


# ---- signals, locks, test pauses ----------------------------------------------------------------

_HELD = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@contextlib.contextmanager
def _signals_held():
    """Hold back SIGINT/SIGTERM/SIGHUP (delivered on exit) around steps that must not be split."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


_locks: dict[str, int] = {}   # parent folder -> depth of this process's lock on it


@contextlib.contextmanager
def _parent_lock(parent: Path):
    """Exclusive ``flock`` on the folder ``parent`` (re-entrant within this process)."""
    key = os.path.realpath(parent)
    if key in _locks:
        _locks[key] += 1
        try:
            yield
        finally:
            _locks[key] -= 1
        return
    try:
        fd = os.open(parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError:  # an unreadable folder cannot be locked: go on unlocked, the write reports errors
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            pass  # a file system without locks: go on unlocked (the strays rule still applies)
        _locks[key] = 1
        try:
            yield
        finally:
            del _locks[key]
    finally:
        os.close(fd)


def _pause(step: str) -> None:
    spec = os.environ.get(_PAUSE_ENV, "")
    if spec.partition(":")[0] != step:
        return
    Path(spec.partition(":")[2]).write_text(f"{os.getpid()}\n")
    time.sleep(60)


# ---- the atomic exchange --------------------------------------------------------------------------

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100
_renameat2 = None
try:
    _libc = ctypes.CDLL(None, use_errno=True)
    _renameat2 = getattr(_libc, "renameat2", None)
    if _renameat2 is not None:
        _renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
        _renameat2.restype = ctypes.c_int
except OSError:  # no C library to load (not Linux/glibc): the two-rename fallback
    _renameat2 = None


def exchange(a: str | Path, b: str | Path) -> bool:
    """Swap the paths ``a`` and ``b`` atomically (both must exist). False where unsupported
    (no ``renameat2``, or a file system without ``RENAME_EXCHANGE``); OSError on other failures."""
    if _renameat2 is None or os.environ.get(_NO_EXCHANGE_ENV):
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


# ---- strays ---------------------------------------------------------------------------------------

def _strays(out: Path) -> list[Path]:
    prefixes = tuple(f".{out.name}.{tag}." for tag in _STRAY_TAGS)
    try:
        names = os.listdir(out.parent)
    except OSError:
        return []
    return sorted(out.parent / n for n in names if n.startswith(prefixes))


def recover(out: str | Path) -> list[str]:
    """Undo what an interrupted (SIGKILLed) write of ``out`` left behind; call with the parent lock.

    If ``out`` is missing and a stamped ``.NAME.old.*`` exists (the two-rename fallback was killed
    between its renames), the newest one is renamed back; then every stray of ``out`` is removed.
    Returns one phrase per action, for a note on stderr.
    """
    out = Path(out)
    done = []
    strays = _strays(out)
    if not os.path.lexists(out):
        olds = [p for p in strays if p.name.startswith(f".{out.name}.old.") and p.is_dir() and read_stamp(p)]
        if olds:
            newest = max(olds, key=lambda p: p.stat().st_mtime_ns)
            os.rename(newest, out)
            done.append(f"restored {out} from an interrupted run")
            strays = _strays(out)
    for p in strays:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                os.unlink(p)
        done.append(f"removed {p.name}")
    return done


def _note(done: list[str], out: Path) -> None:
    if done:
        import sys
        print(f"gen-controller: note: {out}: cleaned up after an interrupted run ({'; '.join(done)})",
              file=sys.stderr)


# ---- checks ---------------------------------------------------------------------------------------

def _lstat(p: Path, field: str):
    """os.lstat, None if absent; other errors (a name too long, a loop) become ConfigError."""
    try:
        return os.lstat(p)
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        raise ConfigError(field, str(p), "cannot be created (a component of the path is a file)") from None
    except OSError as exc:
        raise ConfigError(field, str(p), f"cannot be used ({exc.strerror or exc})") from None


def check_writable_dir(path: str | Path, field: str = "--out") -> Path:
    """Raise ConfigError unless ``path`` is (or can be created as) a writable directory."""
    p = Path(path)
    if str(path) == "":
        raise ConfigError(field, "", "must name a folder")
    probe = p
    while _lstat(probe, field) is None:
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(field, str(p), "must be a writable directory")
    return p


def check_output_file(path: str | Path, field: str) -> Path:
    """Everything :func:`atomic_write_bytes` needs for ``path``, checked up front: a new path or an
    existing regular file (not a symlink, device, FIFO or folder) in a writable folder."""
    p = Path(path)
    if str(path) == "":
        raise ConfigError(field, "", "must name a file")
    st = _lstat(p, field)
    if st is not None:
        if stat.S_ISLNK(st.st_mode):
            raise ConfigError(field, str(p), "is a symbolic link; allowed a regular file or a new path "
                                             "(it would be replaced, not followed)")
        if stat.S_ISDIR(st.st_mode):
            raise ConfigError(field, str(p), "must be a file path, not a directory")
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(field, str(p), "is a device, FIFO or socket; allowed a regular file or a new path")
    check_writable_dir(p.parent, field)  # its folder exists or can be created
    return p


def check_output_dir(out_dir: str | Path, field: str = "--out", marker: str | None = None, *,
                     kind: str | None = None) -> Path:
    """Everything :func:`atomic_write_tree` needs, checked up front (call it before slow work).

    ``kind``: the output kind (``emit``, ``generate``, ``report``, ``can-demo``); ``marker`` is the
    older way of naming it (``manifest.json`` -> emit, ``report.md`` -> report, ``summary.json`` ->
    can-demo). Refuses (one line) a path that is a file or a symlink, an existing non-empty folder
    without the stamp of ``kind``, the root or a mount point, and a place where a sibling temporary
    folder cannot actually be created (root passes ``os.access`` checks on read-only and pseudo file
    systems, so this tries it). Recovers what an interrupted earlier run left behind.
    """
    kind = _kind_of(marker, kind)
    out = check_writable_dir(out_dir, field)
    st = _lstat(out, field)
    if st is not None and stat.S_ISLNK(st.st_mode):
        raise ConfigError(field, str(out), "is a symbolic link; allowed a folder (name its target instead)")
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise ConfigError(field, str(out), "must be a directory")
    absolute = Path(os.path.abspath(out))
    if absolute == Path(absolute.anchor) or (st is not None and out.is_mount()):
        raise ConfigError(field, str(out), "must not be a mount point or the root folder")
    if Path.cwd() == absolute or Path.cwd().is_relative_to(absolute):
        raise ConfigError(field, str(out), "must not be the current folder or one above it")
    try:
        if absolute.parent.is_dir():
            with _parent_lock(absolute.parent):
                _note(recover(absolute), out)
                _check_owned(absolute, out, field, kind)
                os.rmdir(tempfile.mkdtemp(prefix=f".{absolute.name}.probe.", dir=absolute.parent))
        else:  # nothing is created before the write itself: probe the nearest existing folder
            ancestor = absolute.parent
            while not ancestor.is_dir():
                ancestor = ancestor.parent
            os.rmdir(tempfile.mkdtemp(prefix=".gen-controller.probe.", dir=ancestor))
    except OSError as exc:
        raise ConfigError(field, str(out), f"cannot be written ({exc.strerror or exc})") from None
    return out


def _check_owned(absolute: Path, shown: Path, field: str, kind: str) -> None:
    if not absolute.is_dir() or not any(absolute.iterdir()):
        return
    found = read_stamp(absolute)
    if found == kind:
        return
    if found is not None:
        raise ConfigError(field, str(shown), f"is an output of `gen-controller {found}`, not of "
                                             f"`gen-controller {kind}`; choose another folder")
    raise ConfigError(field, str(shown), f"exists and was not written by gen-controller (no {STAMP} stamp); "
                                         "choose another folder or empty it")


# ---- writes ---------------------------------------------------------------------------------------

def atomic_write_bytes(path: str | Path, data: bytes, field: str | None = None) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and ``os.replace``.

    An existing symlink, device or FIFO at ``path`` is refused (ConfigError naming ``field``),
    never replaced by a regular file.
    """
    path = Path(path)
    if field is not None:
        check_output_file(path, field)
    else:
        st = _lstat(path, "path")
        if st is not None and not stat.S_ISREG(st.st_mode):
            raise ConfigError("path", str(path), "exists and is not a regular file")
    path.parent.mkdir(parents=True, exist_ok=True)
    with _parent_lock(path.parent):
        for p in _strays(path):
            if p.name.startswith(f".{path.name}.tmp."):
                with contextlib.suppress(OSError):
                    os.unlink(p)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp.", dir=path.parent)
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


def atomic_write_text(path: str | Path, text: str, field: str | None = None) -> None:
    atomic_write_bytes(path, text.encode("utf-8"), field)


def atomic_write_tree(out_dir: str | Path, files: dict[str, bytes], field: str = "--out", *,
                      marker: str | None = None, kind: str | None = None) -> None:
    """Replace the directory ``out_dir`` by exactly ``files`` (relative path -> content) and the
    stamp of ``kind``, atomically.

    The new tree is written into a sibling temporary folder, then exchanged with the old one in one
    step (two renames where the exchange is unsupported); on any failure the existing ``out_dir`` is
    left untouched. See the module docstring for ownership and recovery. File-system errors
    (read-only or pseudo file systems, a busy mount point) become one-line :class:`ConfigError`s.
    """
    kind = _kind_of(marker, kind)
    out = check_output_dir(out_dir, field, kind=kind)
    absolute = Path(os.path.abspath(out))
    try:
        absolute.parent.mkdir(parents=True, exist_ok=True)
        with _parent_lock(absolute.parent):
            _check_owned(absolute, out, field, kind)   # again: the folder may have changed meanwhile
            _swap_tree(absolute, {**files, STAMP: stamp_bytes(kind)})
    except OSError as exc:
        raise ConfigError(field, str(out), f"cannot be written ({exc.strerror or exc})") from None


def _swap_tree(out: Path, files: dict[str, bytes]) -> None:
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.new.", dir=out.parent))
    try:
        for rel, data in sorted(files.items()):
            dest = tmp / rel
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(data)
            os.chmod(dest, 0o644)
        for d in sorted({(tmp / rel).parent for rel in files}):
            os.chmod(d, 0o755)
        _pause("staged")
        with _signals_held():
            if not out.exists():
                os.rename(tmp, out)
                return
            if exchange(tmp, out):
                _pause("exchanged")            # tmp now holds the old tree
                shutil.rmtree(tmp, ignore_errors=True)
                return
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.rmdir(old)
            os.rename(out, old)
            try:
                _pause("moved-aside")
                os.rename(tmp, out)
            except BaseException:
                os.rename(old, out)
                raise
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
