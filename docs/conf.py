"""Sphinx configuration for the stereotriax documentation."""

import shutil
from pathlib import Path

import stereotriax

# The tutorials are the repository's notebooks, copied in at build time.
_here = Path(__file__).resolve().parent
_tutorials = _here / "tutorials"
shutil.rmtree(_tutorials, ignore_errors=True)
_tutorials.mkdir()
for _nb in sorted((_here.parent / "notebooks").glob("*.ipynb")):
    shutil.copy(_nb, _tutorials / _nb.name)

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
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
myst_enable_extensions = ["dollarmath", "colon_fence"]

# Notebooks are executed by CI's notebook step; the docs render them as they are
# stored, or execute them here when asked (NB_EXECUTE=1).
import os  # noqa: E402

nb_execution_mode = "auto" if os.environ.get("NB_EXECUTE") else "off"
nb_execution_timeout = 600

source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb", ".rst": "restructuredtext"}
exclude_patterns = ["_build", "**.ipynb_checkpoints"]
autosummary_ignore_module_all = False
html_theme = "pydata_sphinx_theme"
html_title = "stereotriax"
intersphinx_mapping = {}
suppress_warnings = ["mystnb.unknown_mime_type"]
