"""Build the FMI 2.0 or 3.0 Co-Simulation FMU of one emission: wrapper C, modelDescription.xml, gcc, zip."""

from __future__ import annotations

import hashlib
import io
import json
import re
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from .. import __version__
from ..cflags import STRICT
from ..errors import ConfigError, UserError
from ..templating import environment, template_dir

FMI_VERSION = "2.0"  # the default
FMI_VERSIONS = ("2.0", "3.0")


@dataclass(frozen=True)
class Standard:
    """What differs between the FMI versions: platform folder, headers, templates."""

    version: str
    platform: str            # binaries/<platform>/
    headers: tuple[str, ...]
    header_dir: Path
    wrapper: str             # template of the wrapper C
    model_description: str   # template of modelDescription.xml
    wrapper_suffix: str      # <model_identifier><suffix>.c

    @property
    def templates(self) -> tuple[str, ...]:
        return (self.wrapper, "fmu/_sample.c.j2", self.model_description, "fmu/buildDescription.xml.j2")


_HERE = Path(__file__).resolve().parent
STANDARDS = {
    "2.0": Standard("2.0", "linux64", ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
                    _HERE / "fmi2", "fmu/fmi2_cs.c.j2", "fmu/modelDescription.xml.j2", "_fmi2"),
    # FMI 3.0 names platforms <arch>-<os>; it has no memory callbacks (the wrapper uses calloc/free)
    "3.0": Standard("3.0", "x86_64-linux", ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h"),
                    _HERE / "fmi3", "fmu/fmi3_cs.c.j2", "fmu/modelDescription3.xml.j2", "_fmi3"),
}
PLATFORM = STANDARDS[FMI_VERSION].platform
HEADERS = STANDARDS[FMI_VERSION].headers
HEADER_DIR = STANDARDS[FMI_VERSION].header_dir
TEMPLATES = STANDARDS[FMI_VERSION].templates
# the flags of the SIL library (codegen.sil.compile_library): the FMU's controller objects are the
# SIL's, instruction for instruction, so both give bit-identical outputs for the same inputs
OPT_FLAGS = ("-O2", "-fPIC")
ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed entry timestamps: the same inputs give the same FMU bytes


class FmuError(UserError):
    """The FMU cannot be built here (no C compiler, or the generated C does not build cleanly)."""


@dataclass(frozen=True)
class Fmu:
    """A built FMU.

    model_identifier : str
        C name of the model; the binary is ``binaries/linux64/<model_identifier>.so``.
    guid : str
        ``{uuid}`` derived from the sha256 of everything the FMU is built from.
    step_size : float
        Communication step (s) = the current-loop period of the emission.
    data : bytes
        The ``.fmu`` archive.
    entries : dict
        Archive path -> content (bytes), as zipped.
    """

    model_identifier: str
    guid: str
    scheme: str
    precision: str
    step_size: float
    data: bytes
    entries: dict = field(default_factory=dict)
    compiler: str = ""
    variables: tuple = ()
    fmi_version: str = FMI_VERSION

    @property
    def filename(self) -> str:
        return f"{self.model_identifier}.fmu"

    def manifest(self) -> dict:
        """What the output folder's ``manifest.json`` records about this FMU."""
        return {"generator": f"regen-suspension-codegen {__version__}", "fmi_version": self.fmi_version,
                "fmu_type": "CoSimulation", "model_identifier": self.model_identifier, "guid": self.guid,
                "scheme": self.scheme, "precision": self.precision, "step_size_s": self.step_size,
                "platforms": [STANDARDS[self.fmi_version].platform], "compiler": self.compiler,
                "cflags": list(STRICT + OPT_FLAGS), "fmu": self.filename,
                "fmu_sha256": hashlib.sha256(self.data).hexdigest(),
                "entries": {n: hashlib.sha256(b).hexdigest() for n, b in sorted(self.entries.items())},
                "variables": list(self.variables)}

    def write(self, out_dir: str | Path, field_name: str = "--out") -> dict[str, bytes]:
        """Replace ``out_dir`` by ``<model_identifier>.fmu`` and ``manifest.json`` (atomically);
        returns the files written."""
        from ..fsutil import atomic_write_tree
        files = {self.filename: self.data,
                 "manifest.json": (json.dumps(self.manifest(), indent=1, sort_keys=True) + "\n").encode()}
        atomic_write_tree(out_dir, files, field_name)
        return files


def model_identifier(prefix: str, precision: str) -> str:
    """``regen_s1_float``, ``regen_s1_double``, ``regen_s1_fixed32`` ...: one name per scheme and
    precision (float and double emissions share the C prefix)."""
    return f"{prefix.split('_fx')[0]}_{precision}"


def variables(status_bits: dict[str, int], ranges) -> list[dict]:
    """The scalar variables in modelDescription order (index = position + 1).

    ``status_bits``: name -> bit of the emitted headers; ``ranges``: the emission's
    :class:`~codegen.discretize.InputRanges` (plausibility limits, SI units)."""
    def limit(x: float, unit: str) -> str:
        return f"; plausibility limit +/- {x:g} {unit} (beyond: safe output, status RANGE)"

    bits = ", ".join(f"{v} {k}" for k, v in sorted(status_bits.items(), key=lambda kv: kv[1]))
    inp = dict(type="Real", causality="input", variability="continuous", initial=None, start="0.0")
    out = dict(causality="output", variability="discrete", initial="calculated", start=None)
    return [
        dict(inp, name="stroke", vr=0, unit="m",
             description="suspension stroke (deflection)" + limit(ranges.stroke, "m")),
        dict(inp, name="body_velocity", vr=1, unit="m/s",
             description="vertical body velocity" + limit(ranges.body_velocity, "m/s")),
        dict(inp, name="i_meas", vr=2, unit="A",
             description="measured motor current" + limit(ranges.current, "A")),
        dict(out, type="Real", name="voltage", vr=3, unit="V",
             description="terminal voltage command of the current loop, held over the step"),
        dict(out, type="Real", name="i_ref", vr=4, unit="A",
             description="current reference of the upper controller, held between its samples"),
        dict(out, type="Integer", name="status", vr=5, unit=None,
             description=f"status bits of the last sample: upper controller | current loop << 8 (bits: {bits})"),
        dict(out, type="Integer", name="faults", vr=6, unit=None,
             description="OR of the status bits since the last reset (same layout as status)"),
    ]


_STATUS = re.compile(r"#define \w+?_STATUS_(\w+)\s+(\d+)u")


def _status_bits(files: dict[str, bytes]) -> dict[str, int]:
    """The status bits the emitted headers define (NONFINITE, RANGE, SATURATED, OVERFLOW ...)."""
    bits: dict[str, int] = {}
    for name in sorted(files):
        if name.endswith(".h"):
            for m in _STATUS.finditer(files[name].decode()):
                bits[m.group(1)] = int(m.group(2))
    return bits


def _find_gcc(compiler: str, platform: str = PLATFORM) -> str:
    path = shutil.which(compiler)
    if path is None:
        raise FmuError(f"C compiler {compiler!r} not found: the FMU's {platform} binary needs it "
                       f"(apt-get install gcc; scripts/setup.sh does)")
    return path


def _compile(cc: str, sources: dict[str, bytes], so_name: str, std: Standard = STANDARDS[FMI_VERSION]) -> bytes:
    """The shared library of ``sources`` (name -> bytes) built in a private folder with the headers
    of ``std``."""
    with tempfile.TemporaryDirectory(prefix="regen-fmu-") as td:
        d = Path(td)
        for name, data in sources.items():
            (d / name).write_bytes(data)
        for h in std.headers:
            shutil.copyfile(std.header_dir / h, d / h)
        cmd = [cc, *STRICT, *OPT_FLAGS, "-shared", "-o", so_name,
               *sorted(n for n in sources if n.endswith(".c")), "-lm"]
        proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
        if proc.returncode != 0 or proc.stderr.strip():
            first = (proc.stderr.strip().splitlines() or ["no output"])[0]
            raise FmuError(f"building the FMU binary failed ({' '.join(cmd[:1] + cmd[-3:])}, exit "
                           f"{proc.returncode}): {first}")
        return (d / so_name).read_bytes()


def _compiler_version(cc: str) -> str:
    proc = subprocess.run([cc, "--version"], capture_output=True, text=True)
    return (proc.stdout.splitlines() or [""])[0].strip()


def _zip(entries: dict[str, bytes]) -> bytes:
    """A zip of ``entries``, sorted, fixed timestamps and permissions (deterministic bytes)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3  # unix, so external_attr is read as mode bits
            info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            zf.writestr(info, entries[name], compress_type=zipfile.ZIP_DEFLATED, compresslevel=9)
    return buf.getvalue()


def _guid(ident: str, precision: str, files: dict[str, bytes], std: Standard = STANDARDS[FMI_VERSION]) -> str:
    """``{uuid}`` from the sha256 of everything the FMU is built from (emitted C, templates, headers)."""
    h = hashlib.sha256(f"{__version__}\0{ident}\0{precision}\0{std.version}\0".encode())
    for name in sorted(files):
        h.update(name.encode() + b"\0" + files[name] + b"\0")
    for t in std.templates:
        h.update((template_dir() / t).read_bytes() + b"\0")
    for hdr in std.headers:
        h.update((std.header_dir / hdr).read_bytes() + b"\0")
    h.update(" ".join(STRICT + OPT_FLAGS).encode())
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"


def build_fmu(em, *, compiler: str = "gcc", fmi_version: str = FMI_VERSION) -> Fmu:
    """The FMI 2.0 or 3.0 Co-Simulation FMU of the emission ``em`` (:class:`~codegen.emit.Emission`).

    Parameters
    ----------
    em : Emission of a host target, any precision (float, double, fixed16, fixed32).
    compiler : the C compiler of the linux64 (FMI 3.0: x86_64-linux) binary (gcc; the SIL library's default).
    fmi_version : "2.0" or "3.0". Both wrap the same C with the same sample function
        (``templates/fmu/_sample.c.j2``); FMI 3.0 variables are Float64/Int32, the GUID is the
        instantiationToken, and the instance memory comes from calloc (FMI 3.0 has no callbacks).

    Returns
    -------
    Fmu ; raises :class:`FmuError` (one line) when the binary cannot be built, ConfigError for an
    emission of a Cortex-M target.
    """
    if fmi_version not in STANDARDS:
        raise ConfigError("--fmi-version", fmi_version, "allowed one of " + ", ".join(FMI_VERSIONS))
    std = STANDARDS[fmi_version]
    if em.target != "host":
        raise ConfigError("--target", em.target, f"the FMU's binary is for {std.platform}: emit for host")
    dd = em.discrete
    fixed = em.precision.startswith("fixed")
    ident = model_identifier(em.prefix, em.precision)
    c_files = {n: b for n, b in sorted(em.files.items()) if n.endswith((".c", ".h")) and "/" not in n}
    guid = _guid(ident, em.precision, c_files, std)
    ts = float(dd.ts_lower)
    ts_text = f"{ts:.17g}"
    if float(f"{ts:g}") == ts:
        ts_text = f"{ts:g}"
    env = environment("fixed")
    ctx = {"model_identifier": ident, "prefix": em.prefix, "precision": em.precision, "guid": guid,
           "generator": f"regen-suspension-codegen {__version__}", "digest": dd.design.params.digest(),
           "ts_text": ts_text, "ts_literal": f"{ts!r}", "fixed": fixed,
           "controller_header": f"{em.prefix}_si.h" if fixed else f"{em.prefix}_ctrl.h",
           "real": f"{em.prefix}_real", "word": "int16_t" if em.precision == "fixed16" else "int32_t",
           "platform": std.platform, "time_vr": 7}  # FMI 3.0: the independent variable, after the 7 of variables()
    wrapper_name = f"{ident}{std.wrapper_suffix}.c"
    wrapper = env.get_template(std.wrapper).render(**ctx).encode()
    sources = dict(c_files, **{wrapper_name: wrapper})
    c_sources = sorted(n for n in sources if n.endswith(".c"))
    if fixed:  # the wrapper converts SI values with the emission's optional _si.c (kept in)
        assert f"{em.prefix}_si.c" in c_sources, c_sources
    var = variables(_status_bits(c_files), dd.ranges)
    assert ctx["time_vr"] == len(var)  # value references 0 .. len - 1, then time
    d = dd.design
    desc = (f"Two-layer regenerative-suspension controller {d.scheme} ({d.mode} mode, gamma {d.gamma:.6g}), "
            f"{em.precision}: upper controller at {1 / dd.ts_upper:g} Hz, current loop at {1 / ts:g} Hz "
            f"(one communication step = one current-loop sample)")
    md = env.get_template(std.model_description).render(
        model_name=f"{em.prefix} two-layer controller ({em.precision})", description=desc,
        version=__version__, c_sources=c_sources,
        variables=[dict(v, type3={"Real": "Float64", "Integer": "Int32"}[v["type"]]) for v in var],
        output_indices=[i + 1 for i, v in enumerate(var) if v["causality"] == "output"],
        output_vrs=[v["vr"] for v in var if v["causality"] == "output"], **ctx).encode()
    bd = env.get_template("fmu/buildDescription.xml.j2").render(
        c_sources=c_sources, flags=list(STRICT + OPT_FLAGS), **ctx).encode()
    cc = _find_gcc(compiler, std.platform)
    so = _compile(cc, sources, f"{ident}.so", std)
    lic = f"documentation/licenses/fmi{fmi_version[0]}-headers-LICENSE.txt"
    entries = {"modelDescription.xml": md, f"binaries/{std.platform}/{ident}.so": so,
               "sources/buildDescription.xml": bd, lic: (std.header_dir / "LICENSE.txt").read_bytes()}
    for name, data in sources.items():
        entries[f"sources/{name}"] = data
    for name in ("README.md", "manifest.json"):
        if name in em.files:
            entries[f"documentation/{name}"] = em.files[name]
    return Fmu(model_identifier=ident, guid=guid, scheme=d.scheme, precision=em.precision, step_size=ts,
               data=_zip(entries), entries=entries, compiler=_compiler_version(cc), variables=tuple(var),
               fmi_version=fmi_version)
