"""Target specifications (flags, memory maps, boards) and the support files of the package; shared by
:func:`codegen.targets.build_files`, :mod:`.build` and :mod:`.pil` (which import it, not the package,
so that no import runs in a circle)."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

from ..cflags import STRICT
from ..errors import ConfigError

TARGETS = ("host", "cortex-m4f", "cortex-m0")


@dataclass(frozen=True)
class TargetSpec:
    """Compiler flags, memory map and emulator board of one target."""

    name: str
    cpu_flags: tuple[str, ...]
    machine: str | None
    board: str
    cpu: str
    flash: tuple[int, int]   # origin, length (bytes)
    ram: tuple[int, int]
    stack_size: int
    has_fpu: bool


SPECS = {
    "host": TargetSpec("host", (), None, "host", "host", (0, 0), (0, 0), 0, True),
    "cortex-m4f": TargetSpec("cortex-m4f", ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard",
                                            "-mfpu=fpv4-sp-d16"),
                             "mps2-an386", "MPS2 AN386", "Cortex-M4F", (0x00000000, 0x00400000),
                             (0x20000000, 0x00400000), 0x4000, True),
    "cortex-m0": TargetSpec("cortex-m0", ("-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft"),
                            "microbit", "BBC micro:bit (nRF51822)", "Cortex-M0", (0x00000000, 0x00040000),
                            (0x20000000, 0x00004000), 0x1000, False),
}

OPT_FLAGS = ("-O2", "-ffunction-sections", "-fdata-sections")
WARN_FLAGS = STRICT


def spec(target: str) -> TargetSpec:
    if target not in SPECS:
        raise ConfigError("--target", target, "allowed one of " + ", ".join(TARGETS))
    return SPECS[target]


def data_text(name: str) -> str:
    """A support file of this package (startup.c, semihost.c, ...)."""
    return resources.files(__package__).joinpath(name).read_text()


def linker_script(target: str) -> str:
    s = spec(target)
    if s.machine is None:
        raise ConfigError("--target", target, "has no linker script (host)")
    txt = data_text("cortex-m.ld.in")
    for key, val in {"BOARD": s.board, "CPU": s.cpu, "FLASH_NAME": "code memory",
                     "FLASH_ORIGIN": f"0x{s.flash[0]:08X}", "FLASH_LENGTH": f"0x{s.flash[1]:X}",
                     "RAM_ORIGIN": f"0x{s.ram[0]:08X}", "RAM_LENGTH": f"0x{s.ram[1]:X}",
                     "STACK_SIZE": f"0x{s.stack_size:X}"}.items():
        txt = txt.replace(f"@{key}@", val)
    return txt


def controller_sources(emission_files) -> list[str]:
    """The C sources of an emission that form the controller core (SI conversions excluded on
    targets without an FPU are still listed: the Makefile leaves them out there)."""
    return sorted(n for n in emission_files if n.endswith(".c") and "/" not in n)
