"""The documentation site: strict build, every internal link and anchor, the API reference
against ``__all__``, every public name documented, and the built site in headless Chromium
(the index, the API entry of ``ek.simulate``, the site search over http on localhost).

The build runs once per session (``built_site``): MkDocs in strict mode, so any warning
(a broken link or anchor, a tutorial whose code fails, a docstring mkdocstrings cannot
read) fails it; the tutorials' code runs during the build.
"""

from __future__ import annotations

import functools
import http.server
import importlib
import os
import subprocess
import sys
import threading
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

import ehakit

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
#: The packages whose ``__all__`` is public (ehakit's docstring names them); the reference
#: has a page per package: reference/index.html for ehakit, reference/NAME.html otherwise.
PUBLIC = (
    "ehakit",
    "ehakit.params",
    "ehakit.study",
    "ehakit.tuning",
    "ehakit.analysis",
    "ehakit.calibration",
    "ehakit.ident",
    "ehakit.evidence",
    "ehakit.runtime",
    "ehakit.envs",
)
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def _page(package: str) -> str:
    return "reference/index.html" if package == "ehakit" else f"reference/{package[7:]}.html"


def _public_names() -> list[tuple[str, str]]:
    return [(p, n) for p in PUBLIC for n in importlib.import_module(p).__all__]


class _Page(HTMLParser):
    """Ids, links, and the API entries (``h2`` ids) of one built page."""

    def __init__(self) -> None:
        super().__init__()
        self.ids: set[str] = set()
        self.links: list[str] = []
        self.h2_ids: list[str] = []
        self.doc_headings: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
            if tag == "h2":
                self.h2_ids.append(a["id"])
                if "doc-heading" in (a.get("class") or ""):
                    self.doc_headings.append(a["id"])
        if tag == "a" and a.get("href"):
            self.links.append(a["href"])
        if tag in ("link", "script", "img") and (a.get("href") or a.get("src")):
            self.links.append(a.get("href") or a.get("src"))


@functools.cache
def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    return page


@pytest.fixture(scope="session")
def built_site(tmp_path_factory) -> Path:
    site = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    done = subprocess.run(
        [str(BIN / "mkdocs"), "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT, capture_output=True, text=True, env=env, timeout=1200,
    )  # fmt: skip
    assert done.returncode == 0, (done.stdout + done.stderr)[-6000:]
    return site


def test_every_public_name_has_a_docstring():
    """Read as the reference generator reads them (griffe, from the source): every name of
    every public ``__all__`` resolves and carries a docstring."""
    import griffe

    loader = griffe.GriffeLoader(search_paths=[str(ROOT / "src")])
    root = loader.load("ehakit")
    missing = []
    for package, name in _public_names():
        if name == "__version__":
            continue
        obj = root[f"{package[7:]}.{name}" if package != "ehakit" else name]
        target = obj.final_target if obj.is_alias else obj
        if target.docstring is None or not target.docstring.value.strip():
            missing.append(f"{package}.{name}")
    assert missing == []


def test_a_name_without_a_docstring_is_caught(tmp_path):
    """The check above can fail: a package exporting an undocumented function."""
    import griffe

    pkg = tmp_path / "fakepkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('"""A package."""\n\ndef documented():\n    """Yes."""\n\n'
                                     "def bare():\n    pass\n")  # fmt: skip
    mod = griffe.GriffeLoader(search_paths=[str(tmp_path)]).load("fakepkg")
    assert mod["documented"].docstring is not None and mod["bare"].docstring is None


def test_site_builds_strict_and_every_internal_link_and_anchor_resolves(built_site):
    # 404.html links from the site's root whatever the URL that failed (absolute paths).
    pages = sorted(p for p in built_site.rglob("*.html") if p.name != "404.html")
    assert len(pages) > 30
    broken = []
    for path in pages:
        for href in _parse(path).links:
            parts = urlsplit(href)
            if parts.scheme or href.startswith("//") or href.startswith("mailto:"):
                continue
            target = path if not parts.path else (path.parent / unquote(parts.path)).resolve()
            if target.is_dir():
                target = target / "index.html"
            if not target.exists():
                broken.append(f"{path.relative_to(built_site)}: {href} (no such file)")
            elif (
                parts.fragment
                and target.suffix == ".html"
                and unquote(parts.fragment) not in _parse(target).ids
            ):
                broken.append(f"{path.relative_to(built_site)}: {href} (no such anchor)")
    assert broken == []


def test_the_link_check_catches_a_broken_anchor(tmp_path):
    (tmp_path / "a.html").write_text('<h2 id="here">x</h2><a href="a.html#gone">y</a>')
    page = _parse(tmp_path / "a.html")
    assert "gone" not in page.ids and "a.html#gone" in page.links


def test_api_reference_documents_exactly_all(built_site):
    """Every public name has its entry on its package's page, and nothing else has one."""
    for package in PUBLIC:
        page = _parse(built_site / _page(package))
        expected = [f"{package}.{n}" for n in importlib.import_module(package).__all__]
        assert sorted(page.h2_ids) == sorted(expected), package
        documented_here = [
            f"{package}.{n}"
            for n in importlib.import_module(package).__all__
            if package == "ehakit" or getattr(ehakit, n, None) is not getattr(
                importlib.import_module(package), n)
        ]  # fmt: skip
        documented_here = [i for i in documented_here if not i.endswith("__version__")]
        assert sorted(page.doc_headings) == sorted(documented_here), package


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.mark.browser
def test_built_site_renders_in_chromium_and_search_finds_simulate(built_site, chromium_path):
    from playwright.sync_api import sync_playwright

    handler = functools.partial(_Quiet, directory=str(built_site))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{server.server_address[1]}"
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium_path, headless=True,
                                        args=CHROMIUM_ARGS)  # fmt: skip
            page = browser.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"{base}/index.html")
            assert page.title().startswith("ehakit")
            assert page.locator("nav.md-nav").first.is_visible()
            assert "electro-hydrostatic" in page.locator("article").inner_text()
            # The API entry of ek.simulate: its heading, signature and docstring.
            page.goto(f"{base}/reference/index.html#ehakit.simulate")
            entry = page.locator("[id='ehakit.simulate']")
            assert entry.is_visible()
            body = entry.locator("xpath=..").inner_text()  # the entry's doc-object block
            assert "Simulate one closed-loop run" in body and "SimulationError" in body
            # The site search (a web worker over search/search_index.json) finds it.
            page.goto(f"{base}/index.html")
            search = page.locator("input.md-search__input")
            search.click()
            search.fill("simulate_batch")
            results = page.locator(".md-search-result__item")
            results.first.wait_for(timeout=30_000)
            assert results.count() >= 1
            assert "simulate_batch" in page.locator(".md-search-result").inner_text()
            assert errors == []
            browser.close()
    finally:
        server.shutdown()


def test_readme_examples_run(tmp_path, monkeypatch):
    """The README's Python blocks run as written (in order, one namespace)."""
    import re
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    # The README's plug-in leaves the registry as it found it: tests/conftest.py restores it.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the plug-in's step is compiled without the cache
        for code in blocks:
            exec(compile(code, "README.md", "exec"), namespace)
    assert len(namespace["table"]) == 3 and not namespace["table"]["diverged"].any()
    assert "pff" in ehakit.CONTROLLERS
