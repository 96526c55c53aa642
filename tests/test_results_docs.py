"""Every number docs/results.md and calibration/README.md quote matches its stored result.

A quoted number is followed by a source marker, an HTML comment that the rendered page hides:

    H 6.31 mm <!-- results/slump/full_lever0.1mm/summary.json:pile_height_mm:.2f -->

    PATH:KEY:FORMAT[:*FACTOR]
      PATH    a JSON file, relative to the repository root
      KEY     its entry, nested keys and list indices joined by '/' (e.g. iterations/-1/loss,
              rows/0/pile_height_mm); a space in a key is written %20
      FORMAT  a Python format spec applied to value x FACTOR (.2f, .0f, ",.0f", .1e), or yesno for a
              boolean (written as yes / no)
      FACTOR  optional scale, e.g. *1e3 for s -> ms

The number is the last whitespace-separated token before the marker (markdown emphasis and
brackets stripped). The check also fails on a marker whose file or key is missing, on a curated file
that neither page cites, and on text that reads as a lab notebook.

    python tests/test_results_docs.py     # lists every quoted number with its source (a failure exits 1)
"""

import collections
import json
import math
import os
import re
import subprocess
import sys
from urllib.parse import unquote

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DOCS = ("docs/results.md", "calibration/README.md")
#: Curated folders: every JSON and PNG in them must be cited by one of DOCS.
CURATED = ("results/slump", "results/drop", "results/shpb", "calibration/results")
MARKER = re.compile(r"(\S+)[ \t]*<!--\s*([^\s:]+):([^\s:]+):([^\s:]+)(?::\*([0-9.eE+-]+))?\s*-->")
MIN_MARKERS = {"docs/results.md": 40, "calibration/README.md": 20}


def _lookup(obj, key):
    for part in (unquote(p) for p in key.split("/")):
        if isinstance(obj, list):
            obj = obj[int(part)]
        else:
            obj = obj[part]
    return obj


def render(value, fmt, factor=None):
    """The text a value is quoted as."""
    if fmt == "yesno":
        if not isinstance(value, bool):
            raise TypeError(f"yesno needs a boolean, got {value!r}")
        return "yes" if value else "no"
    x = float(value) * (float(factor) if factor else 1.0)
    if not math.isfinite(x):
        raise ValueError(f"non-finite value {value!r}")
    out = format(x, fmt)
    return "0" + out[2:] if out.startswith("-0") and float(out.replace(",", "")) == 0 else out


def quoted(token):
    return token.strip("*_()[],;:").rstrip(".")


def markers(path):
    """[(line number, quoted text, source path, key, format, factor)] of one page."""
    with open(os.path.join(ROOT, path)) as f:
        text = f.read()
    out = []
    for m in MARKER.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        out.append((line, quoted(m.group(1)), m.group(2), m.group(3), m.group(4), m.group(5)))
    return out


_cache = {}


def source_value(src, key):
    if src not in _cache:
        with open(os.path.join(ROOT, src)) as f:
            _cache[src] = json.load(f)
    return _lookup(_cache[src], key)


def mismatches(path):
    bad = []
    for line, text, src, key, fmt, factor in markers(path):
        try:
            want = render(source_value(src, key), fmt, factor)
        except (OSError, KeyError, IndexError, ValueError, TypeError) as e:
            bad.append(f"{path}:{line}: {src}:{key}: {type(e).__name__} {e}")
            continue
        if text != want:
            bad.append(f"{path}:{line}: quotes {text!r}, {src}:{key} gives {want!r} ({fmt})")
    return bad


@pytest.mark.parametrize("path", DOCS)
def test_quoted_numbers_match_their_json(path):
    assert len(markers(path)) >= MIN_MARKERS[path], f"{path}: too few source markers"
    bad = mismatches(path)
    assert not bad, "\n".join(bad)


def test_marker_check_can_fail():
    # A changed number, a wrong rounding and a missing key are each reported.
    src = "results/slump/full_lever0.1mm/summary.json"
    good = render(source_value(src, "pile_height_mm"), ".2f")
    assert quoted("**" + good + "**") == good
    assert render(source_value(src, "pile_height_mm"), ".2f") != render(source_value(src, "pile_height_mm"), ".1f")
    with pytest.raises(KeyError):
        source_value(src, "no_such_key")
    assert render(True, "yesno") == "yes" and render(0.0123, ".1f", "1e3") == "12.3"


def test_every_curated_file_is_cited():
    """Each curated file is named by a page: by its bare name where no other curated file has it,
    else by at least its folder and name (`full_dry_fricr0.1/stress_strain.png`), so that a
    citation of one case's figure does not count for another's."""
    text = "".join(open(os.path.join(ROOT, p)).read() for p in DOCS)
    files = [os.path.relpath(os.path.join(base, f), ROOT) for d in CURATED
             for base, _, names in os.walk(os.path.join(ROOT, d)) for f in names if f.endswith((".json", ".png"))]
    count = collections.Counter(os.path.basename(f) for f in files)
    missing = []
    for rel in files:
        name = os.path.basename(rel)
        cited = os.path.join(os.path.basename(os.path.dirname(rel)), name) if count[name] > 1 else name
        if cited not in text:
            missing.append(rel)
    assert not missing, f"curated files no page cites: {missing}"


def test_pages_read_as_a_product():
    for p in DOCS + ("results/README.md",):
        text = open(os.path.join(ROOT, p)).read()
        for word in (r"\bsessions?\b", r"\bissue\s*\d", r"/work/", r"\bTODO\b"):
            assert not re.search(word, text, re.I), f"{p}: {word}"


@pytest.mark.parametrize("script", ["results/drop/drop_case.py", "calibration/valley_region.py",
                                    "calibration/calibrate_slump.py", "results/law_options.py",
                                    "calibration/evaluations.py", "results/slump_history.py"])
def test_documented_tools_show_help(script):
    r = subprocess.run([sys.executable, os.path.join(ROOT, script), "--help"], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage:" in r.stdout


def test_valley_region_tool_reproduces_its_stored_result(tmp_path):
    out = tmp_path / "valley.json"
    r = subprocess.run([sys.executable, os.path.join(ROOT, "calibration", "valley_region.py"), "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    new = json.loads(out.read_text())
    old = json.load(open(os.path.join(ROOT, "calibration", "results", "valley_region_frics1.5.json")))
    assert new["points_used"] == old["points_used"]
    for k in ("H_mm", "angle_deg"):
        assert new["scatter_about_surface"][k] == pytest.approx(old["scatter_about_surface"][k], rel=1e-9)
    for a, iv in old["synthetic"]["fricd_interval_by_fricr"].items():
        assert (new["synthetic"]["fricd_interval_by_fricr"][a] is None) == (iv is None)
        if iv is not None:
            assert new["synthetic"]["fricd_interval_by_fricr"][a] == pytest.approx(iv, rel=1e-9)


if __name__ == "__main__":
    failed = False
    for p in DOCS:
        for line, text, src, key, fmt, factor in markers(p):
            print(f"{p}:{line}: {text}  <- {src}:{key}")
        for b in mismatches(p):
            print("MISMATCH", b)
            failed = True
    sys.exit(1 if failed else 0)
