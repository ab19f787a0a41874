"""The optional SI conversions of the fixed-point build must not turn a NaN measurement into a
plausible 0: the step has to see it as out of range (status RANGE, safe output, state held)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from codegen import params as P
from codegen.emit import build

PROG = r"""
#include <math.h>
#include <stdio.h>
#include "{p}.h"
#include "{p}_si.h"
int main(void) {{
    {p}_upper_instance u;
    {p}_current_instance c;
    {p}_upper_init(&u);
    {p}_current_init(&c);
    int16_or_32 ok = {p}_upper_step(&u, {p}_stroke_from_si(0.01), {p}_body_velocity_from_si(0.1));
    int16_or_32 bad = {p}_upper_step(&u, {p}_stroke_from_si(NAN), {p}_body_velocity_from_si(0.1));
    unsigned s1 = u.status;
    int16_or_32 bad2 = {p}_upper_step(&u, {p}_stroke_from_si(0.01), {p}_body_velocity_from_si(NAN));
    unsigned s2 = u.status;
    int16_or_32 v = {p}_current_step(&c, {p}_i_ref_from_si(1.0), {p}_i_meas_from_si(NAN));
    printf("%d %d %u %d %u %d %u %d\n", (int)ok, (int)bad, s1, (int)bad2, s2, (int)v, c.status,
           (int){p}_i_ref_from_si(NAN));
    return 0;
}}
"""


@pytest.mark.parametrize("precision, ctype", [("fixed16", "int16_t"), ("fixed32", "int32_t")])
def test_nan_measurements_flag_range(tmp_path, precision, ctype):
    cc = shutil.which("gcc")
    assert cc, "gcc is missing: apt-get install gcc (scripts/setup.sh)"
    em = build(P.load(None), "S1", precision=precision)
    for name, data in em.files.items():
        if name.endswith((".c", ".h")):
            (tmp_path / name).write_bytes(data)
    p = em.prefix
    (tmp_path / "t.c").write_text(PROG.format(p=p).replace("int16_or_32", ctype))
    flags = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow",
             "-Wdouble-promotion", "-Werror"]
    subprocess.run([cc, *flags, "-I", str(tmp_path), str(tmp_path / "t.c"), str(tmp_path / f"{p}.c"),
                    str(tmp_path / f"{p}_si.c"), "-o", str(tmp_path / "t"), "-lm"], check=True)
    out = subprocess.run([str(tmp_path / "t")], capture_output=True, text=True, check=True).stdout.split()
    ok, bad, s1, bad2, s2, v, cs, iref_nan = (int(x) for x in out)
    RANGE = 2
    assert ok != 0                      # a real input gives a real command
    assert bad == 0 and s1 & RANGE      # NaN stroke: safe output, RANGE
    assert bad2 == 0 and s2 & RANGE     # NaN body velocity: same
    assert v == 0 and cs & RANGE        # NaN measured current: 0 V, RANGE
    assert iref_nan == 0                # NaN reference: zero current, the safe command
