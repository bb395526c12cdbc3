"""The docs site: it builds with warnings as errors (a renamed function leaves no dead reference),
its API reference covers every module, and its Python examples run."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```$", re.MULTILINE | re.DOTALL)


def test_site_builds_strict(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert (tmp_path / "site" / "api" / "filters" / "index.html").read_text().count('class="doc doc-heading"') > 100


def test_api_reference_names_every_module():
    documented = set(re.findall(r"^::: (\S+)$", "\n".join(p.read_text() for p in (DOCS / "api").glob("*.md")), re.MULTILINE))
    modules = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__") for p in (ROOT / "jaxslam").rglob("*.py")}
    assert modules - documented == set(), "modules missing from docs/api/*.md"
    assert documented - modules == set(), "docs/api/*.md names modules that do not exist"


def test_docstring_lists_become_markdown_lists():
    sys.path.insert(0, str(DOCS))
    try:
        from docstring_lists import as_markdown_lists
    finally:
        sys.path.remove(str(DOCS))
    text = "One step:\n1. predict,\n   here:\n   - a\n     wrapped\n   - b\n2. update.\nAfter.\n\n    code"
    expected = "One step:\n\n1. predict,\n    here:\n    - a\n        wrapped\n    - b\n2. update.\n\nAfter.\n\n    code"
    assert as_markdown_lists(text) == expected
    assert as_markdown_lists("No list here,\n  an indented line - and a dash.") == "No list here,\n  an indented line - and a dash."
    assert as_markdown_lists("A formula:\n    x' = f(x, u)\nafter it.") == "A formula:\n\n    x' = f(x, u)\n\nafter it."


def examples(page: Path) -> list[str]:
    return PYTHON_BLOCK.findall(page.read_text())


PAGES_WITH_EXAMPLES = sorted(p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md") if examples(p))


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES_WITH_EXAMPLES)
def test_examples_run(page):
    """The page's Python blocks, in order, in one namespace (each page's examples are small: a few steps)."""
    namespace: dict = {}
    for block in examples(DOCS / page):
        exec(compile(block, f"docs/{page}", "exec"), namespace)
