"""The notebook-style example of README.md ("From Python") runs as written."""

import os
import pathlib
import re

from conftest import REPO


def readme_example() -> str:
    text = (REPO / "README.md").read_text()
    m = re.search(r"<!-- python-example -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README.md has no ```python block after <!-- python-example -->"
    return m.group(1)


def test_readme_example_runs(tmp_path, capsys):
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        scope: dict = {}
        exec(compile(readme_example(), "README.md example", "exec"), scope)
    finally:
        os.chdir(cwd)
    out = capsys.readouterr().out
    assert "(256, 256, 32)" in out
    assert "road" in out
    assert pathlib.Path(tmp_path, "000000.label").stat().st_size == 256 * 256 * 32 * 2
    assert scope["picture"].shape == (512, 512, 3)
