"""The documentation's code runs as written: every ``python`` block of CONTRIBUTING.md, and
the imports of every ``python`` block of the README (its examples fly long scenarios)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _blocks(name: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / name).read_text(), flags=re.S)


@pytest.mark.parametrize("i", range(len(_blocks("CONTRIBUTING.md"))))
def test_contributing_blocks_run(i):
    exec(compile(_blocks("CONTRIBUTING.md")[i], f"CONTRIBUTING.md block {i}", "exec"), {})


def test_readme_imports_resolve():
    lines = [
        ln.strip()
        for block in _blocks("README.md")
        for ln in block.splitlines()
        if re.match(r"\s*(from \S+ import |import )", ln)
    ]
    assert lines
    for ln in lines:
        exec(ln, {})
