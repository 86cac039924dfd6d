"""The stamp that ties an executed tutorial to its source notebook (docs/conf.py, tests)."""

import hashlib
import json
from pathlib import Path


def notebook_source_hash(path):
    """SHA-256 of a notebook's cell types and sources and of the modules beside it.

    Outputs and metadata are ignored; the ``*.py`` files in the notebook's folder (helpers
    the notebooks import) are included, so that changing one makes every stamp stale.
    """
    path = Path(path)
    nb = json.loads(path.read_text(encoding="utf-8"))
    h = hashlib.sha256()
    for cell in nb["cells"]:
        src = cell["source"]
        h.update(cell["cell_type"].encode())
        h.update(("".join(src) if isinstance(src, list) else src).encode())
    for helper in sorted(path.parent.glob("*.py")):
        h.update(helper.name.encode())
        h.update(helper.read_bytes())
    return h.hexdigest()


def stamp(nb, source):
    """Mark an executed notebook (an ``nbformat`` node) as executed from ``source``."""
    nb.metadata["stereotriax"] = {"source_sha256": notebook_source_hash(source)}
    return nb
