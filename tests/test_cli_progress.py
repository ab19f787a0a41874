"""Progress on a terminal only: with stderr on a pseudo-terminal a long command shows its phase and
elapsed time (or a progress bar); piped, stderr carries no progress and stdout never does."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(args: list[str], *, tty: bool, cwd: Path) -> tuple[int, str, str]:
    """Run ``python -m codegen args`` with stderr on a pty (``tty``) or a pipe; stdout is a pipe."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    cmd = [sys.executable, "-m", "codegen", *args]
    if not tty:
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd, timeout=300,
                           stdin=subprocess.DEVNULL)
        return r.returncode, r.stdout, r.stderr
    master, slave = os.openpty()
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave, env=env, cwd=cwd)
    os.close(slave)
    err = b""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                chunk = os.read(master, 65536)
            except OSError:        # EIO: the child closed its end
                break
            if not chunk:
                break
            err += chunk
        elif p.poll() is not None:
            break
    out = p.stdout.read().decode()
    rc = p.wait(timeout=30)
    os.close(master)
    return rc, out, err.decode(errors="replace")


@pytest.mark.parametrize("tty", [True, False], ids=["terminal", "pipe"])
def test_emit_progress_only_on_a_terminal(tmp_path, tty):
    rc, out, err = _run(["emit", "--scheme", "S1", "--out", "e", "--json"], tty=tty, cwd=tmp_path)
    assert rc == 0, err
    obj = json.loads(out)                      # stdout: the JSON object only
    assert obj["command"] == "emit"
    # the build phase lasts about 2 s here: shown (with its elapsed seconds) on a terminal
    shown = "gen-controller emit: S1: design" in err and " s" in err and "\r" in err
    assert shown is tty, err
    if tty:
        assert obj["timings_s"]["build"] > 0.5
    else:
        assert "\r" not in err


@pytest.mark.parametrize("tty", [True, False], ids=["terminal", "pipe"])
def test_simulate_progress_bar_only_on_a_terminal(tmp_path, tty):
    rc, out, err = _run(["simulate", "--scheme", "passive", "--duration", "2", "--json"], tty=tty, cwd=tmp_path)
    assert rc == 0, err
    json.loads(out)
    assert ("100.0 %" in err and "[####" in err) is tty, err
    assert "%" not in out


def test_generate_progress_on_a_terminal(tmp_path):
    rc, out, err = _run(["generate", "--out", "g"], tty=True, cwd=tmp_path)
    assert rc == 0, err
    assert "gen-controller generate: S1-S3" in err
    assert "\r" not in out and out.count("\n") == 3     # the three summary lines, nothing else
