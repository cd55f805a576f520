"""Every ```python block of README.md and docs/*.md runs as written.

The blocks of one file run in order in one namespace (a later block may use an earlier one's
names), in a child process whose working folder holds links to the repository's experiments/
and results/, so relative paths resolve as from the repository's root and nothing is written
there. A block preceded by a line `<!-- no-run -->` is a fragment and is skipped."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCK = re.compile(r"^(<!-- no-run -->\n)?```python\n(.*?)^```", re.S | re.M)
RUNNER = """
import json, sys, traceback
name, blocks = json.loads(sys.argv[1])
namespace = {"__name__": "__main__"}
for line, code in blocks:
    try:
        exec(compile(code, f"{name}:{line}", "exec"), namespace)
    except Exception:
        traceback.print_exc()
        sys.exit(f"the python block at {name}:{line} failed")
"""


def python_blocks(text):
    """[(line of the fence, code, skipped)] of a Markdown text."""
    return [(text.count("\n", 0, m.start(2)), m.group(2), bool(m.group(1)))
            for m in BLOCK.finditer(text)]


def test_blocks_are_found_and_no_run_skips_one():
    text = "a\n```python\nx = 1\n```\n<!-- no-run -->\n```python\nfragment(\n```\n```sh\nls\n```\n"
    assert python_blocks(text) == [(2, "x = 1\n", False), (6, "fragment(\n", True)]
    assert len(python_blocks((ROOT / "README.md").read_text())) >= 2


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_python_blocks_run(path, tmp_path):
    blocks = [(line, code) for line, code, skipped in python_blocks(path.read_text())
              if not skipped]
    if not blocks:
        pytest.skip(f"{path.name} has no python blocks")
    for name in ("experiments", "results"):
        (tmp_path / name).symlink_to(ROOT / name)
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    run = subprocess.run([sys.executable, "-c", RUNNER,
                          json.dumps([str(path.relative_to(ROOT)), blocks])],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
