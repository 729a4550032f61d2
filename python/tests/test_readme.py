"""The README's Python example runs as printed."""

import os
import re


def test_the_readme_python_example_runs(tmp_path, monkeypatch):
    readme = open(os.path.join(os.path.dirname(__file__), "..", "..", "README.md")).read()
    section = readme[readme.index("## From Python"):]
    (code,) = re.findall(r"```python\n(.*?)```", section[: section.index("\n## ", 3)], re.S)
    monkeypatch.chdir(tmp_path)  # it writes runs/sr
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "runs" / "sr" / "summary.json").exists()
