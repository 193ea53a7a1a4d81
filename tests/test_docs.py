"""API docs: every public entry point in ``shbake.__all__`` (and every public method of its
classes) documents its Parameters, Returns and Raises in numpydoc form, parsed by numpydoc's
own parser; and the README's API section is exactly what ``help()`` shows
(``python -m shbake.apidoc``)."""

import builtins
import inspect
import os
import types

import pytest

import shbake
from tests.helpers import ROOT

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


def test_readme_api_section_is_what_help_shows():
    from shbake.apidoc import markdown

    readme = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    assert markdown() in readme, "README's API section is stale: paste `python -m shbake.apidoc`"


def test_readme_benchmark_table_is_the_newest_saved_run():
    """The Benchmarks table is generated from the newest bench/results/<date>.json
    (``python bench/readme_table.py``), never typed: a bench run that is saved without the
    README following it fails here."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("readme_table", os.path.join(ROOT, "bench", "readme_table.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    readme = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    assert mod.markdown() in readme
    assert os.path.basename(mod.newest())[:-len(".json")] in readme  # the run's date is named


def test_readme_names_the_console_script_pyproject_installs():
    """The README once named ``shbake.cli:main`` after the console script had become
    ``shbake.cli:run``: the entry it names is read from pyproject.toml here."""
    import tomllib

    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        entry = tomllib.load(fh)["project"]["scripts"]["shbake"]
    readme = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    assert f"the console script is `{entry}`" in readme
    module, _, func = entry.partition(":")
    assert callable(getattr(__import__(module, fromlist=[func]), func))
