"""Where the scenarios get their vcan buses: the host kernel, or a user-mode-linux boot.

:func:`backend` answers once per process: ``"host"`` when ``ip link add ... type vcan`` works here
(root and a kernel with the vcan module), ``"uml"`` when user-mode-linux with its CAN modules is
installed, else None with :func:`unavailable_reason` saying in one line what to install.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess

from . import uml

INSTALL_HINT = ("no vcan: the host kernel has no vcan (or no root) and user-mode-linux is missing; "
                "install user-mode-linux, kmod, can-utils and iproute2 (Debian: scripts/setup.sh)")


def _ip(*args: str) -> bool:
    ip = shutil.which("ip")
    if ip is None:
        return False
    r = subprocess.run([ip, *args], capture_output=True, text=True, timeout=10)
    return r.returncode == 0


def host_bus_names() -> dict[str, int]:
    """Per-process interface names (parallel test workers must not share a host bus)."""
    tag = os.getpid() % 100000
    return {f"rsv{tag}a": 16, f"rsv{tag}b": 72}


def create_host_buses(buses: dict[str, int]) -> bool:
    """Create and bring up host vcan interfaces; False (and nothing left behind) if impossible."""
    made = []
    for name, mtu in buses.items():
        if not (_ip("link", "add", "dev", name, "type", "vcan") and _ip("link", "set", name, "mtu", str(mtu))
                and _ip("link", "set", "up", name)):
            for n in made + [name]:
                _ip("link", "del", n)
            return False
        made.append(name)
    return True


def delete_host_buses(buses: dict[str, int]) -> None:
    for name in buses:
        _ip("link", "del", name)


@functools.lru_cache(maxsize=1)
def host_vcan_works() -> bool:
    probe = {f"rsvp{os.getpid() % 100000}": 16}
    ok = create_host_buses(probe)
    if ok:
        delete_host_buses(probe)
    return ok


def backend() -> str | None:
    if os.environ.get("REGEN_CAN_BACKEND") in ("host", "uml"):
        return os.environ["REGEN_CAN_BACKEND"]
    if host_vcan_works():
        return "host"
    if uml.unavailable_reason() is None:
        return "uml"
    return None


def unavailable_reason() -> str | None:
    return None if backend() is not None else INSTALL_HINT + f" ({uml.unavailable_reason()})"
