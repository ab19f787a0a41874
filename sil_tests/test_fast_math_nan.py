"""NaN guards that survive ``-ffast-math``.

``-ffast-math`` lets the compiler assume that no value is NaN or infinite, so ``x != x``, ``isnan``
and the NaN behaviour of comparison chains may be folded away. The generated input checks test
the IEEE-754 bits as integers instead. Here the float and double controllers and the fixed-point
SI wrapper are built with ``-O2 -ffast-math`` (gcc and clang, strict warnings) and fed NaN and
infinities; the results are held against the behaviour the generated headers document:

- float/double ``<prefix>_upper.h`` / ``_current.h``: a NaN or infinite input returns 0 A (0 V)
  with status NONFINITE and the state held; an input beyond its plausibility range gives RANGE;
- fixed-point ``<prefix>_si.h``: a NaN measurement gives the most negative integer (the step
  then flags RANGE, output 0), a NaN current reference gives 0.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from codegen.cflags import STRICT
from silcommon import emission

FAST = ("-O2", "-ffast-math")

FLOAT_PROG = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "{p}_ctrl.h"

static void report(const char *what, double out, unsigned status, int held)
{{
    printf("%s %a %u %d\n", what, out, status, held);
}}

int main(void)
{{
    static const double bad[] = {{ (double)NAN, -(double)NAN, (double)INFINITY, -(double)INFINITY }};
    {p}_upper_instance u;
    {p}_current_instance c;
    {p}_ctrl_instance k;
    {p}_upper_instance before;
    {p}_current_instance cbefore;
    unsigned i;
    {p}_upper_init(&u);
    {p}_current_init(&c);
    {p}_ctrl_init(&k);
    /* a real sample first, so that the held state is not all zero */
    double r = (double){p}_upper_step(&u, ({p}_real)0.01, ({p}_real)0.1);
    report("valid", r, u.status, 1);
    for (i = 0u; i < 4u; ++i) {{
        before = u;
        r = (double){p}_upper_step(&u, ({p}_real)bad[i], ({p}_real)0.1);
        report("stroke", r, u.status, memcmp(before.xi, u.xi, sizeof u.xi) == 0);
        before = u;
        r = (double){p}_upper_step(&u, ({p}_real)0.01, ({p}_real)bad[i]);
        report("velocity", r, u.status, memcmp(before.xi, u.xi, sizeof u.xi) == 0);
        (void){p}_current_step(&c, ({p}_real)1.0, ({p}_real)0.5);
        cbefore = c;
        r = (double){p}_current_step(&c, ({p}_real)bad[i], ({p}_real)0.5);
        report("i_ref", r, c.status, memcmp(&cbefore.sigma, &c.sigma, sizeof c.sigma) == 0);
        cbefore = c;
        r = (double){p}_current_step(&c, ({p}_real)1.0, ({p}_real)bad[i]);
        report("i_meas", r, c.status, memcmp(&cbefore.sigma, &c.sigma, sizeof c.sigma) == 0);
        {p}_ctrl_reset(&k);
        /* the two-layer step: its upper sample gives the held reference 0 A */
        (void){p}_ctrl_step(&k, ({p}_real)bad[i], ({p}_real)0.1, ({p}_real)0.5);
        report("ctrl", (double)k.i_ref, k.upper.status, 1);
    }}
    before = u;
    r = (double){p}_upper_step(&u, ({p}_real)1.0, ({p}_real)0.1);
    report("range", r, u.status, memcmp(before.xi, u.xi, sizeof u.xi) == 0);
    printf("bits %u %u %u\n", {P}_STATUS_NONFINITE, {P}_STATUS_RANGE, {P}_STATUS_SATURATED);
    return 0;
}}
"""

FIXED_PROG = r"""
#include <math.h>
#include <stdio.h>
#include "{p}.h"
#include "{p}_si.h"
int main(void)
{{
    static const double bad[] = {{ (double)NAN, -(double)NAN }};
    {p}_upper_instance u;
    {p}_current_instance c;
    unsigned i;
    {p}_upper_init(&u);
    {p}_current_init(&c);
    long r = (long){p}_upper_step(&u, {p}_stroke_from_si(0.01), {p}_body_velocity_from_si(0.1));
    printf("valid %ld %u\n", r, u.status);
    for (i = 0u; i < 2u; ++i) {{
        r = (long){p}_upper_step(&u, {p}_stroke_from_si(bad[i]), {p}_body_velocity_from_si(0.1));
        printf("stroke %ld %u\n", r, u.status);
        r = (long){p}_upper_step(&u, {p}_stroke_from_si(0.01), {p}_body_velocity_from_si(bad[i]));
        printf("velocity %ld %u\n", r, u.status);
        r = (long){p}_current_step(&c, {p}_i_ref_from_si(1.0), {p}_i_meas_from_si(bad[i]));
        printf("i_meas %ld %u\n", r, c.status);
        printf("si %ld %ld %ld %ld\n", (long){p}_stroke_from_si(bad[i]), (long){p}_body_velocity_from_si(bad[i]),
               (long){p}_i_meas_from_si(bad[i]), (long){p}_i_ref_from_si(bad[i]));
    }}
    printf("bits %u\n", {P}_STATUS_RANGE);
    return 0;
}}
"""


def _doc(data: bytes) -> str:
    """A header's text with the comment layout (line breaks, leading '*') removed."""
    return " ".join(w for w in data.decode().split() if w != "*")


def _compiler(name: str) -> str:
    cc = shutil.which(name)
    assert cc, f"{name} is missing: apt-get install {name} (bash scripts/setup.sh installs it)"
    return cc


def _build_and_run(tmp_path, em, prog: str, sources: list[str], cc: str) -> list[list[str]]:
    for name, data in em.files.items():
        if name.endswith((".c", ".h")) and "/" not in name:
            (tmp_path / name).write_bytes(data)
    (tmp_path / "t.c").write_text(prog)
    # the test program itself: C99 with the strict warnings (it prints with %a, needs no extension)
    cmd = [cc, *STRICT, *FAST, "-I", str(tmp_path), str(tmp_path / "t.c"),
           *[str(tmp_path / s) for s in sources], "-o", str(tmp_path / "t"), "-lm"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, f"{' '.join(cmd)}\n{p.stderr}"
    out = subprocess.run([str(tmp_path / "t")], capture_output=True, text=True, check=True).stdout
    return [ln.split() for ln in out.splitlines()]


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
@pytest.mark.parametrize("precision", ["float", "double"])
def test_float_controller_nan_under_fast_math(tmp_path, precision, compiler):
    em = emission("S1", precision)
    p = em.prefix
    # the documented behaviour this test holds the build to
    up_h = _doc(em.files[f"{p}_upper.h"])
    cur_h = _doc(em.files[f"{p}_current.h"])
    assert "A NaN or infinite input returns 0 A with status NONFINITE" in up_h
    assert "A NaN or infinite input returns 0 V with status NONFINITE" in cur_h
    assert "the state is then held" in up_h and "the integral is then held" in cur_h
    srcs = [f"{p}_upper.c", f"{p}_current.c", f"{p}_ctrl.c"]
    rows = _build_and_run(tmp_path, em, FLOAT_PROG.format(p=p, P=p.upper()), srcs, _compiler(compiler))
    nonfinite, rng, _sat = (int(x) for x in rows[-1][1:])
    assert nonfinite != rng and nonfinite & rng == 0
    valid = rows[0]
    ref = em.discrete.upper_reference()
    expect = ref.step(np.array([0.01, 0.1]))
    got = float.fromhex(valid[1])
    # the -ffast-math build reassociates the float controller's sums: binary32 rounding (6e-8) over a few
    # dozen terms with cancellation; 1e-5
    assert abs(got - expect) <= 1e-5 * max(abs(expect), 1.0) and got != 0.0 and int(valid[2]) == ref.status
    checked = 0
    for what, out, status, held in rows[1:-2]:
        assert float.fromhex(out) == 0.0, (what, out)      # 0 A / 0 V: the safe output
        assert int(status) == nonfinite, (what, status)    # NONFINITE, nothing else
        assert held == "1", what                           # state / integral held
        checked += 1
    assert checked == 4 * 5
    what, out, status, held = rows[-2]
    assert what == "range" and float.fromhex(out) == 0.0 and int(status) == rng and held == "1"


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
@pytest.mark.parametrize("precision, bits", [("fixed16", 16), ("fixed32", 32)])
def test_fixed_si_wrapper_nan_under_fast_math(tmp_path, precision, bits, compiler):
    em = emission("S1", precision)
    p = em.prefix
    si_h = _doc(em.files[f"{p}_si.h"])
    assert "A NaN measurement gives the most negative integer" in si_h
    assert "a NaN current reference gives 0" in si_h
    rows = _build_and_run(tmp_path, em, FIXED_PROG.format(p=p, P=p.upper()), [f"{p}.c", f"{p}_si.c"],
                          _compiler(compiler))
    rng = int(rows[-1][1])
    assert rows[0][0] == "valid" and int(rows[0][1]) != 0 and int(rows[0][2]) & rng == 0
    most_negative = -(2 ** (bits - 1))
    for row in rows[1:-1]:
        if row[0] == "si":
            assert [int(x) for x in row[1:]] == [most_negative] * 3 + [0], row
        else:
            assert int(row[1]) == 0 and int(row[2]) & rng, row   # safe output, RANGE


def test_fast_math_really_assumes_no_nan(tmp_path):
    """The premise: with -ffast-math gcc folds the usual NaN test (x != x) away, so a guard built
    on it would not fire. (If this ever stops holding, the bit tests are still correct.)"""
    cc = _compiler("gcc")
    (tmp_path / "n.c").write_text(
        "#include <math.h>\n#include <stdio.h>\n"
        "static int isnan_cmp(volatile double *x) { double v = *x; return v != v; }\n"
        "int main(void) { volatile double x = NAN; printf(\"%d\\n\", isnan_cmp(&x)); return 0; }\n")
    subprocess.run([cc, "-std=c99", *FAST, str(tmp_path / "n.c"), "-o", str(tmp_path / "n")], check=True)
    out = subprocess.run([str(tmp_path / "n")], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "0", "gcc -ffast-math kept x != x"
