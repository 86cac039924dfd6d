"""The README's example runs, and its two set-up commands are where .ci/run reads them."""

import re
from pathlib import Path

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_readme_python_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert blocks, "README has no python example"
    namespace = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert namespace["status"].tolist() == [0]
    assert abs(namespace["origins"][0, 2]) > 0


def test_readme_keeps_both_commands():
    for marker, tail in (("demo-command", "stereotriax demo"), ("test-command", "pytest")):
        block = README.split(f"<!-- {marker} -->", 1)[1].split("```", 2)[1]
        assert block.startswith("bash\n") and block.strip().endswith(tail), marker
        assert "python3 -m venv" in block and "pip install" in block


def test_quickstart_script_runs_and_measures_the_strain():
    import numpy as np

    text = (Path(__file__).resolve().parents[1] / "docs" / "quickstart.md").read_text()
    block = re.findall(r"```python\n(.*?)```", text, flags=re.S)[0]
    namespace = {}
    exec(compile(block, "quickstart.md", "exec"), namespace)
    eps = namespace["m"].axial["eps_a"].sel(domain="whole").values.ravel()
    np.testing.assert_allclose(eps, [0.0, 1e-3, 2e-3, 3e-3], rtol=0, atol=3e-5)
