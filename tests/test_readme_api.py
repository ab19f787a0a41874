"""The Python API example of README.md runs as written (design -> discretize -> emit -> simulate),
and what it writes is what the command line writes for the same design."""

from __future__ import annotations

import re
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _api_block() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Python API"):]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert blocks, "README.md: no ```python block under '### Python API'"
    return blocks[0]


def test_readme_python_api_example_runs(tmp_path):
    code = _api_block()
    for name in ("designs.load_design", "discretize.discretize", "emit.emission", ".write(", "simulate.run"):
        assert name in code, f"the README example no longer shows {name}"
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "HOME": str(Path.home())}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    # the gamma recorded in the packaged design file, read here as plain JSON
    recorded = json.loads((ROOT / "codegen" / "data" / "designs" / "S1.json").read_text())["gamma"]
    assert lines[0].startswith(f"gamma {recorded:.6g}") and "peak body acceleration" in lines[-1], proc.stdout
    # the folder the example wrote is the default emission of S1 (= generated/S1, the packaged design)
    out = tmp_path / "out" / "S1"
    ours = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    ref = ROOT / "generated" / "S1"
    assert ours == {p.relative_to(ref).as_posix(): p.read_bytes() for p in ref.rglob("*") if p.is_file()}
