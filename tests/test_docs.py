"""API docs: every public entry point in ``shbake.__all__`` (and every public method of its
classes) documents its Parameters, Returns and Raises in numpydoc form, parsed by numpydoc's
own parser; docs/api.md is exactly what ``help()`` shows (``python -m shbake.apidoc``) and
docs/benchmarks.md the newest saved bench run.  The README is a front door: at most 200 lines of
at most 100 characters, its set-up commands the ones ``.ci/run`` runs, its links live; no page
names an issue."""

import builtins
import inspect
import glob
import os
import re
import types

import pytest

import shbake
from tests.helpers import ROOT, snippet

docscrape = pytest.importorskip("numpydoc.docscrape", reason="numpydoc is in the test extra")


def _entry_points():
    for name in shbake.__all__:
        obj = getattr(shbake, name)
        if isinstance(obj, (types.ModuleType, str)):
            continue
        if inspect.isclass(obj):
            if issubclass(obj, BaseException):
                continue
            yield name, obj, True
            for mname, m in vars(obj).items():  # getattr: an override inherits its base's doc
                if not mname.startswith("_") and inspect.isfunction(m):
                    yield f"{name}.{mname}", getattr(obj, mname), False
        else:
            yield name, obj, False


def _names(section):
    return {n.strip("*") for p in section for n in p.name.replace(" ", "").split(",")}


@pytest.mark.parametrize("name,obj,is_class", list(_entry_points()), ids=lambda v: v if isinstance(v, str) else "")
def test_numpydoc_sections(name, obj, is_class):
    sig = inspect.signature(obj)
    params = [p for p, v in sig.parameters.items()
              if p != "self" and v.kind not in (v.VAR_POSITIONAL, v.VAR_KEYWORD)]
    doc = docscrape.ClassDoc(obj) if is_class else docscrape.FunctionDoc(obj)
    missing = [p for p in params if p not in _names(doc["Parameters"])]
    assert not missing, f"{name}: Parameters does not document {missing}"
    if not is_class:
        returns_none = sig.return_annotation in (None, "None")
        assert doc["Returns"] or returns_none, f"{name}: no Returns section"
        assert doc["Raises"], f"{name}: no Raises section"
    for exc in doc["Raises"]:  # every exception named in Raises exists
        kind = exc.type.split(".")[-1]
        assert kind == "None" or hasattr(shbake, kind) or hasattr(builtins, kind), \
            f"{name}: Raises names unknown {exc.type}"


def test_exceptions_and_modules_have_docstrings():
    for name in shbake.__all__:
        obj = getattr(shbake, name)
        if isinstance(obj, types.ModuleType) or (inspect.isclass(obj) and issubclass(obj, BaseException)):
            assert (obj.__doc__ or "").strip(), name


def _read(path):
    with open(os.path.join(ROOT, path), encoding="utf-8") as fh:
        return fh.read()


def test_api_page_is_what_help_shows():
    from shbake.apidoc import markdown

    assert markdown() in _read("docs/api.md"), \
        "docs/api.md is stale: paste `python -m shbake.apidoc`"


def test_benchmark_table_is_the_newest_saved_run():
    """docs/benchmarks.md's table is generated from the newest bench/results/<date>.json
    (``python bench/readme_table.py``), never typed: a bench run that is saved without the
    page following it fails here."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("readme_table", os.path.join(ROOT, "bench", "readme_table.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    page = _read("docs/benchmarks.md")
    assert mod.markdown() in page
    assert os.path.basename(mod.newest())[:-len(".json")] in page  # the run's date is named


def test_architecture_names_the_console_script_pyproject_installs():
    """The README once named ``shbake.cli:main`` after the console script had become
    ``shbake.cli:run``: the entry it names is read from pyproject.toml here."""
    import tomllib

    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        entry = tomllib.load(fh)["project"]["scripts"]["shbake"]
    assert f"the console script is `{entry}`" in _read("docs/architecture.md")
    module, _, func = entry.partition(":")
    assert callable(getattr(__import__(module, fromlist=[func]), func))


def test_readme_is_a_front_door():
    lines = _read("README.md").splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines"
    long = [i + 1 for i, line in enumerate(lines) if len(line) > 100]
    assert not long, f"README.md lines over 100 characters: {long}"


def test_ci_runs_the_readme_set_up_commands_verbatim():
    """Both set-up commands, in the README's order: the install (and a bake), then the test
    installation and the test run, line breaks and all."""
    ci = _read(".ci/run")
    install, tests = snippet("README.md", "setup-install"), snippet("README.md", "setup-test")
    assert install.startswith("apt-get update && apt-get install -y libllvm19 && pip install .")
    assert tests.rstrip().endswith("python3 -m pytest -q")
    assert install in ci and tests in ci and ci.index(install) < ci.index(tests)


def _pages():
    return ["README.md"] + sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "docs", "*.md")))


def test_docs_pages_are_there_and_name_no_issue():
    pages = _pages()
    for need in ("guide", "engines", "conventions", "validation", "benchmarks", "api",
                 "architecture", "bad-input"):
        assert f"docs/{need}.md" in pages, need
    for page in pages:
        text = _read(page)
        found = re.findall(r"(?i)\bissues?\b|#\d+\b", text)
        assert not found, f"{page} names an issue: {found}"


def test_links_between_pages_resolve():
    for page in _pages():
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", _read(page)):
            path = os.path.normpath(os.path.join(ROOT, os.path.dirname(page), target))
            assert os.path.exists(path), f"{page} links to missing {target}"


def test_readme_picture_is_a_small_png():
    path = os.path.join(ROOT, "docs", "sheet.png")
    with open(path, "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.path.getsize(path) < 200_000
    assert "](docs/sheet.png)" in _read("README.md")


def test_test_files_the_docs_name_exist():
    """A page that sends a reader to tests/test_x.py names a file that is there (test files
    get renamed after the module they test)."""
    for page in _pages():
        for name in set(re.findall(r"\btest_[a-z0-9_]+\.py\b", _read(page))):
            assert os.path.exists(os.path.join(ROOT, "tests", name)), f"{page} names {name}"
