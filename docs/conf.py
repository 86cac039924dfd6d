"""Sphinx configuration for the stereotriax documentation."""

import json
import os
import shutil
import sys
from pathlib import Path

import stereotriax

_here = Path(__file__).resolve().parent
sys.path.insert(0, str(_here))
from nbstamp import notebook_source_hash  # noqa: E402

_notebooks = _here.parent / "notebooks"
_tutorials = _here / "tutorials"

# ---------------------------------------------------------------------------------------
# Tutorials: the repository's notebooks, with their outputs.
#
# The notebook tests (tests/test_notebooks.py) execute every notebook once, at the
# reduced resolution CI affords (STEREOTRIAX_FAST=1), and write the executed copy to
# docs/tutorials/ stamped with the hash of its source. Here a stamped copy whose hash
# matches the notebook in notebooks/ is rendered as it is; any other notebook is copied
# without outputs and marked for myst-nb to execute during this build, also under
# STEREOTRIAX_FAST=1 unless the caller set it.
# A tutorial page that ends up without outputs fails the build (see _check_outputs).
# ---------------------------------------------------------------------------------------


def _executed_copy_is_current(source, executed):
    if not executed.exists():
        return False
    try:
        nb = json.loads(executed.read_text(encoding="utf-8"))
    except ValueError:
        return False
    stamp = nb.get("metadata", {}).get("stereotriax", {}).get("source_sha256")
    has_outputs = any(c.get("outputs") for c in nb["cells"] if c["cell_type"] == "code")
    return stamp == notebook_source_hash(source) and has_outputs


_tutorials.mkdir(exist_ok=True)
_sources = sorted(_notebooks.glob("*.ipynb"))
for _stale in _tutorials.glob("*.ipynb"):
    if not (_notebooks / _stale.name).exists():
        _stale.unlink()
# STEREOTRIAX_DOCS_EXECUTE=0 renders unexecuted notebooks as they are (the docs tests)
_execute = os.environ.get("STEREOTRIAX_DOCS_EXECUTE", "1") != "0"
for _nb in _sources:
    if not _executed_copy_is_current(_nb, _tutorials / _nb.name):
        _raw = json.loads(_nb.read_text(encoding="utf-8"))
        if _execute:  # per notebook: execute this one here, render the stamped ones as they are
            _raw.setdefault("metadata", {})["mystnb"] = {"execution_mode": "force"}
        (_tutorials / _nb.name).write_text(json.dumps(_raw, indent=1), encoding="utf-8")
for _helper in _notebooks.glob("*.py"):  # modules the notebooks import
    shutil.copy(_helper, _tutorials / _helper.name)
os.environ.setdefault("STEREOTRIAX_FAST", "1")

# The API stubs are regenerated on every build, so that none outlives its object.
shutil.rmtree(_here / "generated", ignore_errors=True)

# The architecture picture (docs/architecture.md) is drawn from the code's imports on
# every build, so that it cannot go stale.
if (_here / "draw_architecture.py").exists():
    from draw_architecture import draw as _draw_architecture

    _draw_architecture(_here / "architecture.svg")

# The reference of the configuration keys (docs/configuration.md) is written from the
# declarations the TOML files are checked against (stereotriax/_schema.py) on every
# build, so that it cannot go stale; tests/test_config.py checks the committed copy.
from stereotriax.config import reference as _config_reference  # noqa: E402

_keys_page = _here / "configuration.md"
if _keys_page.exists() and _keys_page.read_text(encoding="utf-8") != _config_reference():
    _keys_page.write_text(_config_reference(), encoding="utf-8")

project = "stereotriax"
author = "stereotriax developers"
copyright = "2026, stereotriax developers"
release = stereotriax.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_nb",
]

autosummary_generate = True
templates_path = ["_templates"]
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
myst_enable_extensions = ["dollarmath", "colon_fence"]

nb_execution_mode = "off"  # stamped copies as they are; the others carry "force" (above)
nb_execution_timeout = 1200
nb_execution_raise_on_error = True
nb_merge_streams = True
nb_output_stderr = "remove"  # e.g. tqdm's "IProgress not found" in a kernel without widgets

# reStructuredText first: autosummary writes its stubs with the first suffix, and its
# stubs are reStructuredText (a ".md" stub renders its directives as plain text).
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "**.ipynb_checkpoints", "tutorials/_cache"]
autosummary_ignore_module_all = False
html_theme = "pydata_sphinx_theme"
html_title = "stereotriax"
intersphinx_mapping = {}
suppress_warnings = ["mystnb.unknown_mime_type"]


def _check_outputs(app, doctree):
    """Fail (a warning, an error under -W) when a tutorial page shows no output."""
    docname = app.env.docname
    if not docname.startswith("tutorials/"):
        return
    outputs = [
        node
        for node in doctree.findall()
        if "cell_output" in (getattr(node, "get", lambda *_: [])("classes") or [])
        and node.children
    ]
    if not outputs:
        from sphinx.util import logging

        logging.getLogger(__name__).warning(
            "tutorial %s has no cell outputs: it was neither executed by the notebook "
            "tests nor by this build",
            docname,
            location=docname,
        )


def _check_api_pages(app, exception):
    """Fail the build when an API page shows a raw directive or lacks its docstring.

    The autosummary stubs must be reStructuredText: written with another suffix their
    directives render as plain text, and Sphinx itself says nothing.
    """
    if exception is not None or app.builder.name != "html" or "api" not in app.env.found_docs:
        return
    import re

    from sphinx.errors import ExtensionError

    out = Path(app.outdir)
    raw = re.compile(r"\.\. (automodule|autoclass|autofunction|autosummary|rubric)::")
    bad = [p.name for p in sorted((out / "generated").glob("*.html")) if raw.search(p.read_text())]
    page = out / "generated" / "stereotriax.PinholeCamera.html"
    first = stereotriax.PinholeCamera.__doc__.strip().splitlines()[0]
    text = page.read_text(encoding="utf-8") if page.exists() else ""
    if bad or first not in text or "<strong>fx, fy</strong>" not in text:
        raise ExtensionError(
            "the API reference does not render its docstrings: raw directives in "
            f"{bad}; PinholeCamera page has its summary: {first in text}, its parameter "
            f"table: {'<strong>fx, fy</strong>' in text}"
        )


def setup(app):
    app.connect("doctree-read", _check_outputs)
    app.connect("build-finished", _check_api_pages)
