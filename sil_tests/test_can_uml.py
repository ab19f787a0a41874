"""The user-mode-linux runner: exit status out, vcan inside, bounded time, nothing left behind."""

from __future__ import annotations

import subprocess

import pytest

from codegen.canbus import uml

pytestmark = [pytest.mark.vcan]


def _need_uml():
    reason = uml.unavailable_reason()
    if reason:
        pytest.fail(reason, pytrace=False)


def _group_gone(pgid: int) -> bool:
    """No live process of the group, by ps (zombies only wait for init to reap them)."""
    out = subprocess.run(["ps", "-eo", "pgid=,stat="], capture_output=True, text=True, check=True).stdout
    return not any(int(g) == pgid and not st.startswith("Z")
                   for g, st in (line.split() for line in out.splitlines() if line.strip()))


def test_inner_exit_status_and_vcan_buses_come_out():
    _need_uml()
    r = uml.run("ip -o link show type vcan; cat /proc/sys/net/core/rmem_max; exit 7", timeout=60)
    assert r.returncode == 7 and not r.timed_out
    assert "vcan0" in r.output and "vcan1" in r.output and "mtu 72" in r.output
    assert int(r.output.split()[-1]) >= 16777216
    assert _group_gone(r.pgid)


def test_timeout_kills_the_boot_and_leaves_no_process():
    _need_uml()
    r = uml.run("sleep 600", timeout=8)
    assert r.timed_out and r.returncode == -1
    assert r.elapsed_s < 30
    assert _group_gone(r.pgid)
