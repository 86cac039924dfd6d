"""No file the user or a checkpoint gives can run code: the package source is scanned.

Every path that reads photos, configurations, calibrations, test logs, results or
checkpoint folders reads data (images, TOML, JSON, CSV, netCDF, Zarr, ``.npz``
without pickles). The scan below reads every module of the package as Python tokens
(comments and strings are not code) and refuses what deserialises or evaluates code:
pickle and its relatives, ``eval``/``exec``/``compile``/``__import__``, ``yaml.load``,
``torch.load``, ``np.load`` or ``np.lib.format.read_array`` without an explicit
``allow_pickle=False``, and dynamic imports. What legitimately remains is listed in
``ALLOWED`` with the reason.

Process executors (``concurrent.futures.ProcessPoolExecutor``, a
``dask.distributed.Client``) pickle the tracking jobs (the bound method and its
arguments: the test's settings, photo paths, first-frame detections, a
``TrackingSession``) to send them to worker processes the user started, and pickle
the results back. That is the executors' own transport between processes of one run,
never a file the user gives or the package reads, and the package calls no pickle for
it (the scan would find it); a ``--scheduler`` address is a cluster the user trusts as
they trust their own machine (dask.distributed's security model).
"""

import io
import tokenize
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "stereotriax"

# (file relative to the package, token): why it is not a file's code being run
ALLOWED = {
    # the package's lazy public names: import_module of a fixed map of its own modules
    # (_LAZY), with the attribute name checked against that map first
    ("__init__.py", "import_module"): "lazy imports of the package's own modules",
}

BANNED_NAMES = {
    "eval", "exec", "execfile", "__import__", "import_module", "marshal", "shelve",
    "dill", "joblib", "runpy", "jsonpickle", "cloudpickle",
}  # fmt: skip
BANNED_CALLS = {  # module alias -> attributes whose call may deserialise code
    "yaml": {"load", "load_all", "unsafe_load", "full_load", "unsafe_load_all"},
    "torch": {"load"},
}
NEEDS_NO_PICKLE = {"load", "read_array"}  # np.load, np.lib.format.read_array


def scan(source: str) -> list[tuple[int, str]]:
    """``(line, what)`` of every banned construct in ``source``."""
    tokens = [
        t
        for t in tokenize.generate_tokens(io.StringIO(source).readline)
        if t.type in (tokenize.NAME, tokenize.OP)
    ]
    found = []
    for i, tok in enumerate(tokens):
        prev = tokens[i - 1].string if i else ""
        before = tokens[i - 2].string if i > 1 else ""
        name = tok.string
        if tok.type != tokenize.NAME:
            continue
        if "pickle" in name.lower():
            nxt = [t.string for t in tokens[i + 1 : i + 3]]
            if not (name == "allow_pickle" and nxt == ["=", "False"]):
                found.append((tok.start[0], name))
        elif name in BANNED_NAMES or (name == "compile" and prev != "."):
            found.append((tok.start[0], name))
        elif prev == "." and name in BANNED_CALLS.get(before, ()):
            found.append((tok.start[0], f"{before}.{name}"))
        elif prev == "." and name in NEEDS_NO_PICKLE and before in ("np", "numpy", "format"):
            depth, j, args = 0, i + 1, []
            while j < len(tokens):
                s = tokens[j].string
                depth += s in "([{"
                depth -= s in ")]}"
                args.append(s)
                if depth == 0:
                    break
                j += 1
            call = " ".join(args)
            if "allow_pickle = False" not in call:
                found.append((tok.start[0], f"{before}.{name} without allow_pickle=False"))
    return found


@pytest.mark.parametrize(
    "snippet",
    [
        "import pickle\n",
        "from pickle import loads\n",
        "import cloudpickle as cp\n",
        "obj = pickle.loads(data)\n",
        "x = eval(text)\n",
        "exec(code)\n",
        "df.eval('a + b')\n",
        "c = compile(src, 'f', 'exec')\n",
        "m = __import__(name)\n",
        "a = np.load(path)\n",
        "a = np.load(path, allow_pickle=True)\n",
        "a = np.lib.format.read_array(fh)\n",
        "cfg = yaml.load(text)\n",
        "w = torch.load(path)\n",
        "ds = pd.read_pickle(path)\n",
        "import shelve\n",
        "mod = importlib.import_module(name)\n",
    ],
)
def test_the_scan_finds_code_from_files(snippet):
    assert scan(snippet), snippet


@pytest.mark.parametrize(
    "snippet",
    [
        "pattern = re.compile(r'x')\n",
        "# pickle.loads in a comment\n",
        "msg = 'never eval(text) or pickle a session'\n",
        "a = np.load(path, allow_pickle=False)\n",
        "a = np.lib.format.read_array(fh, allow_pickle=False)\n",
        "cfg = yaml.safe_load(text)\n",
        "evaluate(x)\n",
    ],
)
def test_the_scan_passes_data_readers(snippet):
    assert not scan(snippet), snippet


def test_no_pickle_eval_or_exec_in_the_package():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        for line, what in scan(path.read_text(encoding="utf-8")):
            if (rel, what) not in ALLOWED:
                found.append(f"{rel}:{line}: {what}")
    assert not found, "\n".join(found)
    # every allowance is still needed (an allowance nothing uses hides the next one)
    for rel, what in ALLOWED:
        assert any(w == what for _, w in scan((PACKAGE / rel).read_text())), (rel, what)


class _WritesAFile:
    """Unpickling this writes a file."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (Path.write_text, (self.path, "code from a results store ran"))


@pytest.mark.parametrize("where", ["filters", "compressor"])
def test_a_zarr_store_asking_for_a_pickle_codec_is_refused(tmp_path, where):
    import json
    import pickle

    import numpy as np
    import xarray as xr

    from stereotriax import io as stio
    from stereotriax.errors import ResultsReadError

    pytest.importorskip("zarr")
    ds = xr.Dataset({"x": ("time", np.arange(3.0))}, coords={"time": np.arange(3.0)})
    store = stio.write_results(ds, tmp_path / "r.zarr")
    marker = tmp_path / "pwned"
    # forge the store: its array decoded by numcodecs' Pickle codec, holding a payload
    meta = json.loads((store / ".zmetadata").read_text())
    zarray = meta["metadata"]["x/.zarray"]
    codec = {"id": "pickle", "protocol": 5}
    if where == "filters":
        zarray.update(filters=[codec], compressor=None)
    else:
        zarray.update(filters=None, compressor=codec)
    (store / ".zmetadata").write_text(json.dumps(meta))
    (store / "x" / ".zarray").write_text(json.dumps(zarray))
    for chunk in (store / "x").glob("[0-9]*"):
        chunk.write_bytes(pickle.dumps(_WritesAFile(marker)))
    with pytest.raises(ResultsReadError, match=r"codec\(s\) \['pickle'\].*not read"):
        stio.open_results(store)
    assert not marker.exists()
