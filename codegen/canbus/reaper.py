"""A watchdog process that cleans up after a bus run when its parent dies (even by SIGKILL).

Why: a Python ``finally`` runs on SIGINT (and on SIGTERM/SIGHUP once :func:`terminate_as_interrupt`
turned them into KeyboardInterrupt) but not on SIGKILL; a user-mode-linux guest runs in its own
process group (so a terminal's Ctrl-C does not reach it half-way) and would outlive a killed
parent, with its temporary folders. The watchdog is a tiny separate Python process reading a pipe
from the parent: lines register process groups (``G pgid``) and folders (``P path``) and
unregister them (``-G``, ``-P``); when the pipe reaches end-of-file (the parent exited, however)
it SIGKILLs the registered groups and removes the registered folders. A parent that cleaned up
itself unregisters first, so nothing is killed twice (no reused group ID is hit).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading

_WATCHDOG = r"""
import os, shutil, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)    # the terminal's Ctrl-C is the parent's to handle
signal.signal(signal.SIGHUP, signal.SIG_IGN)
groups, paths = set(), set()
for line in sys.stdin:
    op, _, arg = line.rstrip("\n").partition(" ")
    if op == "G": groups.add(int(arg))
    elif op == "-G": groups.discard(int(arg))
    elif op == "P": paths.add(arg)
    elif op == "-P": paths.discard(arg)
for g in groups:
    try:
        os.killpg(g, signal.SIGKILL)
    except OSError:
        pass
for p in paths:
    shutil.rmtree(p, ignore_errors=True)
"""

_lock = threading.Lock()
_proc: subprocess.Popen | None = None


def _send(line: str) -> None:
    global _proc
    with _lock:
        if _proc is None or _proc.poll() is not None:
            # its own session: a signal to the parent's process group does not end it early
            _proc = subprocess.Popen([sys.executable, "-I", "-S", "-c", _WATCHDOG], stdin=subprocess.PIPE,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     start_new_session=True, text=True, bufsize=1)
        try:
            _proc.stdin.write(line + "\n")
            _proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass


def watch_group(pgid: int) -> None:
    _send(f"G {int(pgid)}")


def unwatch_group(pgid: int) -> None:
    _send(f"-G {int(pgid)}")


def watch_path(path) -> None:
    _send(f"P {os.fspath(path)}")


def unwatch_path(path) -> None:
    _send(f"-P {os.fspath(path)}")


def watchdog_pid() -> int | None:
    """PID of the running watchdog (tests), or None."""
    with _lock:
        return _proc.pid if _proc is not None and _proc.poll() is None else None


@contextlib.contextmanager
def terminate_as_interrupt():
    """SIGTERM and SIGHUP raise KeyboardInterrupt in the main thread while the block runs (so the
    same ``finally`` clean-up runs as on Ctrl-C); the previous handlers come back afterwards.

    Only where nobody handles them yet: under ``gen-controller`` (codegen.cli.main raises its own
    KeyboardInterrupt subclass and exits 128 + n) this is a no-op; it matters for library callers."""
    if threading.current_thread() is not threading.main_thread() or any(
            signal.getsignal(s) not in (signal.SIG_DFL, None) for s in (signal.SIGTERM, signal.SIGHUP)):
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
