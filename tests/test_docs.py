"""The documentation stands alone: a strict build whose equations render from KaTeX files
served with the site, no reference to files outside the repository, and links that work when
the built site is opened from disk (``use_directory_urls: false``).

One ``mkdocs build --strict`` (a few seconds) is shared by the module.
"""

import html
import os
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[1]

# What the repository must not cite: the developers' notes (as "<name>.md", "<name> section 7",
# "<name> 7", also across a line break) and the folder beside the repository that holds them.
# The patterns are built from pieces so that this file, which is scanned too, does not match
# itself.
_NOTES = "SP" + "EC"
_OUTSIDE = r"\.\." + "/" + "shared"
FORBIDDEN = re.compile(rf"\b{_NOTES}(?:\.md\b|\s+(?:section|sec\.|§)|\s+\d)|{_OUTSIDE}")
SCANNED = ("docs", "ptsmc_jax", "experiments", "benchmarks", "tests", "README.md")
SKIPPED_DIRS = {"__pycache__", ".pytest_cache", ".ruff_cache", "results"}


class _Links(HTMLParser):
    """Collects ``(tag, attribute, value)`` of every href and src of a page."""

    def __init__(self):
        super().__init__()
        self.links: list[tuple[str, str, str]] = []

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("href", "src") and value is not None:
                self.links.append((tag, name, value))


def _links(page: Path) -> list[tuple[str, str, str]]:
    parser = _Links()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser.links


def _is_external(url: str) -> bool:
    parts = urlsplit(url)
    return bool(parts.scheme or parts.netloc) or url.startswith("//")


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The site built with the project's mkdocs (the interpreter running the tests)."""
    out = tmp_path_factory.mktemp("site")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    return out


def _pages(site: Path) -> list[Path]:
    # 404.html is only ever served by a web server, from the site's root, so mkdocs writes it
    # with root-absolute links; every other page must work from disk.
    return [page for page in sorted(site.rglob("*.html")) if page.name != "404.html"]


@pytest.mark.slow  # builds the site (mkdocs)
@pytest.mark.parametrize(
    "name", ["theory.html", "equations.html", "manipulators.html", "numerics.html"]
)
def test_math_pages_have_rendered_math(site, name):
    text = (site / name).read_text(encoding="utf-8")
    spans = re.findall(r'<(span|div) class="arithmatex">', text)
    assert len(spans) >= 20, f"{name}: only {len(spans)} arithmatex math elements"
    if name == "theory.html":
        assert '<div class="arithmatex">' in text, "theory.html: no display math"
    # No dollar sign left over outside math and code: a formula that arithmatex did not pick
    # up would show its TeX source.
    body = text[text.index('<article class="md-content__inner') :]
    body = body[: body.index("</article>")]
    for pattern in (
        r'<(span|div) class="arithmatex">.*?</\1>',
        r"<code\b.*?</code>",
        r"<pre\b.*?</pre>",
    ):
        body = re.sub(pattern, "", body, flags=re.S)
    leftover = [m.start() for m in re.finditer(r"\$", html.unescape(re.sub(r"<[^>]+>", "", body)))]
    assert not leftover, f"{name}: unrendered '$' in the text"


@pytest.mark.slow  # builds the site (mkdocs)
def test_katex_is_local_and_referenced_relatively(site):
    needed = {
        "javascripts/katex/katex.min.js",
        "javascripts/katex/contrib/auto-render.min.js",
        "javascripts/katex-init.js",
        "javascripts/katex/katex.min.css",
    }
    for page in _pages(site):
        text = page.read_text(encoding="utf-8")
        assert not re.search(r"https?://[^\"'\s]*katex", text, re.I), f"{page}: KaTeX from a URL"
        found = set()
        for _, _, url in _links(page):
            if "katex" not in url:
                continue
            assert not _is_external(url) and not url.startswith("/"), f"{page}: {url}"
            target = (page.parent / unquote(urlsplit(url).path)).resolve()
            assert target.is_file(), f"{page}: {url} does not exist in the built site"
            found.add(target.relative_to(site.resolve()).as_posix())
        assert needed <= found, f"{page.relative_to(site)} lacks {sorted(needed - found)}"
    # Every font the stylesheet names is served beside it (only woff2 files are vendored).
    css = site / "javascripts/katex/katex.min.css"
    fonts = re.findall(r"url\(([^)]+)\)", css.read_text(encoding="utf-8"))
    assert fonts
    missing = [url for url in fonts if not (css.parent / url.strip("'\"")).is_file()]
    assert not missing, f"fonts named by katex.min.css but not in the site: {missing}"


def _ids(page: Path, cache: dict[Path, set[str]]) -> set[str]:
    if page not in cache:
        cache[page] = set(re.findall(r'\bid="([^"]+)"', page.read_text(encoding="utf-8")))
    return cache[page]


@pytest.mark.slow  # builds the site (mkdocs)
def test_internal_links_work_from_disk(site):
    """Links between pages end in .html and point at files (never at folders) and at
    anchors that exist."""
    bad, ids = [], {}
    for page in _pages(site):
        for tag, attribute, url in _links(page):
            if _is_external(url) or url.startswith(("mailto:", "data:", "javascript:")):
                continue
            parts = urlsplit(url)
            path = unquote(parts.path)
            target = (page.parent / path).resolve() if path else page.resolve()
            if parts.fragment and target.suffix == ".html" and target.is_file():
                if unquote(parts.fragment) not in _ids(target, ids):
                    bad.append(f"{page.relative_to(site)}: {url!r} names a missing anchor")
            if not path:
                continue
            where = f"{page.relative_to(site)}: <{tag} {attribute}={url!r}>"
            if path.startswith("/"):
                bad.append(f"{where} is root-absolute")
            elif target.is_dir() or path.endswith("/"):
                bad.append(f"{where} points at a folder")
            elif not target.is_file():
                bad.append(f"{where} does not exist")
            elif tag == "a" and target.suffix not in (".html", ".png", ".json", ".csv", ".svg"):
                bad.append(f"{where} does not end in .html")
    assert not bad, "\n".join(bad[:20])


@pytest.mark.slow  # builds the site (mkdocs)
def test_theory_is_in_the_navigation(site):
    links = {url for tag, _, url in _links(site / "index.html") if tag == "a"}
    assert "theory.html" in links
    assert "api/simulate.html" in links


def _text_files():
    for entry in SCANNED:
        path = ROOT / entry
        files = [path] if path.is_file() else sorted(path.rglob("*"))
        for file in files:
            if not file.is_file() or SKIPPED_DIRS & set(file.relative_to(ROOT).parts):
                continue
            data = file.read_bytes()
            if b"\0" in data[:8192]:
                continue  # binary (figures, fonts)
            yield file, data.decode("utf-8", errors="replace")


def test_no_reference_to_files_outside_the_repository():
    hits = []
    for file, text in _text_files():
        lines = text.splitlines()
        for match in FORBIDDEN.finditer(text):
            number = text.count("\n", 0, match.start()) + 1
            hits.append(f"{file.relative_to(ROOT)}:{number}: {lines[number - 1].strip()[:100]}")
    assert not hits, (
        f"{len(hits)} lines cite the developers' notes or a path outside the repository; "
        "write the mathematics into docs/theory.md and link to it instead:\n" + "\n".join(hits)
    )
