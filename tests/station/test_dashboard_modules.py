"""The dashboard's ES modules as the daemon serves them, without a browser.

The page is native ES modules (no build step): a browser refuses a module served with a
non-JavaScript content type, and a missing file or a misspelt export stops the whole
page. These tests walk the import graph from ``index.html`` over HTTP — every module the
page loads is served with a JavaScript content type, every import names a module of
``station/static`` (relative, nothing from outside the station), every imported name is
exported by that module, and no module is left out of the graph.

The parse is deliberately small (it reads the import/export forms the dashboard uses,
one per statement); the browser tests check that the page actually runs.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import urljoin

import httpx
import pytest

from station.api.routes.dashboard import STATIC_DIR
from station.app import create_app
from station.settings import Settings

ADMIN = "admin-token-dashboard-modules-1"
_SCRIPT = re.compile(r"<script\b([^>]*)>", re.I)
_ATTR = re.compile(r'(\w+)\s*=\s*"([^"]*)"')
_IMPORT = re.compile(r"^\s*import\s+(?:(?P<what>[^;]+?)\s+from\s+)?[\"'](?P<spec>[^\"']+)[\"']",
                     re.M | re.S)
_REEXPORT = re.compile(r"^\s*export\s+(?:\*|\{[^}]*\})\s+from\s+[\"'](?P<spec>[^\"']+)[\"']",
                       re.M)
_EXPORT_DECL = re.compile(r"^export\s+(?:async\s+)?(?:function\*?|const|let|var|class)\s+([\w$]+)",
                          re.M)
_EXPORT_LIST = re.compile(r"^export\s*\{([^}]*)\}", re.M)


def _code(text: str) -> str:
    """The source without block comments and whole-line // comments."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return re.sub(r"^\s*//.*$", "", text, flags=re.M)


def _modules_on_disk() -> set[str]:
    return {p.relative_to(STATIC_DIR).as_posix() for p in Path(STATIC_DIR).rglob("*.js")}


def _exports(code: str) -> set[str]:
    names = set(_EXPORT_DECL.findall(code))
    for group in _EXPORT_LIST.findall(code):
        for item in filter(None, (s.strip() for s in group.split(","))):
            names.add(item.split(" as ")[-1].strip())
    if re.search(r"^export\s+default\b", code, re.M):
        names.add("default")
    return names


def _imports(code: str) -> list[tuple[str, str]]:
    """(what, specifier) per static import; ``what`` is the clause before ``from``."""
    found = [(m["what"] or "", m["spec"]) for m in _IMPORT.finditer(code)]
    return found + [("", m["spec"]) for m in _REEXPORT.finditer(code)]


def _wanted(what: str, code: str) -> tuple[set[str], str | None]:
    """The names an import clause takes, and its namespace alias (``* as ns``) if any."""
    names: set[str] = set()
    ns = re.search(r"\*\s+as\s+(\w+)", what)
    braces = re.search(r"\{([^}]*)\}", what)
    if braces:
        names |= {s.split(" as ")[0].strip() for s in braces.group(1).split(",") if s.strip()}
    default = re.match(r"\s*([A-Za-z_$][\w$]*)\s*(?:,|$)", what)
    if default:
        names.add("default")
    if ns:  # what the module reads off the namespace must exist too
        names |= set(re.findall(rf"(?<![\w$./]){ns.group(1)}\.([\w$]+)", code))
    return names, ns.group(1) if ns else None


@pytest.fixture
async def anon(tmp_path):
    settings = Settings(mode="hardware", var_dir=tmp_path / "var", recipes_dir=tmp_path / "r",
                        warm_kernels=False, admin_token=ADMIN)
    app = create_app(settings, devices={})
    async with app.router.lifespan_context(app):
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app),
                                     base_url="http://station", timeout=10) as c:
            yield c


async def _walk(client: httpx.AsyncClient) -> dict[str, str]:
    """URL path → source of every module reachable from the page (asserting as it goes)."""
    page = await client.get("/")
    assert page.status_code == 200
    scripts = [dict(_ATTR.findall(attrs)) for attrs in _SCRIPT.findall(page.text)]
    assert scripts, "the page loads no script"
    for s in scripts:  # one module graph: no classic scripts beside it, no inline code
        assert s.get("type") == "module" and s.get("src", "").startswith("/static/"), s
    todo = [s["src"] for s in scripts]
    seen: dict[str, str] = {}
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        r = await client.get(path)
        assert r.status_code == 200, f"{path}: {r.status_code}"
        assert r.headers["content-type"].startswith("text/javascript"), (path, r.headers)
        seen[path] = r.text
        for _, spec in _imports(_code(r.text)):
            assert spec.startswith(("./", "../")) and spec.endswith(".js"), (
                f"{path} imports {spec!r}: only relative .js modules of the station")
            target = urljoin(path, spec)
            assert target.startswith("/static/"), f"{path} imports {spec!r} outside /static/"
            todo.append(target)
    return seen


async def test_every_module_is_served_as_javascript_and_every_import_resolves(anon):
    modules = await _walk(anon)
    exports = {path: _exports(_code(text)) for path, text in modules.items()}
    for path, text in modules.items():
        code = _code(text)
        for what, spec in _imports(code):
            target = urljoin(path, spec)
            names, _ = _wanted(what, code)
            missing = names - exports[target]
            assert not missing, f"{path} imports {sorted(missing)} that {target} does not export"
    # The structure the page is built from (issue 13): one store, the API, the stream and
    # a module per panel; the page's two historical URLs stay (bookmarks, caches, tests).
    names = {p.rsplit("/", 1)[1] for p in modules}
    assert {"app.js", "state.js", "api.js", "stream.js", "verdict.js", "viewer.js",
            "filmstrip.js", "teach.js", "sim.js", "chart.js", "replays.js"} <= names, names
    # No module on disk is left out of the graph (a dead copy would drift unnoticed).
    assert {p.removeprefix("/static/") for p in modules} == _modules_on_disk()


async def test_modules_fetch_nothing_from_outside_and_define_no_globals(anon):
    for path, text in (await _walk(anon)).items():
        code = _code(text)
        assert "https://" not in code and "http://" not in code.replace(
            "http://www.w3.org/2000/svg", ""), path
        # State lives in the store module, not on window (a deliberate hook would be named
        # and documented here).
        assert not re.search(r"\bwindow\.\w+\s*=(?!=)", code), path
        assert "use strict" not in code, f"{path}: modules are strict already"


def test_the_walk_reads_what_the_dashboard_writes():
    """The small parser finds the forms used (so the graph test cannot pass vacuously)."""
    code = _code('''/* import { no } from "./comment.js"; */
import { a, b as c } from "./x.js";
import * as store from "./state.js";
import {
  long,
  list,
} from "./y.js";
export function f() { return store.get("k") + store.set; }
export async function g() {}
export const h = 1;
export const $ = (id) => id;
export { i, j as k };
''')
    assert [s for _, s in _imports(code)] == ["./x.js", "./state.js", "./y.js"]
    assert _wanted("{ a, b as c }", code) == ({"a", "b"}, None)
    assert _wanted("* as store", code) == ({"get", "set"}, "store")
    assert _wanted("{\n  long,\n  list,\n}", code)[0] == {"long", "list"}
    assert _exports(code) == {"f", "g", "h", "$", "i", "k"}
