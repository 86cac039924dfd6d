"""The documentation renders what the docstrings say.

One Sphinx build (notebook execution off, so it takes seconds) into a temporary
folder; the pages are then read as a reader would: no directive may show as raw
text, and every public object's docstring summary appears on its API page.
"""

import html
import importlib
import inspect
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RAW = re.compile(r"\.\. (automodule|autoclass|autofunction|autosummary|rubric|currentmodule)::")
NO_OUTPUT = "has no cell outputs"

pytestmark = pytest.mark.slow


def _text(page):
    """The visible text of an HTML page's main part, tags stripped, spaces collapsed."""
    s = page.read_text(encoding="utf-8")
    s = s[s.find("<main") :] if "<main" in s else s
    s = re.sub(r"<script.*?</script>", " ", s, flags=re.S)
    s = html.unescape(re.sub(r"<[^>]+>", " ", s))
    return re.sub(r"\s+", " ", s)


def _plain(rst):
    """A docstring line with its reStructuredText markup removed, spaces collapsed."""
    s = re.sub(r":[a-z]+:`~?([^`<]*?)(?:\s*<[^>]*>)?`", r"\1", rst)
    s = s.replace("``", "").replace("`", "")
    return re.sub(r"\s+", " ", s).strip()


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("html")
    warnings = out / "warnings.txt"
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "sphinx", "-q", "-b", "html"),
            *("-w", str(warnings), "-d", str(out / ".doctrees"), str(DOCS), str(out)),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "STEREOTRIAX_DOCS_EXECUTE": "0"},  # seconds, not minutes
    )
    assert proc.returncode == 0, proc.stderr
    return out, warnings.read_text(encoding="utf-8").splitlines()


def test_build_has_no_warning_but_unexecuted_tutorials(site):
    _, warnings = site
    others = [w for w in warnings if w.strip() and NO_OUTPUT not in w]
    assert not others, "\n".join(others)


def test_no_page_shows_a_raw_directive(site):
    out, _ = site
    pages = sorted(out.rglob("*.html"))
    assert len(list((out / "generated").glob("*.html"))) >= 20
    raw = {str(p.relative_to(out)): RAW.findall(_text(p)) for p in pages}
    assert not {k: v for k, v in raw.items() if v}


def test_pinholecamera_page_has_its_docstring_and_parameter_table(site):
    out, _ = site
    import stereotriax

    page = out / "generated" / "stereotriax.PinholeCamera.html"
    text = _text(page)
    first = stereotriax.PinholeCamera.__doc__.strip().splitlines()[0]
    assert first == "A calibrated pinhole camera with optional Brown-Conrady distortion."
    assert first in text
    source = page.read_text(encoding="utf-8")
    # numpydoc's Parameters section: a field list naming each parameter with its type
    table = source[source.find("Parameters") :][:6000]
    assert 'class="field-list' in source[: source.find("Parameters") + 200] or "<dl" in table
    for name, kind in [("fx, fy", "float"), ("R", "array_like, shape (3, 3)"), ("size", "")]:
        assert f"<strong>{name}</strong>" in table, name
        assert kind in _text_of(table)
    # the methods are documented too, with their own docstrings and examples
    assert _squash(_plain(stereotriax.PinholeCamera.project.__doc__.splitlines()[0])) in _squash(
        text
    )
    assert "Examples" in text
    assert _squash(">>> cam = PinholeCamera.look_at(eye=") in _squash(text)


def _squash(text):
    """Text without whitespace, quotes, brackets, dots and dashes.

    Inline code renders token by token, smart quotes and dashes replace their ASCII
    forms and cross-reference roles add ``()``: compare what is left.
    """
    return re.sub(r"[\s'\"‘’“”()\[\].…\-–—*]+", "", text)


def _text_of(fragment):
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", " ", fragment)))


MODULES = [
    "camera",
    "refraction",
    "triangulate",
    "targets",
    "calibrate",
    "subpixel",
    "tracking",
    "strain",
    "triaxial",
    "rig",
    "assess",
    "io",
    "plot",
    "config",
    "vocabulary",
    "errors",
]


@pytest.mark.parametrize("name", MODULES)
def test_every_public_docstring_summary_is_on_its_module_page(site, name):
    out, _ = site
    module = importlib.import_module(f"stereotriax.{name}")
    squashed = _squash(_text(out / "generated" / f"stereotriax.{name}.html"))
    missing = []
    for member in getattr(module, "__all__", []):
        obj = getattr(module, member)
        if not (inspect.isclass(obj) or inspect.isfunction(obj)) or not obj.__doc__:
            continue
        summary = _plain(inspect.cleandoc(obj.__doc__).split("\n\n")[0])
        if _squash(summary[:60]) not in squashed:
            missing.append(f"{member}: {summary[:60]!r}")
    assert not missing, missing


def test_tutorial_without_outputs_fails_the_build(tmp_path):
    """The guard in docs/conf.py: a tutorial page with no output fails a -W build."""
    (tmp_path / "docs").mkdir()
    (tmp_path / "notebooks").mkdir()
    for name in ("conf.py", "nbstamp.py"):
        (tmp_path / "docs" / name).write_text((DOCS / name).read_text(encoding="utf-8"))
    (tmp_path / "docs" / "index.md").write_text(
        "# t\n\n```{toctree}\n:glob:\n\ntutorials/*\n```\n", encoding="utf-8"
    )
    nb = {
        "cells": [
            {"cell_type": "markdown", "metadata": {}, "source": "# A tutorial"},
            {
                "cell_type": "code",
                "metadata": {},
                "execution_count": None,
                "outputs": [],
                "source": "print(6 * 7)",
            },
        ],
        "metadata": {"kernelspec": {"name": "python3", "display_name": "Python 3"}},
        "nbformat": 4,
        "nbformat_minor": 5,
    }
    (tmp_path / "notebooks" / "t.ipynb").write_text(json.dumps(nb), encoding="utf-8")

    def build(execute):
        return subprocess.run(
            [
                *(sys.executable, "-m", "sphinx", "-q", "-W", "-E", "-b", "html"),
                *(str(tmp_path / "docs"), str(tmp_path / "html")),
            ],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            env={**os.environ, "STEREOTRIAX_DOCS_EXECUTE": execute},
        )

    unexecuted = build("0")
    assert unexecuted.returncode != 0
    assert "tutorial tutorials/t has no cell outputs" in unexecuted.stderr
    executed = build("1")  # the default: the build executes a notebook nobody executed
    assert executed.returncode == 0, executed.stderr
    assert "42" in _text(tmp_path / "html" / "tutorials" / "t.html")


def test_ci_docs_build_fails_when_the_stubs_render_as_raw_text(tmp_path):
    """docs/conf.py's own check, for the CI step: Markdown stubs show raw directives."""
    shutil.copytree(DOCS, tmp_path / "docs", ignore=shutil.ignore_patterns("_build", "tutorials"))
    conf = tmp_path / "docs" / "conf.py"
    text = conf.read_text(encoding="utf-8")
    fixed = 'source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}'
    assert fixed in text
    conf.write_text(
        text.replace(fixed, 'source_suffix = {".md": "myst-nb", ".rst": "restructuredtext"}'),
        encoding="utf-8",
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-q",
            "-b",
            "html",
            str(tmp_path / "docs"),
            str(tmp_path / "html"),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "STEREOTRIAX_DOCS_EXECUTE": "0"},
    )
    assert proc.returncode != 0
    assert "does not render its docstrings" in proc.stderr
