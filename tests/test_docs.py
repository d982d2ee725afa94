"""The documentation is self-contained and builds cleanly.

- Nothing a user of the package reads (``docs/``, ``mkdocs.yml``, the README, the docstrings of
  ``brl_torchrl``, ``envs`` and ``recipes``) points at ``shared/``, a folder of the development
  workspace that is not part of the repository.
- Every relative link and image of the markdown pages under ``docs/`` names an existing file.
- ``mkdocs build --strict`` (the API reference is generated from the docstrings by mkdocstrings)
  succeeds without a single warning. Needs the docs tools (``pip install mkdocs mkdocstrings-python``);
  skipped without them.
"""
from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SOURCE_TREES = ("brl_torchrl", "envs", "recipes")
FORBIDDEN = "shared/"

def _doc_files():
    return sorted(p for p in DOCS.rglob("*") if p.is_file())


def _markdown_pages():
    return sorted(DOCS.rglob("*.md"))


def _python_files():
    for tree in SOURCE_TREES:
        yield from sorted(p for p in (ROOT / tree).rglob("*.py") if "__pycache__" not in p.parts)


def _docstrings(path: Path):
    """``(line, text)`` of the module, class and function docstrings of a source file."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc is not None:
                yield (node.body[0].lineno, doc)


def test_docs_cite_nothing_outside_the_repository():
    offenders = []
    for path in [*_doc_files(), ROOT / "mkdocs.yml", ROOT / "README.md"]:
        if not path.exists():
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:  # images
            continue
        for lineno, line in enumerate(text.splitlines(), 1):
            if FORBIDDEN in line:
                offenders.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert not offenders, "pages cite the workspace's shared/ folder:\n" + "\n".join(offenders)


def test_docstrings_cite_nothing_outside_the_repository():
    offenders = []
    for path in _python_files():
        for lineno, doc in _docstrings(path):
            if FORBIDDEN in doc:
                offenders.append(f"{path.relative_to(ROOT)}:{lineno}")
    assert not offenders, "docstrings cite the workspace's shared/ folder: " + ", ".join(offenders)


_FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
_CODE_SPAN = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def _relative_links(page: Path):
    text = _CODE_SPAN.sub("", _FENCE.sub("", page.read_text(encoding="utf-8")))
    for target in _LINK.findall(text):
        if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith("#"):
            continue  # http:, https:, mailto: ... and links inside the page
        yield target


def test_link_regex_finds_links_and_images():
    page = "see [a](a.md#x), ![img](img/p.png) and [b](https://x.org); `[c](not.md)`"
    text = _CODE_SPAN.sub("", page)
    assert _LINK.findall(text) == ["a.md#x", "img/p.png", "https://x.org"]


@pytest.mark.parametrize("page", _markdown_pages(), ids=lambda p: str(p.relative_to(DOCS)))
def test_relative_links_resolve(page):
    broken = []
    for target in _relative_links(page):
        path = target.split("#", 1)[0]
        resolved = (page.parent / path).resolve()
        if not resolved.is_file():
            broken.append(f"{target} (no file {resolved})")
        elif DOCS.resolve() not in resolved.parents:
            broken.append(f"{target} (outside docs/: the built site cannot serve it)")
    assert not broken, f"{page.relative_to(ROOT)}: broken links:\n" + "\n".join(broken)


def test_every_page_is_linked_from_the_nav():
    """mkdocs would build an orphan page, but nobody would find it."""
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    listed = set(re.findall(r":\s*([\w/.-]+\.md)\s*$", nav, re.M))
    pages = {str(p.relative_to(DOCS)) for p in _markdown_pages()}
    assert pages <= listed, f"pages missing from mkdocs.yml's nav: {sorted(pages - listed)}"
    assert listed <= pages, f"nav entries without a page: {sorted(listed - pages)}"


@pytest.fixture(scope="module")
def mkdocs_build(tmp_path_factory):
    """``(return code, output)`` of ``mkdocs build --strict`` run once from the repository root."""
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings_handlers.python")
    site = tmp_path_factory.mktemp("site")
    env = dict(os.environ, OMP_NUM_THREADS="1", NO_COLOR="1")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=180)
    return proc.returncode, proc.stdout + proc.stderr, site


def _warnings(output: str):
    return [line for line in output.splitlines() if "WARNING" in line]


def test_mkdocs_build_pages_and_config_are_clean(mkdocs_build):
    """No warning comes from the pages, the nav or the configuration: whatever is left is a
    docstring of a source file (named in the warning)."""
    _, output, _ = mkdocs_build
    assert "Documentation built" in output or "Aborted with" in output, output  # it ran to the end
    not_from_docstrings = [w for w in _warnings(output) if not re.search(r"from \S+\.py:\d+", w)]
    assert not not_from_docstrings, "\n".join(not_from_docstrings)


def test_mkdocs_build_keeps_the_images(mkdocs_build):
    _, _, site = mkdocs_build
    for image in (DOCS / "img").glob("*.png"):
        assert (site / "img" / image.name).is_file(), image.name
    page = (site / "varibad" / "index.html").read_text(encoding="utf-8")
    assert 'src="../img/varibad_curves.png"' in page


def test_mkdocs_build_strict_has_no_warnings(mkdocs_build):
    returncode, output, _ = mkdocs_build
    warnings = _warnings(output)
    assert returncode == 0 and not warnings, "\n".join(warnings) or output
