"""Run a shell scenario inside one user-mode-linux (UML) boot, with vcan buses.

Why: the scenarios need SocketCAN vcan, which many host kernels (containers, CI VMs) lack. Debian's
``user-mode-linux`` package runs a real Linux kernel as an ordinary process, with the host file
system as its root (hostfs) and the CAN modules (can, can-raw, can-dev, vcan) loadable, in about 2 s.

What the runner does, and why:

- PID 1 is a generated ``/bin/sh`` script: the kernel gives init no environment, so PATH and the
  variables the scenario needs come from a file; the script loads the modules with ``insmod``,
  creates the buses (``vcan``, MTU 72 so CAN FD frames pass), raises ``net.core.rmem_*`` (otherwise
  vcan drops frames silently when a receive queue fills), runs the scenario, writes its exit status
  to a file on hostfs and ends with ``poweroff -f`` (init must not exit).
- The host side bounds the run with a timeout, starts UML in its own process group and kills that
  group (only it) if the timeout expires, so no UML process is left behind; UML's ``uml_dir`` and
  memory file go to a private temporary folder (``TMPDIR``: a small /dev/shm breaks UML).
- AVX-512 hosts: the kernel of Debian's UML 6.1 saves the FPU state in a buffer smaller than the
  host's XSAVE area and the host refuses ``PTRACE_SETREGSET`` with EFAULT, so every UML process
  dies ("ptrace set fp regs failed, errno = 14"). A tiny ``LD_PRELOAD`` shim (compiled here, cached)
  completes such short writes with the tracee's current full state, which is exactly what a
  correctly sized buffer would have held for the parts UML does not manage.
"""

from __future__ import annotations

import glob
import hashlib
import os
import shlex
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from ..errors import UserError
from ..fsutil import cache_dir as _cache_dir

INSTALL_HINT = "install user-mode-linux and kmod (Debian: apt-get install user-mode-linux kmod can-utils; scripts/setup.sh)"

_SHIM_SRC = r"""
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <string.h>
#include <sys/types.h>
#include <sys/uio.h>
#define PTRACE_GETREGSET_ 0x4204
#define PTRACE_SETREGSET_ 0x4205
#define NT_X86_XSTATE_ 0x202
typedef long (*ptrace_fn)(int, pid_t, void *, void *);
static unsigned char full[65536] __attribute__((aligned(64)));
long ptrace(int request, ...)
{
    static ptrace_fn real;
    va_list ap;
    pid_t pid;
    void *addr, *data;
    va_start(ap, request);
    pid = va_arg(ap, pid_t);
    addr = va_arg(ap, void *);
    data = va_arg(ap, void *);
    va_end(ap);
    if (!real) real = (ptrace_fn)dlsym(RTLD_NEXT, "ptrace");
    if (request == PTRACE_SETREGSET_ && (long)addr == NT_X86_XSTATE_ && data) {
        struct iovec *iov = data;
        struct iovec fiov = { full, sizeof full };
        if (real(PTRACE_GETREGSET_, pid, (void *)(long)NT_X86_XSTATE_, &fiov) == 0 &&
            fiov.iov_len > iov->iov_len) {
            memcpy(full, iov->iov_base, iov->iov_len);
            return real(PTRACE_SETREGSET_, pid, (void *)(long)NT_X86_XSTATE_, &fiov);
        }
    }
    return real(request, pid, addr, data);
}
"""


def uml_binary() -> str | None:
    for cand in (shutil.which("linux.uml"), shutil.which("linux"), "/usr/bin/linux.uml"):
        if cand and os.path.exists(cand):
            try:
                with open(os.path.realpath(cand), "rb") as fh:
                    if fh.read(4) == b"\x7fELF":
                        return cand
            except OSError:
                continue
    return None


def module_dir() -> Path | None:
    """``.../kernel`` folder of the UML modules (with net/can/can.ko)."""
    for d in sorted(glob.glob("/usr/lib/uml/modules/*/kernel"), reverse=True):
        if os.path.exists(os.path.join(d, "net", "can", "can.ko")):
            return Path(d)
    return None


def insmod_binary() -> str | None:
    for cand in (shutil.which("insmod"), "/usr/sbin/insmod", "/sbin/insmod"):
        if cand and os.path.exists(cand):
            return cand
    return None


def unavailable_reason() -> str | None:
    """None if UML with CAN can run here, else one line saying what is missing."""
    if uml_binary() is None:
        return "user-mode-linux is not installed: " + INSTALL_HINT
    if module_dir() is None:
        return "the user-mode-linux CAN modules are missing (/usr/lib/uml/modules): " + INSTALL_HINT
    if insmod_binary() is None:
        return "insmod (kmod) is missing: " + INSTALL_HINT
    if shutil.which("ip") is None:
        return "ip (iproute2) is missing: apt-get install iproute2"
    return None


def ptrace_shim() -> Path | None:
    """The LD_PRELOAD shim (built once, cached by source hash); None without a C compiler."""
    cc = shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
    if cc is None:
        return None
    tag = hashlib.sha256(_SHIM_SRC.encode()).hexdigest()[:12]
    so = _cache_dir() / f"uml-xstate-shim-{tag}.so"
    if so.exists():
        return so
    with tempfile.TemporaryDirectory() as td:
        src = Path(td) / "shim.c"
        src.write_text(_SHIM_SRC)
        tmp = so.parent / f".{so.name}.{os.getpid()}"
        r = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(tmp), str(src), "-ldl"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            return None
        os.replace(tmp, so)
    return so


@dataclass(frozen=True)
class UmlResult:
    returncode: int          # the scenario's exit status (inside), or -1 if it never reported one
    console: str             # UML console output (CRLF normalised)
    output: str              # the scenario's stdout + stderr
    elapsed_s: float
    timed_out: bool
    pgid: int                # process group UML ran in (gone when run() returns)


def _init_script(env_file: Path, command: str, out_file: Path, rc_file: Path, buses: dict[str, int]) -> str:
    mods = module_dir()
    insmod = insmod_binary()
    lines = ["#!/bin/sh",
             "export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
             "mount -t proc proc /proc 2>/dev/null",
             "mount -t sysfs sysfs /sys 2>/dev/null",
             f". {shlex.quote(str(env_file))}"]
    for ko in ("net/can/can.ko", "net/can/can-raw.ko", "drivers/net/can/dev/can-dev.ko",
               "drivers/net/can/vcan.ko"):
        lines.append(f"{insmod} {shlex.quote(str(mods / ko))} 2>/dev/null")
    for name, mtu in buses.items():
        lines.append(f"ip link add dev {name} type vcan && ip link set {name} mtu {mtu} && ip link set up {name}")
    lines += ["echo 4194304 > /proc/sys/net/core/rmem_default",
              "echo 16777216 > /proc/sys/net/core/rmem_max",
              "echo 1048576 > /proc/sys/net/core/wmem_default",
              f"( {command} ) > {shlex.quote(str(out_file))} 2>&1",
              f"echo $? > {shlex.quote(str(rc_file))}",
              "sync",
              "poweroff -f"]
    return "\n".join(lines) + "\n"


def run(command: str, *, env: dict[str, str] | None = None, timeout: float = 120.0,
        buses: dict[str, int] | None = None, mem: str = "1024M") -> UmlResult:
    """Boot UML, run ``command`` (a shell command line) with vcan ``buses`` (name -> MTU) up.

    Parameters
    ----------
    command : run by /bin/sh inside; its exit status is returned.
    env : variables exported inside (PATH is set by the runner).
    timeout : s, wall-clock bound of the whole boot; on expiry UML is killed.
    """
    reason = unavailable_reason()
    if reason:
        raise UserError(reason)
    buses = buses or {"vcan0": 16, "vcan1": 72}
    from . import reaper

    work = Path(tempfile.mkdtemp(prefix="uml-run-"))      # honours TMPDIR
    reaper.watch_path(work)
    try:
        return _run_in(work, command, env, timeout, buses, mem)
    finally:
        shutil.rmtree(work, ignore_errors=True)
        reaper.unwatch_path(work)


def _run_in(work: Path, command: str, env, timeout: float, buses: dict[str, int], mem: str) -> UmlResult:
    from . import reaper

    env_file, out_file, rc_file = work / "env.sh", work / "out.txt", work / "rc.txt"
    env_lines = [f"export {k}={shlex.quote(str(v))}" for k, v in (env or {}).items()]
    env_file.write_text("\n".join(env_lines) + "\n")
    init = work / "init.sh"
    init.write_text(_init_script(env_file, command, out_file, rc_file, buses))
    init.chmod(0o755)
    uml_dir = work / "uml"
    uml_dir.mkdir()
    mem_dir = _mem_dir(work, mem)
    host_env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "TMPDIR": mem_dir,
                "HOME": str(work)}
    shim = ptrace_shim()
    if shim is not None:
        host_env["LD_PRELOAD"] = str(shim)
    argv = [uml_binary(), f"mem={mem}", "rootfstype=hostfs", "rw", f"init={init}", "quiet",
            f"uml_dir={uml_dir}", "con=null", "con0=null,fd:1", "ssl=null"]
    t0 = time.monotonic()
    timed_out = False
    with open(work / "console.txt", "wb") as console:
        # own session and process group: a terminal's Ctrl-C reaches only us, and _kill_group ends
        # exactly the guest; the reaper kills the group should this process die without clean-up
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=console, stderr=subprocess.STDOUT,
                                env=host_env, start_new_session=True)
        reaper.watch_group(proc.pid)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            timed_out = True
            _kill_group(proc)
        finally:
            if proc.poll() is None:
                _kill_group(proc)
            _kill_group(proc)  # UML helper processes that outlived the kernel process, if any
            reaper.unwatch_group(proc.pid)
    elapsed = time.monotonic() - t0
    text = (work / "console.txt").read_bytes().decode("utf-8", "replace").replace("\r\n", "\n")
    output = out_file.read_text(errors="replace") if out_file.exists() else ""
    try:
        rc = int(rc_file.read_text().strip())
    except (OSError, ValueError):
        rc = -1
    return UmlResult(returncode=rc, console=text, output=output, elapsed_s=elapsed, timed_out=timed_out,
                     pgid=proc.pid)


def _mem_dir(work: Path, mem: str) -> str:
    """/dev/shm when it can hold UML's memory file (tmpfs is faster), else the work folder."""
    need = int(mem.rstrip("M")) * 2**20 if mem.endswith("M") else 2**30
    try:
        st = os.statvfs("/dev/shm")
        if st.f_bavail * st.f_frsize > 2 * need and os.access("/dev/shm", os.W_OK):
            return "/dev/shm"
    except OSError:
        pass
    return str(work)


def live_group_members(pgid: int) -> list[int]:
    """PIDs of the processes of group ``pgid`` that are not zombies (from /proc)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()
        if len(fields) > 2 and int(fields[2]) == pgid and fields[0] != "Z":
            pids.append(int(entry))
    return pids


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL UML's own process group (and only it), then wait until no member is alive."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        pass
    deadline = time.monotonic() + 5.0
    while live_group_members(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
