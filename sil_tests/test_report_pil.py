"""`emit --target cortex-m... --report-pil`: the "PIL on <target>" section of report.html.

The counts in the report are checked against two measurements made here, not by the report code:

- the shipped ``pil/pil_count.elf`` run on QEMU by this test, its execution trace (one line per
  instruction) attributed to the calls by *addresses* read with ``arm-none-eabi-nm`` (the report
  code reads the trace's symbol names): every call's count, hence worst/mean/least, must agree;
- the whole-image instruction count (:func:`codegen.targets.build.count_instructions`, the bench's
  counter) of the count program cut after k and after k + 1 upper samples (``-DPIL_COUNT_N``: a
  datum, the code is the same), for a few k: the
  difference is one upper step, its current-loop steps and the loop's own instructions, so
  ``difference - (report's counts of those calls)`` must be one and the same small constant for
  every k.

The bit-exact claims are checked by running ``make -C pil check`` in the written folder (the
shipped Makefile rebuilds the shipped images byte for byte) and, for fixed point, by comparing
the expected output with the bit-true model computed here. Every link of the report resolves.
Missing tools FAIL with what to install.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

import fixedcommon as fc
from codegen.cli import main as _main
from codegen.targets import build

pytestmark = pytest.mark.qemu


class Page(HTMLParser):
    """ids, hrefs and the data-* attributes of the PIL rows of a report."""

    def __init__(self, text: str):
        super().__init__(convert_charrefs=True)
        self.ids, self.hrefs, self.counts, self.compares, self.text_by_id = set(), [], [], [], {}
        self._open = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            assert a["id"] not in self.ids, a["id"]
            self.ids.add(a["id"])
            self._open.append([a["id"], tag, ""])
        if "href" in a:
            self.hrefs.append(a["href"])
        if tag == "tr" and a.get("class") == "pil-count":
            self.counts.append({k[5:]: v for k, v in a.items() if k.startswith("data-")})
        if tag == "tr" and a.get("class") == "pil-compare":
            self.compares.append(a["data-identical"])

    def handle_endtag(self, tag):
        if self._open and self._open[-1][1] == tag:
            i, _, txt = self._open.pop()
            self.text_by_id[i] = txt.strip()

    def handle_data(self, data):
        for o in self._open:
            o[2] += data


def _symbols(elf: Path) -> dict[str, tuple[int, int]]:
    """name -> (address without the Thumb bit, size) of the defined functions."""
    out = subprocess.run([build.require("arm-none-eabi-nm"), "-S", "--defined-only", str(elf)],
                         capture_output=True, text=True, check=True).stdout
    syms = {}
    for ln in out.splitlines():
        p = ln.split()
        if len(p) == 4 and p[2] in "tT":
            syms[p[3]] = (int(p[0], 16) & ~1, int(p[1], 16))
    return syms


def _calls_by_address(target: str, elf: Path, functions: list[str], log: Path) -> dict[str, list[int]]:
    """Instructions of every call of ``functions``: trace lines from the function's entry address
    until the next address inside main."""
    subprocess.run(["qemu-system-arm", "-icount", "shift=0", "-singlestep", "-d", "exec,nochain", "-D", str(log),
                    "-M", build.spec(target).machine, "-nographic", "-monitor", "none", "-serial", "none",
                    "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)],
                   check=True, capture_output=True, timeout=300)
    syms = _symbols(elf)
    entry = {syms[f][0]: f for f in functions}
    m0, msize = syms["main"]
    pc_re = re.compile(rb"^Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/")
    calls: dict[str, list[int]] = {f: [] for f in functions}
    cur, n = None, 0
    with open(log, "rb") as fh:
        for ln in fh:
            if ln.startswith(b"Stopped execution of TB chain"):
                n -= 1  # logged, then not run: QEMU logs it again when it runs
                continue
            m = pc_re.match(ln)
            if not m:
                continue
            pc = int(m.group(1), 16)
            if cur is None:
                if pc in entry:
                    cur, n = entry[pc], 1
            elif m0 <= pc < m0 + msize:
                calls[cur].append(n)
                cur = None
            else:
                n += 1
    log.unlink()
    return calls


def _emit(tmp_path: Path, precision: str, target: str, capsys) -> tuple[Path, dict]:
    fc.require_tools("arm-none-eabi-gcc", "qemu-system-arm", "arm-none-eabi-nm", "make")
    out = tmp_path / f"{precision}-{target}"
    capsys.readouterr()
    rc = _main(["emit", "--scheme", "S1", "--precision", precision, "--target", target, "--report-pil",
                "--json", "--out", str(out)])
    assert rc == 0
    return out, json.loads(capsys.readouterr().out)


def _check_links(out: Path, page: Page) -> None:
    internal = [h for h in page.hrefs if h.startswith("#")]
    for h in internal:
        assert h[1:] in page.ids, f"broken anchor {h}"
    for h in (h for h in page.hrefs if not h.startswith("#")):
        assert not re.match(r"[a-z]+:", h) and ".." not in h and not h.startswith("/"), h
        assert (out / h).is_file(), f"link to {h}, not in the emission"
    for sec in ("pil", "pil-target", "pil-reproduce"):
        assert f"#{sec}" in internal or sec in page.ids


@pytest.mark.parametrize("precision,target", [pytest.param("fixed16", "cortex-m0", marks=pytest.mark.slow),
                                              ("float", "cortex-m4f")])
def test_pil_section_counts_agree_with_independent_measurements(precision, target, tmp_path, capsys):
    out, result = _emit(tmp_path, precision, target, capsys)
    html = (out / "report.html").read_text()
    page = Page(html)
    _check_links(out, page)
    assert f"PIL on {target}" in page.text_by_id["pil-target"]
    man = json.loads((out / "manifest.json").read_text())
    sec = man["pil"]
    assert result["pil"]["counts"] == sec["counts"] and result["pil"]["bit_exact"] is sec["bit_exact"]
    qemu = subprocess.run(["qemu-system-arm", "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    assert page.text_by_id["pil-qemu"] == sec["qemu"] == qemu
    # every shipped PIL file is linked, and its sha256 is in the manifest
    import hashlib
    for f in sec["files"]:
        assert f'href="{f}"' in html
        assert man["files"][f] == hashlib.sha256((out / f).read_bytes()).hexdigest()

    # 1. the counts from the trace, attributed by address
    prefix = "regen_s1_fx16" if precision == "fixed16" else "regen_s1"
    fns = {"upper": f"{prefix}_upper_step", "current": f"{prefix}_current_step"}
    calls = _calls_by_address(target, out / "pil" / "pil_count.elf", list(fns.values()), tmp_path / "trace.log")
    n_up, n_road, ratio = (sec["sequence"][k] for k in ("upper_samples", "road_upper_samples", "ratio"))
    up, cur = np.array(calls[fns["upper"]]), np.array(calls[fns["current"]])
    assert up.size == n_up and cur.size == n_up * ratio
    parts = {("upper", "road"): up[:n_road], ("upper", "extreme"): up[n_road:],
             ("current", "road"): cur[:n_road * ratio], ("current", "extreme"): cur[n_road * ratio:]}
    rows = {(r["block"], r["part"]): r for r in page.counts}
    assert set(rows) == set(parts)
    for key, v in parts.items():
        r = rows[key]
        assert int(r["calls"]) == v.size
        assert int(r["worst"]) == int(v.max()) and int(r["least"]) == int(v.min())
        # the page prints the mean with two decimals: half a unit of the last digit (0.005) + rounding
        assert float(r["mean"]) == pytest.approx(float(v.mean()), abs=0.006)
        offset = 0 if key[1] == "road" else (n_road if key[0] == "upper" else n_road * ratio)
        assert int(r["worst-call"]) == int(np.argmax(v)) + offset
        assert man["pil"]["counts"][key[0]][key[1]]["worst"] == int(r["worst"])
    assert 20 < up[:n_road].mean() < 2000 and 10 < cur[:n_road * ratio].mean() < 500

    # 2. whole-image counts of the count program cut after k and k + 1 upper samples
    files = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    files.update({p.name: p.read_bytes() for p in (out / "pil").iterdir() if p.suffix in (".c", ".h")})
    srcs = [f"{prefix}.c"] if precision == "fixed16" else [f"{prefix}_upper.c", f"{prefix}_current.c"]
    total = {}
    # k >= 1: cut after 0 samples, the loop is never entered (its set-up is not per sample)
    ks = sorted({3, 1 + int(np.argmax(up[1:n_road])), n_road + int(np.argmax(up[n_road:]))})
    for k in sorted({k for k0 in ks for k in (k0, k0 + 1)}):
        img = build.cross_build(target, files, srcs + ["pil.c"], tmp_path / f"cut-{k}",
                                defines=("PIL_COUNT", f"PIL_COUNT_N={k}u"))
        total[k] = build.count_instructions(target, img.elf, timeout=120)
    loop = {k: total[k + 1] - total[k] - int(up[k]) - int(cur[k * ratio:(k + 1) * ratio].sum()) for k in ks}
    assert len(set(loop.values())) == 1, loop
    # the loop's own instructions per upper sample: argument set-up, calls, volatile stores and
    # indices of 1 + ratio calls, under 20 per call
    assert 0 < next(iter(loop.values())) < 20 * (1 + ratio), loop

    # 3. bit-exact: the shipped Makefile rebuilds the shipped images; the target output checks
    shipped = {n: (out / "pil" / n).read_bytes() for n in ("pil.elf", "pil_count.elf")}
    work = tmp_path / "rebuild"
    shutil.copytree(out, work)
    subprocess.run(["make", "-s", "-C", str(work / "pil"), "clean"], check=True, capture_output=True)
    p = subprocess.run(["make", "-s", "-C", str(work / "pil"), "all", "check"], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    for n, data in shipped.items():
        assert (work / "pil" / n).read_bytes() == data, n
    expected = (out / "pil" / "expected_output.txt").read_text()
    assert expected.count("\n") == n_up == sec["output_lines"]
    assert page.compares and all(c == "yes" for c in page.compares) and sec["bit_exact"] is True
    if precision == "fixed16":
        ins = fc.pil.fixed_inputs(fc.plan("fixed16"), fc.sequence())
        assert expected == fc.pil.model_output(fc.plan("fixed16"), ins)
        assert len(page.compares) == 2


def test_report_pil_refusals(tmp_path, monkeypatch, capsys):
    out = tmp_path / "o"
    cases = [(["--target", "host"], ["--report-pil", "host", "cortex-m"]),
             (["--target", "cortex-m4f", "--precision", "double"], ["--report-pil", "double", "fixed16"])]
    for extra, words in cases:
        rc = _main(["emit", "--scheme", "S1", "--report-pil", "--out", str(out), *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and all(w in err[0] for w in words), err
        assert not out.exists()
    # a PATH with the compilers but without QEMU: one line naming it and what to install
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in ("arm-none-eabi-gcc", "gcc"):
        (bin_dir / tool).symlink_to(shutil.which(tool) or pytest.fail(f"{tool} not found: apt-get install it"))
    monkeypatch.setenv("PATH", str(bin_dir))
    rc = _main(["emit", "--scheme", "S1", "--target", "cortex-m0", "--report-pil", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "--report-pil" in err[0] and "qemu-system-arm not found" in err[0] and "apt-get install" in err[0]
    assert not out.exists()


def test_pil_not_bit_exact_exits_1_and_keeps_the_files(tmp_path, monkeypatch, capsys):
    """A target whose outputs differ (one digit of QEMU's real output changed, as a miscompiled or
    faulty target would give): the emission is written, report.html says NO, the manifest and
    the JSON say bit_exact false, a warning is printed and the exit status is 1."""
    fc.require_tools("arm-none-eabi-gcc", "qemu-system-arm", "arm-none-eabi-nm", "make")
    real = build.run_qemu

    def faulty(target, elf, **kw):
        rc, text = real(target, elf, **kw)
        i = next(k for k, c in enumerate(text) if c.isdigit())
        return rc, text[:i] + ("1" if text[i] != "1" else "2") + text[i + 1:]

    monkeypatch.setattr(build, "run_qemu", faulty)
    out = tmp_path / "o"
    capsys.readouterr()
    rc = _main(["emit", "--scheme", "S1", "--precision", "fixed16", "--target", "cortex-m0", "--report-pil",
                "--json", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 1, cap.err
    obj = json.loads(cap.out)
    assert obj["pil"]["bit_exact"] is False
    assert not obj["pil"]["comparisons"][0]["identical"]
    assert any("not bit-exact" in w or "differ" in w for w in obj["warnings"]), obj["warnings"]
    assert json.loads((out / "manifest.json").read_text())["pil"]["bit_exact"] is False
    html = (out / "report.html").read_text()
    assert 'data-identical="no"' in html and (out / "pil" / "Makefile").exists()
