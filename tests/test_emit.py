"""Emission (codegen.emit): determinism, manifest, delegation, packaging of the templates."""

from __future__ import annotations

import functools
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from codegen import params as P
from codegen.emit import PRECISIONS, build, c_literal, function_signatures
from codegen.errors import ConfigError, UserError
from codegen.templating import template_dir

ROOT = Path(__file__).resolve().parent.parent


@functools.lru_cache(maxsize=None)
def _em(scheme="S1", precision="float"):
    return build(P.load(None), scheme, precision=precision)


def test_same_inputs_give_identical_bytes(tmp_path):
    """Byte-identical output from two fresh interpreters with different hash seeds (set/dict order
    of anything that reaches the output would show), and equal to this process's emission."""
    import os
    import subprocess
    import sys
    a = _em("S2")
    trees = []
    for seed in ("1", "31337"):
        out = tmp_path / f"o{seed}"
        env = dict(os.environ, PYTHONHASHSEED=seed)
        env.setdefault("PYTHONPATH", os.getcwd())
        r = subprocess.run([sys.executable, "-m", "codegen", "emit", "--scheme", "S2", "--out", str(out)],
                           capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr[-2000:]
        trees.append({p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()})
    from codegen.fsutil import STAMP, stamp_bytes
    assert trees[0] == trees[1] == {**a.files, STAMP: stamp_bytes("emit")}  # + the ownership stamp
    assert not any(b"2026" in v or b"time" in v.lower() for k, v in a.files.items() if k.endswith((".c", ".h")))


def test_manifest_content():
    em = _em("S1")
    m = json.loads(em.files["manifest.json"])
    for key in ("scheme", "mode", "method", "ts_upper", "ts_lower", "precision", "controller", "discrete",
                "current_loop", "limits", "functions", "files", "guarantee", "not_guaranteed",
                "inputs_sha256", "realization", "conditioning", "discrete_verification"):
        assert key in m, key
    assert (m["scheme"], m["mode"], m["method"], m["precision"]) == ("S1", "paper", "tustin", "float")
    assert m["ts_upper"] == 1e-3 and m["ts_lower"] == 1e-4
    assert m["inputs_sha256"] == P.load(None).digest()
    dd = em.discrete
    np.testing.assert_array_equal(np.array(m["discrete"]["Ad"]), dd.Ad)
    np.testing.assert_array_equal(np.array(m["discrete"]["Dd"]), dd.Dd)
    assert set(m["controller"]) == {"A", "B", "C", "D"}
    # manifest floats are repr (round-trip exact) of the same synthesis: identical up to BLAS order, 1e-9 is
    # slack
    np.testing.assert_allclose(np.array(m["controller"]["A"]), dd.design.controller.A, rtol=1e-9)
    # the manifest's discrete matrices realize the same controller as the continuous one sampled
    from scipy.signal import cont2discrete
    c = m["controller"]
    A, B, C, D, _ = cont2discrete(tuple(np.array(c[k]) for k in "ABCD"), m["ts_upper"], method="bilinear")
    Ad, Bd, Cd, Dd = (np.array(m["discrete"][k]) for k in ("Ad", "Bd", "Cd", "Dd"))
    for th in (0.01, 0.1, 1.0, 2.5):
        z = np.exp(1j * th)
        g0 = C @ np.linalg.solve(z * np.eye(4) - A, B) + D
        g1 = Cd @ np.linalg.solve(z * np.eye(4) - Ad, Bd) + Dd
        # Tustin maps z = e^{j th} to the continuous s = (2/ts) tan(th/2) j only through the prewarp; 1e-6:
        # the 4x4 solves, cond ~1e4
        np.testing.assert_allclose(g1, g0, rtol=1e-6)
    # the manifest stores repr floats of the same values: equal; approx's default rel 1e-6 is slack only
    assert m["current_loop"]["Kd"] == pytest.approx(list(dd.current_loop.Kd))
    assert m["limits"]["i_max_A"] == pytest.approx(1000 / 90) and m["limits"]["u_max_V"] == 48.0
    names = {f["name"] for f in m["functions"]}
    for blk in ("upper", "current", "ctrl"):
        for fn in ("init", "reset", "step"):
            assert f"regen_s1_{blk}_{fn}" in names
    step = next(f for f in m["functions"] if f["name"] == "regen_s1_upper_step")
    assert step["signature"] == ("regen_s1_real regen_s1_upper_step(regen_s1_upper_instance *s, "
                                 "regen_s1_real stroke, regen_s1_real body_velocity);")
    for name, digest in m["files"].items():
        assert hashlib.sha256(em.files[name]).hexdigest() == digest
    assert set(m["files"]) == set(em.files) - {"manifest.json"}


def test_header_states_design_and_guarantee():
    txt = _em("S3").files["regen_s3_upper.c"].decode()
    for s in ("scheme S3", "mode paper", "gamma", "1000 Hz", "tustin", P.load(None).digest(),
              "Guarantee (paper mode)", "NOT guaranteed"):
        assert s in txt, s


def test_double_precision_and_literals():
    d = _em("S1", "double").files["regen_s1_types.h"].decode()
    assert "typedef double regen_s1_real;" in d
    assert "typedef float regen_s1_real;" in _em("S1").files["regen_s1_types.h"].decode()
    assert c_literal(0.1, "float") == "0.100000001f" and float(c_literal(0.1, "double")) == 0.1
    assert c_literal(1.0, "float") == "1.0f" and c_literal(-0.0, "double") == "0.0"
    for x in (1e-300, 123456.789, -3.3e-5):
        assert float(c_literal(x, "double")) == x
        assert np.float32(float(c_literal(x, "float")[:-1])) == np.float32(x)


def test_function_signatures_parser():
    sig = function_signatures({"a.h": b"void a_init(a_t *s);\nfloat a_step(a_t *s, float x);\n"})
    assert [f["name"] for f in sig] == ["a_init", "a_step"]


def test_bad_options_are_one_line_config_errors():
    prm = P.load(None)
    for kw, field in [({"precision": "quad"}, "--precision"), ({"target": "avr"}, "--target"),
                      ({"method": "euler"}, "--method"), ({"rate_upper": -5.0}, "--rate-upper"),
                      ({"rate_upper": float("nan")}, "--rate-upper"), ({"rate_lower": 0.0}, "--rate-lower"),
                      ({"rate_upper": 300.0, "rate_lower": 3000.0}, "--rate-upper")]:
        with pytest.raises(ConfigError) as e:
            build(prm, "S1", **kw)
        assert e.value.field == field and "\n" not in str(e.value), kw
    with pytest.raises(UserError):
        build(prm, "S4")


def test_fixed_point_delegation_and_missing_module(monkeypatch):
    import codegen.fixedpoint as fx  # written by another issue; must exist in this build
    em = build(P.load(None), "S1", precision="fixed16")
    m = em.manifest
    assert m["precision"] == "fixed16" and "fixedpoint" in m
    rendered = fx.render_fixed(em.discrete, "fixed16", "host")
    for name, data in rendered.items():
        assert em.files[name] == data
    assert "Makefile" in em.files and any(f["name"].endswith("_step") for f in m["functions"])
    monkeypatch.setitem(sys.modules, "codegen.fixedpoint", None)
    with pytest.raises(ConfigError, match="fixed-point support not installed"):
        build(P.load(None), "S1", precision="fixed32")
    assert set(PRECISIONS) == {"float", "double", "fixed16", "fixed32"}


def test_cortex_m_target_delegation():
    import codegen.targets as tg  # written by another issue
    em = build(P.load(None), "S1", target="cortex-m4f")
    extra = tg.build_files("cortex-m4f", {k: v for k, v in em.files.items() if k != "manifest.json"})
    for name in extra:
        assert name in em.files
    assert em.manifest["target"] == "cortex-m4f"


def test_templates_found():
    """The one template folder (codegen.templating) holds every family: float C, fixed, CAN.
    (The wheel's content and an installed wheel's output: tests/test_wheel.py.)"""
    assert (template_dir() / "upper.c.j2").is_file()
    assert (template_dir() / "fixed" / "fixed.c.j2").is_file()
    assert (template_dir() / "can" / "suspension.dbc.j2").is_file()


def test_real_pole_pair_rows_have_the_2x2_shape_in_float_on_the_host():
    """S3 designed with the disk alone (no minimum damping) has two real poles (x0, x1) next to each
    other and one complex pair: in float on the host their rows also multiply the zero coupling (so
    every row has the same shape and vectorizes, bench/codegen.py); double and S1's two complex pairs
    keep the structural zeros out. (The packaged S3 orders real, pair, real by |z|: nothing to pair.)"""
    prm = P.override(P.load(None), "design.pole_region", min_damping_ratio=0.0)
    em3, ed3 = build(prm, "S3"), build(prm, "S3", precision="double")
    dd = em3.discrete
    assert dd.Ad[0, 1] == 0.0 and dd.Ad[1, 0] == 0.0 and dd.Ad[2, 3] != 0.0
    f3 = em3.files["regen_s3_upper.c"].decode()
    assert "(AD[0][0] * x0) + (AD[0][1] * x1);" in f3 and "(AD[1][0] * x0) + (AD[1][1] * x1);" in f3
    assert "AD[0][2]" not in f3 and "AD[2][0]" not in f3
    p3 = _em("S3").files["regen_s3_upper.c"].decode()   # packaged: no adjacent real poles, no pairing
    assert "AD[0][1]" not in p3 and "AD[1][0]" not in p3
    d3 = ed3.files["regen_s3_upper.c"].decode()
    assert "AD[0][1]" not in d3 and "AD[1][0]" not in d3 and "(AD[0][0] * x0);" in d3
    assert "AD[0][2]" not in _em("S1").files["regen_s1_upper.c"].decode()


def test_cortex_m_manifest_records_measured_sizes_and_fixed_prefix_names_the_scheme():
    """The manifest carries the cross compiler's text/data/bss and stack (read from its own report
    file) and fixed-point symbols carry the scheme, so S1 and S2 link side by side."""
    import json

    from codegen import params as P
    from codegen.emit import build
    prm = P.load(None)
    em1 = build(prm, "S1", precision="fixed16", target="cortex-m0")
    em2 = build(prm, "S2", precision="fixed16", target="cortex-m0")
    man = json.loads(em1.files["manifest.json"])
    assert man["target_build"] == json.loads(em1.files["cortex-m0_build.json"])
    assert man["target_build"]["measured"] is True
    assert 0 < man["target_build"]["sizes_total"]["text"] <= 2048
    assert em1.prefix == "regen_s1_fx16" and em2.prefix == "regen_s2_fx16"
    assert "regen_s1_fx16.c" in em1.files and "regen_s2_fx16.c" in em2.files
    assert not set(n for n in em1.files if n.endswith(".c") and "fx16" in n) & set(em2.files)


def test_m4f_float_fuses_multiply_adds_and_host_does_not():
    """Cortex-M4F single precision uses fmaf (one vfma.f32 per MAC; bit-identical on the host because
    C99 fmaf is correctly rounded), the host and double emissions keep plain products."""
    from codegen import params as P
    from codegen.emit import build
    prm = P.load(None)
    m4 = build(prm, "S1", precision="float", target="cortex-m4f").files["regen_s1_upper.c"].decode()
    host = build(prm, "S1", precision="float").files["regen_s1_upper.c"].decode()
    dbl = build(prm, "S1", precision="double", target="cortex-m4f").files["regen_s1_upper.c"].decode()
    assert m4.count("fmaf(") >= 10
    assert "fmaf(" not in host and "fma(" not in dbl
