"""MkDocs hooks of tdcr's documentation site (``hooks:`` in ``mkdocs.yml``).

* **API pages.** A page under ``api/`` that holds the line ``::: tdcr.<package>`` gets, in its
  place, the package's docstring and one mkdocstrings block per module of that package, found
  on disk at build time: a module added to a stage appears in the docs without an edit here.
* **The benchmark results.** ``benchmarks/RESULTS.md`` and ``benchmarks/figures/*.png`` are
  part of the site at the same paths (``benchmarks/...``), so a page's link to
  ``../benchmarks/RESULTS.md#...`` works both on the repository's file view and on the site,
  and the build checks it (and its anchor) like every other link.
* **The README's links.** ``README.md`` is not a page of the site, but its relative links are
  checked here: every file must exist and every ``#anchor`` into a Markdown file must be one
  of that file's headings (GitHub's slugs). A broken one is a warning, so ``mkdocs build
  --strict`` (``make docs``) fails on it.

Nothing here needs the network.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

import markdown
from mkdocs.plugins import get_plugin_logger
from mkdocs.structure.files import File, Files

log = get_plugin_logger("tdcr")

ROOT = Path(__file__).resolve().parents[2]
MIRRORED = ("benchmarks/RESULTS.md", "benchmarks/figures/*.png")
"""Files outside ``docs/`` that are part of the site, as glob patterns relative to the repository."""

API_LINE = re.compile(r"^::: (tdcr\.[a-z_]+)\s*$", re.MULTILINE)
LINK = re.compile(r"(!?\[[^\]]*\]\()([^)\s]+)(\))")
FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def mirrored_files() -> list[str]:
    """The repository-relative paths of the files outside ``docs/`` that the site includes."""
    return sorted(str(p.relative_to(ROOT)) for pattern in MIRRORED for p in ROOT.glob(pattern))


def on_files(files: Files, config) -> Files:
    """Add the mirrored files to the site at their repository paths."""
    for relative in mirrored_files():
        files.append(File.generated(config, relative, abs_src_path=str(ROOT / relative)))
    return files


def api_block(package: str) -> str:
    """The package's docstring, then every module of the package, in file-name order (a module: itself)."""
    folder = ROOT.joinpath(*package.split("."))
    if not (folder / "__init__.py").exists():  # a module: mkdocstrings renders it as it is
        return f"::: {package}\n"
    modules = sorted(p.stem for p in folder.glob("*.py") if p.stem != "__init__")
    lines = [f"::: {package}", "    options:", "      show_root_heading: false", "      members: false", ""]
    for module in modules:
        lines += [f"::: {package}.{module}", ""]
    return "\n".join(lines)


def repository_link(target: str, page_file: Path) -> str | None:
    """The site path (relative to the page) of a link that leaves ``docs/`` for a mirrored file."""
    path, _, anchor = target.partition("#")
    if not path or "://" in path or path.startswith(("/", "mailto:")):
        return None
    resolved = (page_file.parent / path).resolve()
    docs = ROOT / "docs"
    if resolved.is_relative_to(docs) or not resolved.is_relative_to(ROOT):
        return None
    relative = str(resolved.relative_to(ROOT))
    if relative not in mirrored_files():
        return None
    page_dir = page_file.parent.relative_to(docs)
    up = "../" * len(page_dir.parts)
    return up + relative + (f"#{anchor}" if anchor else "")


def on_page_markdown(source: str, page, config, files) -> str:
    """Expand the API pages' package lines and point links into the repository at the mirror."""
    if page.file.src_uri.startswith("api/"):
        source = API_LINE.sub(lambda m: api_block(m.group(1)), source)
    if page.file.abs_src_path and Path(page.file.abs_src_path).is_relative_to(ROOT / "docs"):
        page_file = Path(page.file.abs_src_path)

        def rewrite(match: re.Match) -> str:
            new = repository_link(match.group(2), page_file)
            return match.group(0) if new is None else match.group(1) + new + match.group(3)

        source = LINK.sub(rewrite, source)
    return source


def slug(text: str) -> str:
    """GitHub's anchor of a heading (the same as ``pymdownx.slugs.slugify(case="lower")``)."""
    rendered = html.unescape(re.sub(r"</?[^>]*>", "", markdown.markdown(text))).strip().lower()
    return re.sub(r"[^\w\- ]", "", rendered).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors of a Markdown file's headings as GitHub makes them (duplicates get -1, -2, ...)."""
    seen: dict[str, int] = {}
    found = set()
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        match = None if fenced else HEADING.match(line)
        if match:
            base = slug(match.group(2))
            count = seen.get(base, 0)
            seen[base] = count + 1
            found.add(base if count == 0 else f"{base}-{count}")
    return found


def link_problems(path: Path) -> list[str]:
    """Every relative link of a Markdown file that names a missing file or heading."""
    problems = []
    fenced = False
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if fenced:
            continue
        for match in LINK.finditer(re.sub(r"`[^`]*`", "", line)):
            target = match.group(2)
            if "://" in target or target.startswith("mailto:"):
                continue
            file_part, _, anchor = target.partition("#")
            linked = (path.parent / file_part).resolve() if file_part else path
            where = f"{path.relative_to(ROOT)}:{number}"
            if not linked.exists():
                problems.append(f"{where} links to {target}: no such file")
            elif anchor and linked.suffix == ".md" and anchor not in anchors(linked):
                problems.append(f"{where} links to {target}: no such heading in {linked.name}")
    return problems


def on_post_build(config) -> None:
    """Check the README's relative links (the site's own links MkDocs checks itself)."""
    for problem in link_problems(ROOT / "README.md"):
        log.warning(problem)
