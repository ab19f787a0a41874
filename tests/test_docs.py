"""The design notes: stable anchors, every citation resolves, no bare note numbers, shipped in the wheel,
and the figures the notes quote agree with the parameters and the code."""

from __future__ import annotations

import math
import re
import zipfile
from pathlib import Path

import pytest

from test_packaging import build_wheel

ROOT = Path(__file__).resolve().parents[1]
NOTES = ROOT / "docs" / "design-notes.md"
# the anchors the code, templates, generated files and report cite (fixed: renaming one breaks links)
REQUIRED = ("lmi-11a-sign", "road-roughness", "recovered-power-sign", "energy-to-peak-guarantee",
            "gamma-placement", "invariant-point", "lmi-scaling", "controller-poles-sampling",
            "supply-saturation", "motor-rating", "hinfsyn-reference")
TREES = ("codegen", "templates", "generated", "tests", "sil_tests", "bench", "examples", "scripts", "docs")
CITATION = re.compile(r"design-notes\.md#([A-Za-z0-9_<>-]*)")
PLACEHOLDER = "<anchor>"          # "docs/design-notes.md#<anchor>" describes the form itself
BARE = re.compile(r"\bNOTES\s+\d")  # the old numbered form


def github_slug(heading: str) -> str:
    """GitHub's heading anchor: lower case, punctuation dropped (not - or _), spaces to hyphens."""
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def anchors() -> dict[str, str]:
    """{anchor: heading} of every ``<a id="..."></a>`` directly followed by a heading line."""
    text = NOTES.read_text(encoding="utf-8")
    found = re.findall(r'^<a id="([^"]+)"></a>\n(#{1,6}) (.+)$', text, re.M)
    ids = re.findall(r'<a id="([^"]+)"></a>', text)
    assert len(found) == len(ids), "every <a id> must be directly followed by its heading"
    assert len(set(ids)) == len(ids), "duplicate anchors"
    return {a: h for a, _, h in found}


def text_files():
    for name in TREES:
        for p in sorted((ROOT / name).rglob("*")):
            if p.is_file() and "__pycache__" not in p.parts:
                try:
                    yield p, p.read_text(encoding="utf-8")
                except UnicodeDecodeError:
                    continue
    for p in sorted(ROOT.glob("*.md")):
        yield p, p.read_text(encoding="utf-8")


def test_every_cited_note_has_a_stable_anchor_and_matching_heading():
    a = anchors()
    for anchor in REQUIRED:
        assert anchor in a, f"docs/design-notes.md has no anchor {anchor!r}"
        # the heading's own GitHub slug is the same, so both link forms work
        assert github_slug(a[anchor]) == anchor, (anchor, a[anchor])


def test_github_slug_matches_known_examples():
    assert github_slug("Energy-to-peak guarantee") == "energy-to-peak-guarantee"
    assert github_slug("Controller poles, sampling") == "controller-poles-sampling"
    assert github_slug("LMI 11a sign") == "lmi-11a-sign"


def test_every_citation_resolves_to_an_anchor():
    a = anchors()
    headings = {github_slug(h) for h in re.findall(r"^#{1,6} (.+)$", NOTES.read_text(encoding="utf-8"), re.M)}
    known = set(a) | headings
    bad, count = [], {}
    for p, text in text_files():
        rel = p.relative_to(ROOT).as_posix()
        for m in CITATION.finditer(text):
            anchor = m.group(1)
            if anchor == PLACEHOLDER:
                continue
            top = rel.split("/")[0]
            count[top] = count.get(top, 0) + 1
            if anchor not in known:
                line = text.count("\n", 0, m.start()) + 1
                bad.append(f"{rel}:{line}: #{anchor}")
    assert not bad, "citations without an anchor in docs/design-notes.md:\n" + "\n".join(bad)
    # the scan found the citations it is meant to check
    for top in ("codegen", "generated", "tests", "README.md"):
        assert count.get(top, 0) > 0, (top, count)


def test_internal_links_of_the_notes_resolve():
    text = NOTES.read_text(encoding="utf-8")
    known = set(anchors()) | {github_slug(h) for h in re.findall(r"^#{1,6} (.+)$", text, re.M)}
    links = re.findall(r"\]\(#([^)]+)\)", text)
    assert links
    assert set(links) <= known, set(links) - known


def test_no_bare_numbered_note_citation_remains():
    left = []
    for p, text in text_files():
        for m in BARE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            left.append(f"{p.relative_to(ROOT).as_posix()}:{line}")
    assert not left, ("numbered note citations left (cite docs/design-notes.md#<anchor>; "
                      "python docs-rewrite.py ROOT, then regenerate generated/): " + ", ".join(left))


def test_generated_files_cite_the_notes_by_repository_path():
    readme = (ROOT / "generated" / "S1" / "README.md").read_text(encoding="utf-8")
    assert "docs/design-notes.md#gamma-placement" in readme
    assert "codegen/docs/design-notes.md" in readme   # where an installed copy is
    header = (ROOT / "generated" / "S1" / "regen_s1_upper.h").read_text(encoding="utf-8")
    assert "docs/design-notes.md#gamma-placement" in header


def test_the_wheel_contains_the_notes(tmp_path):
    whl = build_wheel(tmp_path)
    with zipfile.ZipFile(whl) as z:
        assert z.read("codegen/docs/design-notes.md") == NOTES.read_bytes()


def _section(anchor: str) -> str:
    text = NOTES.read_text(encoding="utf-8")
    start = text.index(f'<a id="{anchor}"></a>')
    nxt = text.find("<a id=", start + 1)
    return text[start:nxt if nxt > 0 else len(text)]


def test_quoted_figures_agree_with_the_parameters(default_params):
    """Figures derived in closed form in the notes, recomputed here from the built-in parameters."""
    p = default_params
    v, m, b = p.vehicle, p.motor, p.bump
    V = b.speed_kmh / 3.6
    rho = b.height**2 * math.pi**2 * V / (2 * b.length)
    assert f"{rho:.4f}" == "0.0822" and "0.0822 m^2/s" in _section("energy-to-peak-guarantee")
    w0 = math.sqrt(v.ku / v.mu)
    assert f"{w0 * v.mu / v.ms:.3f}" in _section("invariant-point")           # 8.839
    assert f"{w0:.2f} rad/s" in _section("invariant-point")                    # 70.71
    gw = (2 * math.pi * 0.1) ** 2 * 256e-6 * 30 / 3.6                          # ISO 8608 class C
    assert f"{gw:.2e}".replace("e-04", "e-4") in _section("road-roughness")    # 8.42e-4
    assert f"{m.supply_voltage / m.phi:.3f} m/s" in _section("supply-saturation")    # 0.533
    assert f"= **{2 * math.pi * 10 * m.inductance * 5:.0f} V**" in _section("supply-saturation")  # 94
    assert f"{p.limits.umax * 1.572:,.0f}".replace(",", " ") + " W" in _section("motor-rating")  # 1 572
    assert f"{p.limits.umax * 1.572 / 3:.0f} W" in _section("motor-rating")    # 524


def test_quoted_envelope_agrees_with_the_synthesis(default_params):
    from codegen.synthesis.design import envelope
    env, _ = envelope(default_params, "S1")
    sec = _section("energy-to-peak-guarantee")
    assert f"t* = {env.t_star:.2f}" in sec
    assert f"**{env.rho_max:.4f} m^2/s**" in sec
    assert f"**{env.best_peak:.2f}**" in sec
    assert f"**{env.bump_height_max_m * 100:.1f} cm**" in sec
    # and the closed forms the notes give for them
    assert env.best_peak == pytest.approx(math.sqrt(default_params.rho_bump * env.t_star), rel=1e-9)
