"""The documentation site: built with warnings as errors, offline, and complete against the code.

The lists of what must be documented are read from the code (``docs/_ext/hwks_reference.py``
walks the package, the argparse parsers and the plugin registries); the built site's
inventory ``objects.inv`` says what is documented.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import os
import re
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
NEEDED = ["sphinx", "numpydoc", "myst_nb", "furo"]
MISSING = [m for m in NEEDED if importlib.util.find_spec(m) is None]

pytestmark = pytest.mark.skipif(
    bool(MISSING), reason=f"the docs extra is not installed ({', '.join(MISSING)} missing): "
                          "pip install -e '.[docs]'")

sys.path.insert(0, str(DOCS / "_ext"))
import hwks_reference as ref  # noqa: E402


def read_inventory(path: Path) -> dict[str, set[str]]:
    """``objects.inv`` -> {"py:function": {names}, "std:cmdoption": {...}, ...}."""
    raw = path.read_bytes()
    lines = raw.split(b"\n", 4)
    assert lines[0].startswith(b"# Sphinx inventory version 2"), lines[0]
    body = zlib.decompress(lines[4]).decode()
    out: dict[str, set[str]] = {}
    for line in body.splitlines():
        m = re.match(r"(.+?)\s+(\S+:\S+)\s+(-?\d+)\s+(\S*)\s+(.*)", line)
        if m:
            out.setdefault(m.group(2), set()).add(m.group(1))
    return out


def missing_entries(inv: dict[str, set[str]]) -> list[str]:
    """Everything the code has that the inventory lacks (empty: the site is complete)."""
    py = set().union(*(names for role, names in inv.items() if role.startswith("py:")))
    labels = inv.get("std:label", set())
    options = inv.get("std:cmdoption", set())
    missing = []
    for prog, option in ref.cli_entries():
        slug = prog.replace(" ", "-")
        if option is None and f"cli-{slug}" not in labels:
            missing.append(f"CLI verb {prog!r}")
        elif option is not None and f"{slug}.{option}" not in options:
            missing.append(f"CLI option {prog} {option}")
    for modname in ref.public_modules():
        if modname not in py:
            missing.append(f"module {modname}")
        missing += [f"object {name}" for name in ref.public_objects(modname) if name not in py]
    import hwks_lab

    for name in ref.top_level_names():
        obj = getattr(hwks_lab, name)
        target = (obj.__name__ if inspect.ismodule(obj)
                  else f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}")
        if target not in py:
            missing.append(f"hwks_lab.{name} (documented as {target})")
    for kind, name in ref.plugin_entries():
        if f"plugin-{kind}-{name}" not in labels:
            missing.append(f"{kind} plugin {name!r}")
    return missing


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site built into a temporary folder with ``sphinx-build -W`` (the documented build)."""
    out = tmp_path_factory.mktemp("docs")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
           "-d", str(out / "doctrees"), str(DOCS), str(out / "html")]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=1500)
    return proc, out / "html"


@pytest.fixture(scope="module")
def inventory(site):
    proc, html = site
    if proc.returncode != 0:
        pytest.fail("the docs build failed:\n" + proc.stderr[-6000:])
    return read_inventory(html / "objects.inv")


@pytest.mark.timeout(1800)
def test_site_builds_with_warnings_as_errors(site):
    proc, html = site
    assert proc.returncode == 0, proc.stderr[-6000:]
    assert (html / "index.html").is_file()


def test_every_verb_module_function_class_and_plugin_has_an_entry(inventory):
    assert missing_entries(inventory) == []


def test_the_completeness_check_can_fail(inventory):
    """Taking one item of each kind out of the inventory is reported."""
    verb, option = next((p, o) for p, o in ref.cli_entries() if o is not None)
    kind, name = ref.plugin_entries()[0]
    obj = ref.public_objects("hwks_lab.measure")[0]
    cut = {role: set(names) for role, names in inventory.items()}
    cut["std:cmdoption"].discard(f"{verb.replace(' ', '-')}.{option}")
    cut["std:label"].discard(f"plugin-{kind}-{name}")
    for names in cut.values():
        names.discard(obj)
    found = missing_entries(cut)
    assert f"CLI option {verb} {option}" in found
    assert f"{kind} plugin {name!r}" in found
    assert f"object {obj}" in found


def test_every_plugin_page_shows_its_parameters_and_defaults(site, inventory):
    from hwks_lab import correspondence, descriptors

    _, html = site
    for kind, reg in (("descriptor", descriptors.REGISTRY),
                      ("correspondence", correspondence.REGISTRY)):
        for name, cls in reg.classes().items():
            page = (html / "generated" / "plugins" / f"{kind}-{name}.html").read_text()
            for p in list(inspect.signature(cls.__init__).parameters.values())[1:]:
                assert f"<span class=\"pre\">{p.name}</span>" in page, (name, p.name)
            for preset in getattr(cls, "presets", {}) or {}:
                assert f"<span class=\"pre\">{preset}</span>" in page, (name, preset)


def test_search_index_finds_each_plugin_page(site, inventory):
    _, html = site
    text = (html / "searchindex.js").read_text()
    index = json.loads(text[text.index("(") + 1:text.rindex(")")])
    docnames = index["docnames"]
    # the index holds stemmed words, and the page's search stems the query the same way
    # ("identity" -> "ident"): look a name up as the search box would
    from sphinx.search.en import SearchEnglish

    stem = SearchEnglish({}).stem
    for kind, name in ref.plugin_entries():
        doc = docnames.index(f"generated/plugins/{kind}-{name}")
        hits = index["titleterms"].get(stem(name), index["titleterms"].get(name.lower(), []))
        hits = hits if isinstance(hits, list) else [hits]
        assert doc in hits, f"searching {name!r} does not find its page"


def test_pages_load_nothing_from_the_network(site, inventory):
    _, html = site
    pattern = re.compile(r"<(?:script|link|img)\b[^>]*\b(?:src|href)=\"(?:https?:)?//", re.I)
    offenders = [p.relative_to(html).as_posix() for p in html.rglob("*.html")
                 if pattern.search(p.read_text(errors="replace"))]
    assert offenders == []
    assert not list(html.rglob("*mathjax*")), "equations must not need MathJax"


def test_notebook_pages_show_their_outputs(site, inventory):
    """The notebooks ran at build time: every page has cell outputs, and the figures drawn
    with pyplot are pictures on the pages."""
    _, html = site
    books = sorted((ROOT / "notebooks").glob("*.ipynb"))
    assert len(books) >= 4
    pictures = 0
    for nb in books:
        page = (html / "generated" / "notebooks" / f"{nb.stem}.html").read_text()
        if os.environ.get("HWKS_DOCS_EXECUTE", "cache") != "off":
            assert "cell_output" in page, f"{nb.name}: no outputs on its page"
            pictures += page.count("<img")
        assert "widget-state+json" not in page, f"{nb.name}: widget state embedded"
    if os.environ.get("HWKS_DOCS_EXECUTE", "cache") != "off":
        assert pictures >= len(books) - 1, f"only {pictures} pictures on the notebook pages"


@pytest.mark.browser
@pytest.mark.timeout(300)
def test_navigation_and_search_in_headless_chromium(site, inventory, tmp_path):
    """Open the built site from disk: the sidebar leads to the plugin pages, and the search box
    finds a plugin's page by its name; nothing is fetched from the network."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    chromium = os.environ.get("HWKS_LAB_CHROMIUM", "/usr/bin/chromium")
    if not Path(chromium).is_file():
        pytest.skip(f"no Chromium at {chromium} (apt install chromium, or set HWKS_LAB_CHROMIUM)")
    shots = Path(os.environ.get("HWKS_LAB_SCREENSHOTS", tmp_path))
    _, html = site
    kind, name = ref.plugin_entries()[-1]
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, headless=True,
                                    args=["--no-sandbox", "--disable-background-networking"])
        page = browser.new_page(viewport={"width": 1300, "height": 900})
        remote = []
        page.route(re.compile(r"^https?://"), lambda route: (remote.append(route.request.url),
                                                             route.abort()))
        page.goto((html / "index.html").as_uri())
        page.get_by_role("link", name="Plugins", exact=True).first.click()
        page.wait_for_load_state()
        assert page.url.endswith("generated/plugins/index.html"), page.url
        assert page.locator("h1").first.inner_text().startswith("Plugins")
        page.get_by_role("link", name=name, exact=True).first.click()
        page.wait_for_load_state()
        assert page.locator("h1").first.inner_text().startswith(f"{name} ({kind})")
        page.locator("input[name=q]").first.fill(name)
        page.locator("input[name=q]").first.press("Enter")
        results = page.locator("#search-results a", has_text=f"{name} ({kind})")
        results.first.wait_for(timeout=30000)
        page.screenshot(path=str(shots / "docs_search.png"))
        results.first.click()
        page.wait_for_load_state()
        assert page.url.split("#")[0].endswith(f"generated/plugins/{kind}-{name}.html"), page.url
        page.goto((html / "method.html").as_uri())
        assert page.locator("math").count() > 10, "the equations are not MathML"
        page.screenshot(path=str(shots / "docs_method.png"))
        browser.close()
    assert remote == [], f"the site fetched {remote[:5]}"
