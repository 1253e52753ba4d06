"""Every ```python and ```bash block of README.md and docs/*.md runs, so the docs cannot rot.

Convention (docs/contributing.md): an HTML comment on the line just before a fence marks it

* ``<!-- doc-test: skip (reason) -->``: never run (the reason is required);
* ``<!-- doc-test: slow -->``: run in the slow tier only;
* ``<!-- doc-test: tiny -->``: a motion command block, run in the slow tier with
  ``--profile cpu-quick`` replaced by ``--profile tiny``.

The python blocks of one file run in order in one namespace (one fresh interpreter, in a
temporary folder, torch on one thread); each bash block runs with ``bash -euo pipefail``
in a temporary folder with this interpreter's ``bin`` first on PATH. ``$FLOWKIT_REPO``
names the repository root for blocks that use its files.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\s*$")
MARKER = re.compile(r"^<!--\s*doc-test:\s*(skip|slow|tiny)\s*(?:\((.*)\))?\s*-->\s*$")
RUNNER = """
import json, os, sys, traceback
import torch
torch.set_num_threads(1)
ns = {"__name__": "__doc__"}
for path, line, code in json.load(sys.stdin):
    try:
        exec(compile("\\n" * (line - 1) + code, path, "exec"), ns)
    except BaseException:
        traceback.print_exc()
        sys.exit(f"{path}:{line}: this python block failed")
"""


@dataclass(frozen=True)
class Block:
    page: Path
    line: int  # first line of the code, 1-based
    lang: str
    code: str
    mark: Optional[str]
    reason: Optional[str]

    @property
    def where(self) -> str:
        return f"{_rel(self.page)}:{self.line}"


def _rel(page: Path) -> str:
    return str(page.relative_to(ROOT)) if page.is_relative_to(ROOT) else str(page)


def blocks(page: Path) -> list[Block]:
    """The fenced blocks of ``page`` with the marker on the line before each."""
    lines = page.read_text(encoding="utf-8").splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        end = next((j for j in range(i + 1, len(lines)) if lines[j].startswith("```")), None)
        if end is None:
            raise ValueError(f"{_rel(page)}:{i + 1}: unclosed code fence")
        mark = MARKER.match(lines[i - 1]) if i > 0 else None
        if i > 0 and lines[i - 1].lstrip().startswith("<!-- doc-test") and mark is None:
            raise ValueError(f"{_rel(page)}:{i}: malformed doc-test marker {lines[i - 1]!r}")
        if mark and mark.group(1) == "skip" and not (mark.group(2) or "").strip():
            raise ValueError(f"{_rel(page)}:{i}: 'doc-test: skip' needs a reason in parentheses")
        out.append(
            Block(
                page,
                i + 2,
                m.group(1),
                "\n".join(lines[i + 1 : end]) + "\n",
                mark.group(1) if mark else None,
                mark.group(2) if mark else None,
            )
        )
        i = end + 1
    return out


ALL = [b for page in PAGES for b in blocks(page)]


def env() -> dict[str, str]:
    bin_dir = str(Path(sys.executable).parent)
    return dict(
        os.environ,
        PATH=bin_dir + os.pathsep + os.environ.get("PATH", ""),
        FLOWKIT_REPO=str(ROOT),
        OMP_NUM_THREADS="1",
        MPLBACKEND="Agg",
    )


def run_python(page_blocks: list[Block], tmp_path: Path) -> None:
    payload = json.dumps([[str(b.page), b.line, b.code] for b in page_blocks])
    proc = subprocess.run(
        [sys.executable, "-c", RUNNER],
        input=payload,
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env(),
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]


def run_bash(block: Block, tmp_path: Path, code: Optional[str] = None) -> None:
    proc = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", code or block.code],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env(),
        timeout=3600,
    )
    assert proc.returncode == 0, f"{block.where}: bash block failed\n" + proc.stdout[-3000:] + proc.stderr[-6000:]


def _python_pages(slow: bool) -> list:
    params = []
    for page in PAGES:
        py = [b for b in blocks(page) if b.lang == "python" and b.mark != "skip"]
        run = [b for b in py if b.mark is None] if not slow else py
        if run and (not slow or any(b.mark for b in py)):
            params.append(pytest.param(run, id=_rel(page)))
    return params


@pytest.mark.parametrize("page_blocks", _python_pages(slow=False))
def test_python_blocks(page_blocks, tmp_path):
    run_python(page_blocks, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("page_blocks", _python_pages(slow=True))
def test_python_blocks_with_slow_ones(page_blocks, tmp_path):
    run_python(page_blocks, tmp_path)


def _bash(marks: tuple) -> list:
    return [pytest.param(b, id=b.where) for b in ALL if b.lang == "bash" and b.mark in marks]


@pytest.mark.parametrize("block", _bash((None,)))
def test_bash_blocks(block, tmp_path):
    run_bash(block, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("block", _bash(("slow", "tiny")))
def test_slow_and_tiny_bash_blocks(block, tmp_path):
    run_bash(block, tmp_path, slow_code(block))


def slow_code(block: Block) -> str:
    """The code the slow tier runs: a 'tiny' block with its cpu-quick profile made tiny."""
    if block.mark != "tiny":
        return block.code
    if "--profile cpu-quick" not in block.code:
        raise ValueError(f"{block.where}: a 'tiny' block must use --profile cpu-quick")
    return block.code.replace("--profile cpu-quick", "--profile tiny")


def test_every_runnable_fence_is_python_or_bash_or_marked(tmp_path):
    """The convention itself: markers parse, skip reasons exist, no fence language is a typo."""
    known = {"", "python", "bash", "toml", "text", "json", "console", "diff"}
    bad = [f"{b.where}: ```{b.lang}" for b in ALL if b.lang not in known]
    assert not bad, bad
    page = tmp_path / "x.md"
    page.write_text("<!-- doc-test: skip -->\n```bash\necho\n```\n")
    with pytest.raises(ValueError, match="needs a reason"):
        blocks(page)
    page.write_text("<!-- doc-test: sometimes -->\n```bash\necho\n```\n")
    with pytest.raises(ValueError, match="malformed doc-test marker"):
        blocks(page)
    page.write_text(
        "text\n<!-- doc-test: tiny -->\n```bash\nflowkit-motion train --profile cpu-quick --out r\n```\n"
        "<!-- doc-test: tiny -->\n```bash\nflowkit-motion train --out r\n```\n"
    )
    tiny, bad = blocks(page)
    assert (tiny.mark, tiny.line) == ("tiny", 4) and slow_code(tiny) == "flowkit-motion train --profile tiny --out r\n"
    with pytest.raises(ValueError, match="must use --profile cpu-quick"):
        slow_code(bad)
