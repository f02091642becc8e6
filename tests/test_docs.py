"""The documentation runs: the worked examples, every Python code block of README.md and
docs/, the README's commands, and the docs site's strict build (docs/ has no shell
blocks: its pages point to the README's commands; its `text` blocks show a launcher's
script or a command's output, and the multi-process commands they show are run by
tests/test_distributed.py)."""

import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.conftest import CACHE  # the tests' compilation cache

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
DOCS = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
_BLOCK = re.compile(r"^( *)```(\w*)\n(.*?)^ *```$", re.S | re.M)


def _run(args, cwd=ROOT, timeout=600, env=None):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg",
           "JAX_COMPILATION_CACHE_DIR": CACHE, **(env or {})}
    done = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=env)
    assert done.returncode == 0, (args, done.stdout[-2000:], done.stderr[-4000:])
    return done


def blocks(path, language):
    """The code blocks of `language` in a Markdown file, in order (indented ones, inside a
    list item, dedented)."""
    return [textwrap.dedent("\n".join(line[len(indent):] for line in code.splitlines()))
            for indent, lang, code in _BLOCK.findall(path.read_text()) if lang == language]


def test_every_documentation_page_has_its_code_blocks_found():
    """The block pattern finds the README's two set-up commands and its Python tour (a
    pattern that found nothing would let the next test pass vacuously)."""
    assert blocks(ROOT / "README.md", "bash")[0].startswith("sh tools/venv.sh")
    assert len(blocks(ROOT / "README.md", "python")) == 1
    assert sum(len(blocks(p, "python")) for p in DOCS) >= 4
    assert not any(blocks(p, "bash") for p in DOCS[1:])  # shell commands live in README


@pytest.mark.slow
@pytest.mark.parametrize("page", [p for p in DOCS if blocks(p, "python")],
                         ids=lambda p: p.name)
def test_python_code_blocks_run(page, tmp_path):
    """Each page's Python blocks, in order, in one fresh interpreter from the repository
    root (where they name data/ files)."""
    script = tmp_path / f"{page.stem}_blocks.py"
    script.write_text("\n\n".join(blocks(page, "python")))
    _run([sys.executable, str(script)])


@pytest.mark.slow
def test_the_readmes_commands_run(tmp_path):
    """The README's commands as a new user types them, from a folder holding `data/`: the
    main job of its first line (the second, the tests, is what CI runs), then the quick
    start on a folder of logs (here a copy of data/sandbox): `terrajax init rover` into it,
    `terrajax fit` on it."""
    (tmp_path / "data").symlink_to(ROOT / "data")
    shutil.copytree(ROOT / "data" / "sandbox", tmp_path / "my_logs")
    first = blocks(ROOT / "README.md", "bash")[0].splitlines()[0]
    commands = [first.split("&&")[1].strip()] + [
        line for block in blocks(ROOT / "README.md", "bash")[1:]
        for line in block.splitlines() if line.strip() and not line.startswith("#")]
    assert [c.split()[1] for c in commands] == ["fit", "init", "fit"]
    for command in commands:
        args = command.split("#")[0].split()
        assert args[0] == ".venv/bin/terrajax"
        _run([sys.executable, "-m", "terrajax.cli"] + args[1:], cwd=tmp_path,
             env={"TERRAJAX_CACHE_DIR": str(tmp_path / "cache")})
    assert (tmp_path / "results" / "fit" / "fit.json").exists()
    assert (tmp_path / "my_logs" / "rover.toml").exists()
    assert (tmp_path / "results" / "my_fit" / "fit.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.name)
def test_worked_examples_run(example, tmp_path):
    _run([sys.executable, str(example)], env={"EXAMPLES_OUT": str(tmp_path)})


def test_the_docs_site_builds_with_no_warning(tmp_path):
    """`mkdocs build --strict`: a broken link, a missing page or an API reference that does
    not resolve fails it."""
    _run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
          str(tmp_path / "site")], timeout=300)
