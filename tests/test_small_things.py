"""What a user meets first: names, the progress bar, ignored folders, the citation."""

from pathlib import Path

import numpy as np

import stereotriax

ROOT = Path(__file__).resolve().parents[1]


def test_dir_shows_only_the_public_names():
    assert dir(stereotriax) == sorted(stereotriax.__all__)
    leaked = {"annotations", "_version", "importlib", "TYPE_CHECKING"} & set(vars(stereotriax))
    assert not leaked
    assert stereotriax.__version__ == __import__("stereotriax._version").__version__


def test_progress_bar_names_the_camera_and_shows_no_empty_bar(capsys):
    from test_tracking import PITCH, SHAPE, render, start_ds

    from stereotriax.tracking import HybridTracker

    rr, cc = np.mgrid[0:3, 0:3]
    pos = np.stack([rr.ravel(), cc.ravel()], 1) * PITCH - PITCH + np.array(SHAPE) / 2
    frames = [render(pos)] * 3
    session = HybridTracker(progress=True).session(
        frames[0], start_ds(pos, rr.ravel(), cc.ravel())
    )
    session.label = "tracking front_left"
    session.first(0.0)
    session.advance([], np.array([]))  # nothing to track: no bar at all
    assert capsys.readouterr().err == ""
    session.advance(frames[1:], np.array([1.0, 2.0]))
    err = capsys.readouterr().err
    assert "tracking front_left" in err and "2/2" in err
    assert "0frame" not in err and "0/0" not in err


def test_gitignore_covers_the_demo_output():
    lines = (ROOT / ".gitignore").read_text().splitlines()
    assert "stereotriax-demo/" in lines and "notebooks/_cache/" in lines


def test_citation_has_the_papers_reference():
    text = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    for field in ('journal: "Géotechnique"', "volume: 73", "issue: 12", "start: 1071"):
        assert field in text, field
