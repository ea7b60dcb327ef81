"""The documentation site builds strictly: ``mkdocs build --strict`` (Material theme, the API reference
generated from the docstrings by mkdocstrings) with no warning, offline, and every page under docs/ is in
its navigation."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> tuple[Path, str]:
    site = tmp_path_factory.mktemp("site")
    # the theme's banner about its successor is printed on every build; it is no warning about these docs
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--clean", "-f", str(ROOT / "mkdocs.yml"),
                          "-d", str(site)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    log = run.stdout + run.stderr
    assert run.returncode == 0, log[-4000:]
    return site, log


def test_the_site_builds_strictly_with_no_warning(built):
    site, log = built
    warnings = [line for line in log.splitlines() if re.search(r"\bWARNING\b|\bERROR\b", line)]
    assert not warnings, "\n".join(warnings)
    assert (site / "index.html").is_file() and (site / "search" / "search_index.json").is_file()


def test_the_api_reference_is_generated_from_the_docstrings(built):
    site, _ = built
    pipeline = (site / "reference" / "pipeline" / "index.html").read_text()
    assert "SceneAdaptPipeline" in pipeline and "from_checkpoints" in pipeline and "Motion" in pipeline
    adapters = (site / "reference" / "adapters" / "index.html").read_text()
    assert "register_adapter" in adapters and "CaKeyConfig" in adapters


def test_the_site_fetches_nothing_from_outside(built):
    site, _ = built
    index = (site / "index.html").read_text()
    assert "fonts.googleapis" not in index and "fonts.gstatic" not in index  # theme.font: false


def test_every_docs_page_is_in_the_navigation():
    nav = (ROOT / "mkdocs.yml").read_text()
    pages = sorted(str(p.relative_to(ROOT / "docs")) for p in (ROOT / "docs").rglob("*.md"))
    missing = [p for p in pages if f" {p}" not in nav]
    assert not missing, f"docs pages not in mkdocs.yml's nav: {missing}"


def test_the_architecture_page_draws_the_floors_the_import_test_holds():
    from test_import_graph import FLOORS

    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text[text.index("## The floors"):text.index("## The data path")]
    drawn: dict[int, set[str]] = {}
    for floor, rooms in re.findall(r"^\| (\d+) \| ([^|]+) \|", table, re.M):
        drawn.setdefault(int(floor), set()).update(re.findall(r"`([\w_]+)`", rooms))
    assert drawn == dict(enumerate(FLOORS))


def test_the_architecture_page_names_what_each_package_imports():
    """The floors table's last column is the code's imports: every room a package imports (the leaves of the
    two bottom floors summed up as "leaves") and nothing it does not."""
    from test_import_graph import FLOORS, _graph, _room

    leaves = FLOORS[-2] | FLOORS[-1]
    code: dict[str, set[str]] = {}
    for module, targets in _graph().items():
        code.setdefault(_room(module), set()).update(_room(t) for t in targets if _room(t) != _room(module))
    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text[text.index("## The floors"):text.index("## The data path")]
    wrong = []
    for rooms, imports in re.findall(r"^\| \d+ \| ([^|]+) \|[^|]+\| ([^|]+) \|", table, re.M):
        names = re.findall(r"`([\w_]+)`", rooms)
        if set(names) & leaves:
            continue  # the leaves' row: each imports errors at most
        drawn = set(re.findall(r"[\w_]+", imports.replace("`", ""))) - {"and", "the", "leaves"} - leaves
        for name in names:
            real = code.get(name, set()) - leaves
            if drawn != real:
                wrong.append(f"{name}: page {sorted(drawn)}, code {sorted(real)}")
    assert not wrong, "\n".join(wrong)


def _headings(page: Path) -> list[str]:
    return [line.lstrip("#").strip() for line in page.read_text().splitlines() if line.startswith("#")]


def _facts_sections() -> set[str]:
    """Every §N the facts page has: its numbered headings (``## 2.``, ``### 2.1``) and the numbered items of a
    numbered section (``8.2``: item 2 of ``## 8. Cautions``)."""
    found, current = set(), None
    for line in (ROOT / "docs" / "facts.md").read_text().splitlines():
        if line.startswith("#"):
            number = line.lstrip("#").split()[0].rstrip(".")
            current = number if number[:1].isdigit() else None
            if current:
                found.add(current)
        elif current and (item := re.match(r"(\d+)\. ", line)):
            found.add(f"{current}.{item.group(1)}")
    return found


def test_the_sections_the_code_cites_exist():
    """``docs/<page>.md, "<section>"`` and ``docs/facts.md §N`` in the code and the docs, and
    ``benchmarks/RESULTS.md, "<title>"`` anywhere, name a page and a heading that are there (a heading
    may go on past the cited words: "No guidance at the pure-noise step (the demo recipes)")."""
    cite = re.compile(r'docs/([\w/]+)\.md,? "([^"<]+)"')
    section = re.compile(r"docs/facts\.md((?:,? ?§[\d.]+(?:,? (?:and )?)?)+)")
    files = [p for d in ("src", "tests", "benchmarks", "scripts") for p in (ROOT / d).rglob("*.py")]
    files += [ROOT / "README.md", *(ROOT / "docs").rglob("*.md")]
    facts, missing = _facts_sections(), []
    for path in files:
        text = path.read_text()
        for page, heading in cite.findall(text):
            heading = re.sub(r"\s*\n\s*#?\s*", " ", heading)  # a citation wrapped over comment lines
            target = ROOT / "docs" / f"{page}.md"
            if not target.is_file() or not any(h.startswith(heading) for h in _headings(target)):
                missing.append(f"{path.relative_to(ROOT)}: docs/{page}.md, {heading!r}")
        for refs in section.findall(text):
            missing += [f"{path.relative_to(ROOT)}: docs/facts.md §{n}" for n in re.findall(r"§([\d.]+)", refs)
                        if n.rstrip(".") not in facts]
    results = _headings(ROOT / "benchmarks" / "RESULTS.md")
    recipes = list((ROOT / "recipes").rglob("*.yaml"))
    for path in [*files, *recipes]:  # code, recipes and pages cite measurements by title
        for title in re.findall(r'RESULTS\.md`?[,:]?\s+(?:#\s*)?\(?"([^"{<]+)"', path.read_text()):
            title = re.sub(r"\s+", " ", re.sub(r"\s+#\s+", " ", title))  # a title wrapped over comment lines
            if not any(h.startswith(title) for h in results):
                missing.append(f"{path.relative_to(ROOT)}: benchmarks/RESULTS.md, {title!r}")
    assert not missing, "\n".join(missing)
