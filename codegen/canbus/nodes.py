"""Sources and executables of the two C nodes (suspension ECU, motor drive).

Each node = generated controller C (:func:`codegen.emit.build`: ``<prefix>_upper`` for the ECU,
``<prefix>_current`` for the drive) + the generated frame C + the portable node logic
(``susp_nodes.c``) + a small Linux SocketCAN layer and main. Built with the host C compiler under
the project's strict warning flags.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from .. import misra
from ..errors import UserError
from .dbc import Network, _env
from .frames import CFLAGS_STRICT, context, frame_sources

# bench link (susp_hil.h): IDs, 64-byte CAN FD frames with an 8-byte header
HIL = {"sense_id": 0x300, "actuate_id": 0x301, "model_id": 0x302, "frame_len": 64, "header_len": 8}
HIL_PART_LEN = HIL["frame_len"] - HIL["header_len"]


def hil_stream_bytes(n_sub: int) -> dict[str, int]:
    """Bytes of each bench-link stream for ``n_sub`` current-loop samples per cycle (the
    SUSP_HIL_*_BYTES of susp_hil.h): model, sense (per cycle), actuate (per cycle)."""
    return {"model": 16 * (n_sub - 1), "sense": 16 * n_sub + 8, "actuate": 9 * n_sub + 8}


def hil_parts(n_bytes: int) -> int:
    """64-byte frames that carry a stream of ``n_bytes`` (SUSP_HIL_PARTS)."""
    return -(-n_bytes // HIL_PART_LEN)
NODE_TEMPLATES = ("susp_nodes.h", "susp_nodes.c", "susp_step.h", "susp_step.c", "susp_report.h",
                  "susp_report.c", "can_socket.h", "can_socket.c", "susp_hil.h", "susp_ecu_main.c",
                  "susp_drive_main.c")
PORTABLE = ("susp_can.c", "susp_nodes.c", "susp_step.c")
#: hosted (stdio) harness C, not part of an ECU: the nodes' JSON reports, used by the mains and
#: by the ctypes library of ``can-demo --bus virtual``
REPORT = "susp_report.c"
LIBRARY = "libsusp_nodes.so"


@dataclass(frozen=True)
class NodeBuild:
    """Paths of the built executables and of their sources."""

    directory: Path
    ecu: Path
    drive: Path
    prefix: str


def node_sources(net: Network, emission) -> dict[str, bytes]:
    """All C files of both nodes: relative name -> bytes (deterministic)."""
    prefix = emission.prefix
    env = _env()
    ctx = context(net) | {"prefix": prefix, "PREFIX": prefix.upper(), "hil": HIL}
    files = dict(frame_sources(net))
    for name in NODE_TEMPLATES:
        tmpl = "can/hil.h.j2" if name == "susp_hil.h" else f"can/{name}.j2"
        files[name] = env.get_template(tmpl).render(**ctx).encode()
    for name, data in emission.files.items():
        if name.endswith((".c", ".h")) and "/" not in name:
            files[name] = data
    # MISRA C:2012 record of the frame and node logic (what goes onto the ECUs)
    checked = {n: files[n] for n in files if n in misra.CAN_CHECKED}
    files["MISRA_DEVIATIONS.md"] = misra.deviations_markdown(checked, "CAN frame and node logic").encode()
    return files


def compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
    if cc is None:
        raise UserError("no C compiler found: install gcc (scripts/setup.sh)")
    return cc


def build_nodes(net: Network, emission, out_dir: str | Path, *, sanitize: bool | str = False,
                cc: str | None = None) -> NodeBuild:
    """Write the sources to ``out_dir`` and compile ``susp_ecu`` and ``susp_drive`` there.

    ``sanitize``: True for ASan + UBSan, or a ``-fsanitize=`` list such as "undefined" (inside
    user-mode-linux ASan cannot map its shadow memory; UBSan needs none)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = node_sources(net, emission)
    for name, data in files.items():
        p = out / name
        if not p.exists() or p.read_bytes() != data:
            p.write_bytes(data)
    cc = cc or compiler()
    prefix = emission.prefix
    flags = [*CFLAGS_STRICT, "-O2"]
    if sanitize:
        which = "address,undefined" if sanitize is True else str(sanitize)
        flags += ["-g", f"-fsanitize={which}", "-fno-sanitize-recover=all"]
    common = [*PORTABLE, REPORT, "can_socket.c"]
    targets = {"susp_ecu": ["susp_ecu_main.c", f"{prefix}_upper.c", f"{prefix}_current.c"],
               "susp_drive": ["susp_drive_main.c", f"{prefix}_upper.c", f"{prefix}_current.c"]}
    tag = hashlib.sha256(b"".join(files[k] for k in sorted(files)) + " ".join(flags).encode()).hexdigest()[:16]
    stamp = out / ".build-tag"
    paths = {t: out / t for t in targets}
    if stamp.exists() and stamp.read_text() == tag and all(p.exists() for p in paths.values()):
        return NodeBuild(out, paths["susp_ecu"], paths["susp_drive"], prefix)
    for target, srcs in targets.items():
        cmd = [cc, *flags, "-I", str(out), "-o", str(out / target),
               *[str(out / s) for s in common + srcs], "-lm"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise UserError(f"cannot build {target}: {r.stderr.strip()[:400]}")
    stamp.write_text(tag)
    return NodeBuild(out, paths["susp_ecu"], paths["susp_drive"], prefix)


def build_library(net: Network, emission, out_dir: str | Path, *, cc: str | None = None) -> Path:
    """Compile the portable node logic of both nodes (frame C, ``susp_nodes.c``, ``susp_step.c``
    and the controller C) and the report harness ``susp_report.c`` into one shared library in ``out_dir`` and return its path.

    Why: where no SocketCAN exists (python-can's ``virtual`` interface, macOS, Windows) the same
    generated C runs the ECU and the drive, called through ctypes by :mod:`.cnodes`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = node_sources(net, emission)
    for name, data in files.items():
        p = out / name
        if not p.exists() or p.read_bytes() != data:
            p.write_bytes(data)
    cc = cc or compiler()
    prefix = emission.prefix
    flags = [*CFLAGS_STRICT, "-O2", "-fPIC", "-shared"]
    srcs = [*PORTABLE, REPORT, f"{prefix}_upper.c", f"{prefix}_current.c"]
    tag = hashlib.sha256(b"".join(files[k] for k in sorted(files)) + " ".join(flags).encode()).hexdigest()[:16]
    lib = out / LIBRARY
    stamp = out / ".library-tag"
    if stamp.exists() and stamp.read_text() == tag and lib.exists():
        return lib
    tmp = out / f".{LIBRARY}.{os.getpid()}"
    r = subprocess.run([cc, *flags, "-I", str(out), "-o", str(tmp), *[str(out / f) for f in srcs], "-lm"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise UserError(f"cannot build {LIBRARY}: {r.stderr.strip()[:400]}")
    os.replace(tmp, lib)
    stamp.write_text(tag)
    return lib
