"""Every Python block of the README and of the documentation pages runs, as a reader would run it.

Each ```python block is run on its own (a fresh interpreter, an empty temporary folder as the
working directory), so a block must be self-contained: one that needs a file makes a small one
first. A block whose library is not installed (an extra), directly or through our packages,
is skipped, naming it. A block that
cannot run in a test carries the line ``<!-- doc-test: skip (reason) -->`` right above it in
the Markdown, where readers of the source see it; ```bash blocks run only when marked
``<!-- doc-test: run -->`` (the cheap ones), each line a command, in the same kind of folder.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SKIP = re.compile(r"^<!-- doc-test: skip \((.+)\) -->$")
RUN = "<!-- doc-test: run -->"
TIMEOUT_S = 600


@dataclasses.dataclass(frozen=True)
class Block:
    """A fenced code block of a page."""

    page: pathlib.Path
    line: int
    """1-based line of the opening fence."""
    language: str
    code: str
    marker: str
    """The non-empty line above the fence ("" if none)."""

    @property
    def id(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: pathlib.Path) -> list[Block]:
    """The fenced blocks of `page` (top-level ``` fences; fences inside a block are code)."""
    lines = page.read_text(encoding="utf-8").splitlines()
    found: list[Block] = []
    index = 0
    while index < len(lines):
        match = re.match(r"^(\s*)```(\{?[\w-]*\}?)\s*$", lines[index])  # ```{eval-rst} too
        if not match:
            index += 1
            continue
        indent, language, start = match.group(1), match.group(2), index
        end = next(i for i in range(start + 1, len(lines))
                   if lines[i].strip() == "```" and lines[i].startswith(indent))
        code = "\n".join(line.removeprefix(indent) for line in lines[start + 1:end]) + "\n"
        above = next((lines[i].strip() for i in range(start - 1, -1, -1) if lines[i].strip()),
                     "")
        found.append(Block(page, start + 1, language, code, above))
        index = end + 1
    return found


ALL = [block for page in PAGES for block in blocks(page)]
PYTHON = [block for block in ALL if block.language == "python"]
SHELL = [block for block in ALL if block.language in ("bash", "sh") and block.marker == RUN]


def _environment() -> dict[str, str]:
    """The test's environment, one torch thread, matplotlib without a display, this venv first."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", MPLBACKEND="Agg",
               SDL_VIDEODRIVER="dummy", PYTHONPATH=str(ROOT))
    env["PATH"] = f"{pathlib.Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def _missing_library(code: str) -> str | None:
    """The first top-level module the block imports that is not installed, if any."""
    for node in ast.walk(ast.parse(code)):
        names = ([alias.name for alias in node.names] if isinstance(node, ast.Import) else
                 [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
        for name in names:
            top = name.split(".")[0]
            if importlib.util.find_spec(top) is None:
                return top
    return None


def _skip_reason(block: Block) -> str | None:
    match = SKIP.match(block.marker)
    return match.group(1) if match else None


def test_the_pages_have_blocks_to_run() -> None:
    """The extraction finds the blocks: the README's env loop and a block on every page."""
    assert any(block.page.name == "README.md" for block in PYTHON)
    assert len(PYTHON) >= 8 and SHELL
    skipped = [block.id for block in PYTHON if _skip_reason(block)]
    assert len(skipped) <= 2, f"keep skipped blocks rare: {skipped}"


@pytest.mark.parametrize("block", PYTHON, ids=lambda block: block.id)
def test_python_block_runs(block: Block, tmp_path: pathlib.Path) -> None:
    reason = _skip_reason(block)
    if reason:
        pytest.skip(f"marked in the page: {reason}")
    missing = _missing_library(block.code)
    if missing:
        pytest.skip(f"needs {missing} (an extra that is not installed)")
    result = subprocess.run([sys.executable, "-c", block.code], cwd=tmp_path,
                            env=_environment(), capture_output=True, text=True,
                            timeout=TIMEOUT_S, check=False)
    absent = re.search(r"ModuleNotFoundError: No module named '(\w+)", result.stderr)
    if result.returncode and absent and importlib.util.find_spec(absent.group(1)) is None:
        pytest.skip(f"needs {absent.group(1)} (an extra that is not installed)")
    assert result.returncode == 0, f"{block.id} failed:\n{result.stderr[-3000:]}"


@pytest.mark.parametrize("block", SHELL, ids=lambda block: block.id)
def test_marked_shell_block_runs(block: Block, tmp_path: pathlib.Path) -> None:
    result = subprocess.run(["bash", "-euo", "pipefail", "-c", block.code], cwd=tmp_path,
                            env=_environment(), capture_output=True, text=True,
                            timeout=TIMEOUT_S, check=False)
    assert result.returncode == 0, f"{block.id} failed:\n{result.stderr[-3000:]}"
