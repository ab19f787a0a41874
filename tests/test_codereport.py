"""report.html of an emission: self-contained, its links resolve, its traceability table agrees
with the C (parsed here with regexes of its own) and with the discrete design object, its gamma
is the manifest's, and it is byte-deterministic."""

from __future__ import annotations

import json
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from codegen import codereport
from codegen import params as P
from codegen.cli import main as _main
from codegen.emit import build

ROOT = Path(__file__).resolve().parent.parent


class Report(HTMLParser):
    """ids, links, resource attributes, style text, traceability rows and text by id of a report."""

    def __init__(self, text: str):
        super().__init__(convert_charrefs=True)
        self.ids, self.hrefs, self.resources, self.tags = set(), [], [], []
        self.rows, self.style, self.text_by_id, self._open_ids = [], [], {}, []
        self._in_style = False
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        if "id" in a:
            assert a["id"] not in self.ids, f"duplicate id {a['id']}"
            self.ids.add(a["id"])
            self._open_ids.append([a["id"], tag, ""])
        if "href" in a:
            self.hrefs.append(a["href"])
        for k in ("src", "data", "poster", "xlink:href", "srcset", "action", "background"):
            if k in a:
                self.resources.append((tag, k, a[k]))
        if tag == "tr" and a.get("class") == "trace":
            self.rows.append({k[5:]: v for k, v in a.items() if k.startswith("data-")})
        self._in_style = tag == "style"

    def handle_endtag(self, tag):
        self._in_style = False
        if self._open_ids and self._open_ids[-1][1] == tag:
            i, _, txt = self._open_ids.pop()
            self.text_by_id[i] = txt.strip()

    def handle_data(self, data):
        if self._in_style:
            self.style.append(data)
        for o in self._open_ids:
            o[2] += data


@pytest.fixture(scope="module")
def prm():
    return P.load(None)


@pytest.fixture(scope="module")
def s1(prm):
    return build(prm, "S1")


@pytest.fixture(scope="module")
def s1_fixed16(prm):
    return build(prm, "S1", precision="fixed16")


@pytest.fixture(scope="module")
def s2_m4f(prm):
    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.fail("arm-none-eabi-gcc not found: install gcc-arm-none-eabi (scripts/setup.sh does)")
    return build(prm, "S2", precision="fixed32", target="cortex-m4f")


def _report(em) -> Report:
    return Report(em.files["report.html"].decode())


def _check_self_contained_and_links(text: str, shipped: set[str]) -> Report:
    r = Report(text)
    assert "script" not in r.tags and "link" not in r.tags and "iframe" not in r.tags
    # no attribute loads anything (the SVG namespace declaration xmlns is a name, not a resource)
    assert not r.resources, r.resources
    style = "".join(r.style)
    assert "url(" not in style and "@import" not in style
    assert not re.search(r"\b(?:src|href)\s*=\s*[\"']?\s*(?:https?:)?//", text, re.I)
    internal = [h for h in r.hrefs if h.startswith("#")]
    files = [h for h in r.hrefs if not h.startswith("#")]
    assert internal and files
    for h in internal:
        assert h[1:] in r.ids, f"broken anchor {h}"
    for h in files:
        assert not re.match(r"[a-z]+:", h) and "/" not in h and ".." not in h, h
        assert h in shipped, f"link to {h}, not in the emission"
    # every section of the table of contents exists, and every section is listed
    for sec in ("design", "discretization", "realization", "traceability", "qformat", "misra", "target",
                "pil", "sil", "files"):
        assert f"#{sec}" in internal and sec in r.ids
    return r


@pytest.mark.parametrize("which", ["s1", "s1_fixed16", "s2_m4f"])
def test_self_contained_and_every_link_resolves(which, request, tmp_path):
    em = request.getfixturevalue(which)
    _check_self_contained_and_links(em.files["report.html"].decode(), set(em.files))
    # and on disk: the relative links name files written next to the report
    out = em.write(tmp_path / "e")
    r = Report((out / "report.html").read_text())
    for h in (h for h in r.hrefs if not h.startswith("#")):
        assert (out / h).is_file(), h


def test_generated_reports_resolve_on_disk():
    for s in ("S1", "S2", "S3"):
        d = ROOT / "generated" / s
        shipped = {p.name for p in d.iterdir() if p.is_file()}
        r = _check_self_contained_and_links((d / "report.html").read_text(), shipped)
        man = json.loads((d / "manifest.json").read_text())
        assert float(r.text_by_id["gamma"]) == man["gamma"]
        assert "report.html" in man["files"]


def test_gamma_and_guarantee_are_the_manifests(s1, s1_fixed16):
    for em in (s1, s1_fixed16):
        r, man = _report(em), em.manifest
        assert float(r.text_by_id["gamma"]) == man["gamma"]
        assert f"{em.discrete.design.gamma:.6g}" == r.text_by_id["gamma"]
        assert r.text_by_id["not-guaranteed-text"] == man["not_guaranteed"]
        assert r.text_by_id["guarantee-text"] == man["guarantee"]


def test_manifest_records_the_report(s1):
    import hashlib
    man = s1.manifest
    assert man["files"]["report.html"] == hashlib.sha256(s1.files["report.html"]).hexdigest()


# ---- traceability against the C, parsed independently --------------------------------------------

def _dd_value(dd, expr: str) -> float:
    """The entry expression evaluated on the DiscreteDesign: a leading '-', operands (paths or
    numbers) and ' * ', ' / ', ' + ', ' - ' from left to right."""
    neg = expr.startswith("-")
    parts = (expr[1:] if neg else expr).split(" ")
    val, op = None, "+"
    for p in parts:
        if p in ("*", "/", "+", "-"):
            op = p
            continue
        if re.fullmatch(r"[0-9.]+", p):
            v = float(p)
        else:
            obj = dd
            for name, idx in re.findall(r"(\w+)|\[(\d+)\]", p):
                obj = getattr(obj, name) if name else np.asarray(obj)[int(idx)]
            v = float(obj)
        if val is None:
            val = -v if neg else v
        else:
            val = {"*": val * v, "/": val / v, "+": val + v, "-": val - v}[op]
    return val


def _c_float_arrays(text: str) -> dict[str, float]:
    """{'AD[i][j]': value, 'CD[j]': value, ...} from the initializers of the upper C."""
    out = {}
    for name in ("AD", "BD", "CD", "DD"):
        m = re.search(name + r"\[[^=]*=\s*\{(.*?)\};", text, re.S)
        assert m, name
        body = m.group(1)
        if name in ("AD", "BD"):
            for i, row in enumerate(re.findall(r"\{([^}]*)\}", body)):
                for j, lit in enumerate(x.strip() for x in row.split(",")):
                    out[f"{name}[{i}][{j}]"] = float(lit.rstrip("f"))
        else:
            for j, lit in enumerate(x.strip() for x in body.split(",")):
                out[f"{name}[{j}]"] = float(lit.rstrip("f"))
    return out


def _c_float_defines(text: str) -> dict[str, str]:
    return dict(re.findall(r"^#define (\w+) +(\S+)", text, re.M))


def test_traceability_float_matches_the_c_and_the_design(s1):
    dd, files = s1.discrete, s1.files
    rows = {(r["file"], r["symbol"]): r for r in _report(s1).rows}
    upper, current = files["regen_s1_upper.c"].decode(), files["regen_s1_current.c"].decode()
    f32 = lambda x: float(np.float32(x))  # noqa: E731
    phi = float(prm_phi := dd.design.params.motor.phi)
    assert prm_phi == 90.0
    expected = {}
    for sym, val in _c_float_arrays(upper).items():
        name, idx = sym[:2], [int(k) for k in re.findall(r"\d+", sym)]
        if name in ("AD", "BD"):
            entry, ref = f"{name[0]}d[{idx[0]}][{idx[1]}]", getattr(dd, name[0] + "d")[idx[0], idx[1]]
        else:  # the output row is divided by phi at generation
            entry, ref = f"{name[0]}d[0][{idx[0]}] / phi", getattr(dd, name[0] + "d")[0, idx[0]] / phi
        expected[("regen_s1_upper.c", sym)] = (entry, val, ref)
    cl, rg = dd.current_loop, dd.ranges
    defs_current = {"K1": ("current_loop.Kd[0]", cl.Kd[0]), "K2": ("current_loop.Kd[1]", cl.Kd[1]),
                    "KAW": ("current_loop.kaw_d", cl.kaw_d), "TS": ("current_loop.ts", cl.ts),
                    "U_MAX": ("current_loop.u_max", cl.u_max), "I_MAX": ("i_max", cl.i_max),
                    "I_RANGE_BITS": ("ranges.current", rg.current)}
    defs_upper = {"I_MAX": ("i_max", cl.i_max), "STROKE_RANGE_BITS": ("ranges.stroke", rg.stroke),
                  "VEL_RANGE_BITS": ("ranges.body_velocity", rg.body_velocity)}
    for fname, text, table in (("regen_s1_current.c", current, defs_current), ("regen_s1_upper.c", upper, defs_upper)):
        defs = _c_float_defines(text)
        assert set(defs) - {"EXPONENT_ONES"} == set(table), (fname, sorted(defs))
        for sym, (entry, ref) in table.items():
            lit = defs[sym]
            val = (float(np.frombuffer(int(lit.rstrip("u"), 16).to_bytes(4, "little"), "<f4")[0])
                   if lit.startswith("0x") else float(lit.rstrip("f")))
            expected[(fname, sym)] = (entry, val, ref)
    # every coefficient of the C has its row, and nothing else has one
    assert set(rows) == set(expected)
    for key, (entry, val, ref) in expected.items():
        r = rows[key]
        assert r["entry"] == entry, (key, r["entry"])
        # the entry expression evaluates the same double products as the reference: equal to 1 ulp (1.1e-16)
        assert _dd_value(dd, r["entry"]) == pytest.approx(float(ref), rel=1e-15)
        # what the compiler makes of the literal is the float32 nearest to the entry
        assert f32(val) == f32(ref), (key, val, ref)
        assert r["literal"] in (upper if key[0] == "regen_s1_upper.c" else current)


def _c_fixed_terms(text: str) -> dict[tuple[str, str], tuple[int, bool]]:
    """{(dst, src): (integer coefficient, in the finer group)} of the fixed-point step functions;
    the row is named by the comment that opens it (``/* x0 (Q6.9): ...``)."""
    out, dst = {}, None
    for line in text.splitlines():
        h = re.match(r"\s*/\* (i_ref|x\d+) \(|\s*/\* U_unsat = |\s*/\* sigma \+= ", line)
        if h:
            dst = h.group(1) or ("u_unsat" if "U_unsat" in line else "sigma_inc")
            continue
        m = re.search(r"(acc\w*) \+?= (?:FX_MUL\()?INT32_C\((-?\d+)\)[ ,*]+(?:\(int\d+_t\))?(\w+)", line)
        if m:
            assert dst is not None, line
            assert (dst, m.group(3)) not in out, line
            out[(dst, m.group(3))] = (int(m.group(2)), m.group(1).endswith("f"))
    return out


@pytest.mark.parametrize("which", ["s1_fixed16", "s2_m4f"])
def test_traceability_fixed_matches_the_c_and_the_design(which, request):
    em = request.getfixturevalue(which)
    dd, files = em.discrete, em.files
    plan = json.loads(files[f"{em.prefix}_plan.json"])
    frac_of = {s["name"]: s["frac_bits"] for s in plan["signals"]}
    plan_rows = {r["dst"]: r for r in plan["upper_rows"] + plan["current_loop_rows"]}
    terms = _c_fixed_terms(files[f"{em.prefix}.c"].decode())
    # one term per non-zero coefficient of the upper controller (structural zeros are not
    # computed) and four of the current loop
    assert len(terms) == sum(int(np.count_nonzero(m)) for m in (dd.Ad, dd.Bd, dd.Cd, dd.Dd)) + 4
    rows = {r["symbol"]: r for r in _report(em).rows if r["file"] == f"{em.prefix}.c"}
    assert set(rows) == {f"{d} <- {s}" for d, s in terms}
    phi = dd.phi
    for (dst, src), (coef_int, fine) in terms.items():
        if dst == "i_ref":
            ref = (dd.Cd[0, int(src[1:])] if src.startswith("x") else
                   dd.Dd[0, ("stroke", "body_velocity").index(src)]) / phi
        elif dst.startswith("x"):
            i = int(dst[1:])
            ref = dd.Ad[i, int(src[1:])] if src.startswith("x") else dd.Bd[i, ("stroke", "body_velocity").index(src)]
            if plan_rows[dst].get("delta") and src == dst:  # delta form: x + (Ad - I) x + Bd y
                ref -= 1.0
        elif dst == "u_unsat":
            ref = -dd.current_loop.Kd[{"i_meas": 0, "sigma_n": 1}[src]]
        else:
            ref = dd.current_loop.ts * (1.0 if src == "e" else dd.current_loop.kaw_d)
        r = rows[f"{dst} <- {src}"]
        assert r["literal"] == f"INT32_C({coef_int})"
        # entry = products of ts and kaw_d (a few roundings, ~1e-15); 1e-12 leaves 1000 x
        assert _dd_value(dd, r["entry"]) == pytest.approx(float(ref), rel=1e-12), (dst, src, r["entry"])
        frac = plan_rows[dst]["acc_frac_bits"] + (plan_rows[dst]["fine_shift"] if fine else 0) - frac_of[src]
        assert int(r["frac"]) == frac
        # round to nearest: <= 0.5 LSB, plus the double product's rounding (<= 2^31 x 2^-53 ~ 2.4e-7); 1e-6
        assert abs(coef_int - ref * 2.0 ** frac) <= 0.5 + 1e-6, (dst, src, coef_int, ref, frac)
    # the header limits, in the Q format of their signal
    hdr = files[f"{em.prefix}.h"].decode()
    lim = {m[0]: int(m[1]) for m in re.findall(r"#define \w+?_(STROKE_LIMIT|BODY_VELOCITY_LIMIT|I_MEAS_LIMIT|"
                                               r"I_MAX|U_MAX) \((-?\d+)\)", hdr)}
    assert len(lim) == 5
    hrows = {r["symbol"].split("_", 2)[-1]: r for r in _report(em).rows if r["file"] == f"{em.prefix}.h"}
    for name, (ref, sig) in {"STROKE_LIMIT": (dd.ranges.stroke, "stroke"),
                             "BODY_VELOCITY_LIMIT": (dd.ranges.body_velocity, "body_velocity"),
                             "I_MEAS_LIMIT": (dd.ranges.current, "i_meas"), "I_MAX": (dd.i_max, "i_ref"),
                             "U_MAX": (dd.current_loop.u_max, "u")}.items():
        key = next(k for k in hrows if k.endswith(name) and not (name == "I_MAX" and "MEAS" in k))
        # the entry is the same double as the reference: equal to 1 ulp (1.1e-16)
        assert _dd_value(dd, hrows[key]["entry"]) == pytest.approx(ref, rel=1e-15)
        assert abs(lim[name] - ref * 2.0 ** frac_of[sig]) <= 1.0, name


# ---- sections -----------------------------------------------------------------------------------

def test_q_format_table_and_target_sizes(s2_m4f, s1):
    txt = s2_m4f.files["report.html"].decode()
    sec = txt[txt.index('id="qformat"'):txt.index('id="misra"')]
    for s in s2_m4f.manifest["fixedpoint"]["signals"]:
        assert f"<td>{s['name']}</td>" in sec and f">{s['q_format']}<" in sec
    sec = txt[txt.index('id="target"'):txt.index('id="pil"')]
    tb = json.loads(s2_m4f.files["cortex-m4f_build.json"])
    for name, sz in tb["sizes"].items():
        assert re.search(rf">{re.escape(name)}</a></td><td class=\"num\">{sz['text']}</td>", sec)
    for fn, b in tb["stack_bytes"].items():
        assert re.search(rf">{fn}</td><td class=\"num\">{b}</td>", sec)
    assert "bench/codegen_targets.py" in txt[txt.index('id="pil"'):]
    host = s1.files["report.html"].decode()
    assert "Not applicable: float" in host and "no cross-compiled size" in host


def test_misra_section_from_the_manifest(s1):
    r = s1.files["report.html"].decode()
    sec = r[r.index('id="misra"'):r.index('id="target"')]
    man = s1.manifest
    others = {k: v for k, v in s1.files.items() if k not in ("report.html", "manifest.json")}
    if "misra" in man:  # the section codegen/misra.py adds (issue 13 item 1)
        assert "Not checked" not in sec
        for d in man["misra"].get("deviations", []):
            assert f"<td>{d['rule']}</td>" in sec
    else:
        assert "Not checked" in sec
    bare = {k: v for k, v in man.items() if k != "misra"}
    txt = codereport.report_html(s1.discrete, "float", "host", others, bare).decode()
    assert "Not checked" in txt[txt.index('id="misra"'):txt.index('id="target"')]
    # the shape of the manifest section codegen/misra.py writes
    man["misra"] = {"standard": "MISRA C:2012", "checked_with": "cppcheck 2.x misra addon",
                    "checked_files": ["regen_s1_upper.c"], "record": "MISRA_DEVIATIONS.md",
                    "findings": {"mandatory": 0, "required": 0, "advisory": 2},
                    "deviations": [{"rule": "19.2", "category": "advisory", "id": "ieee-bits-union",
                                    "files": {"regen_s1_upper.c": 2}, "rationale": "bits <of a float>"}]}
    others["MISRA_DEVIATIONS.md"] = b"# record\n"
    txt = codereport.report_html(s1.discrete, "float", "host", others, man).decode()
    sec = txt[txt.index('id="misra"'):txt.index('id="target"')]
    assert "Not checked" not in sec and "19.2" in sec and "bits &lt;of a float&gt;" in sec
    assert "findings.advisory" in sec and "cppcheck 2.x misra addon" in sec and "regen_s1_upper.c (2x)" in sec
    _check_self_contained_and_links(txt, set(others) | {"manifest.json"})
    assert 'href="MISRA_DEVIATIONS.md"' in sec


def test_report_is_deterministic(s1):
    man = json.loads(s1.files["manifest.json"])
    others = {k: v for k, v in s1.files.items() if k not in ("report.html", "manifest.json")}
    a = codereport.report_html(s1.discrete, "float", "host", others, man)
    assert a == codereport.report_html(s1.discrete, "float", "host", others, man) == s1.files["report.html"]
    assert not re.search(rb"20\d\d-\d\d-\d\d", a)  # no dates


def test_sil_section(s1):
    from codegen import sil
    em = codereport.with_sil(s1)
    txt = em.files["report.html"].decode()
    assert em.files != s1.files and json.loads(em.files["manifest.json"])["files"]["report.html"]
    sec = txt[txt.index('id="sil"'):txt.index('id="files"')]
    assert "gcc" in sec and sec.count("<svg") == 2
    _check_self_contained_and_links(txt, set(em.files))
    # the reported error: the C run here on the same inputs against the Python reference
    t, y, ref = codereport.bump_inputs(s1.discrete)
    up = s1.discrete.upper_reference()
    ref2 = np.array([up.step(v) for v in y])
    np.testing.assert_array_equal(ref, ref2)
    c, _ = sil.load(s1).upper().run(y)
    err = float(np.max(np.abs(c - ref)))
    # non-vacuous and small: the double C and the Python reference differ in summation order only, far below
    # 1e-4 of the peak
    assert 0 < err < 1e-4 * float(np.max(np.abs(ref)))
    got = float(re.search(r"max \|i_ref\(C\) - i_ref\(Python\)\| \(A\)</th><td class=\"num\">([^<]+)<", sec).group(1))
    # the report prints the error with 4 significant digits (<= 5e-4 relative); 1e-3 = 2 x that
    assert got == pytest.approx(err, rel=1e-3)
    assert "Not run in this emission" in s1.files["report.html"].decode()


def test_report_sil_refuses_fixed_point(tmp_path, capsys):
    rc = _main(["emit", "--scheme", "S1", "--precision", "fixed16", "--report-sil", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--report-sil" in err[0] and "fixed16" in err[0]
    assert not (tmp_path / "o").exists()


def test_traceability_double_and_cortex_m0_float(prm):
    """double: literals round-trip to the entries (17 digits); a Cortex-M emission's startup and
    semihosting files are not controller coefficients."""
    for kw in ({"precision": "double"}, {"precision": "float", "target": "cortex-m0"}):
        em = build(prm, "S3", **kw)
        rows = _report(em).rows
        assert rows and all(r["entry"] for r in rows)
        assert {r["file"] for r in rows} == {"regen_s3_upper.c", "regen_s3_current.c"}
        if kw["precision"] == "double":
            arrays = _c_float_arrays(em.files["regen_s3_upper.c"].decode())
            for r in rows:
                if r["symbol"] in arrays:
                    assert arrays[r["symbol"]] == _dd_value(em.discrete, r["entry"]), r
