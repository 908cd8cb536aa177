"""The README's safe-sampling example runs and does what it says."""

import re
from pathlib import Path


def test_readme_example_keeps_every_chunk_safe(capsys):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    code = re.search(r"## Safe sampling in 10 lines\n\n```python\n(.*?)```", readme, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert float(namespace["trace"].summary["min_h_end"].min()) >= 0
    assert namespace["chunk"].shape == (64, 16, 2)
