"""The API list of ``docs/api.md``, generated from the docstrings ``help()`` shows.

``python -m shbake.apidoc`` prints it; ``tests/test_docs.py`` checks that ``docs/api.md`` holds
exactly this text, so the page cannot drift from the code.  One line per public name of
:data:`shbake.__all__`: its signature and the first line of its docstring; a module's main
functions (:data:`MODULE_FUNCTIONS`) follow its line.
"""

from __future__ import annotations

import inspect
import types

import shbake


#: Functions of a public module listed under it (their name alone would shadow the module).
MODULE_FUNCTIONS = {"export": ("export", "write"), "ibl": ("write",),
                    "fit": ("fit", "write_fit", "write_sheet")}


def signature(obj) -> str:
    """``(a, b=1, *, c=None)``: the parameters and defaults, without annotations."""
    sig = inspect.signature(obj)
    plain = sig.replace(parameters=[p.replace(annotation=inspect.Parameter.empty)
                                    for p in sig.parameters.values()],
                        return_annotation=inspect.Signature.empty)
    return str(plain).replace("'", '"')


def _summary(obj) -> str:
    doc = inspect.getdoc(obj) or ""
    return " ".join(doc.split("\n\n", 1)[0].split())


def markdown() -> str:
    """The API list (Markdown): ``name(signature)`` and its docstring's summary, per name."""
    rows = []
    for name in shbake.__all__:
        obj = getattr(shbake, name)
        if name == "__version__":
            rows.append(f"- `shbake.__version__`: the version string (`{obj}`)")
        elif isinstance(obj, types.ModuleType):
            rows.append(f"- `shbake.{name}` (module): {_summary(obj)}")
            for fn in MODULE_FUNCTIONS.get(name, ()):
                f = getattr(obj, fn)
                rows.append(f"- `shbake.{name}.{fn}{signature(f)}`: {_summary(f)}")
        elif inspect.isclass(obj) and issubclass(obj, BaseException):
            rows.append(f"- `{name}` (exception): {_summary(obj)}")
        else:
            rows.append(f"- `{name}{signature(obj)}`: {_summary(obj)}")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    print(markdown(), end="")
