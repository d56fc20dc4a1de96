"""Names of a package imported on first use (PEP 562), so that ``import pmbc`` stays cheap.

A sweep's worker process imports only what computing a chunk needs (numpy,
pyarrow, the compiled kernels and the model core): the identification's
``scipy.optimize``, the summary's pandas and the certificate's branch and
bound are imported when a name of theirs is first used. Every lazy name is
in its package's ``__all__`` and ``dir()``, and resolves to the same object as
an eager import would.
"""

from __future__ import annotations

import importlib
from typing import Callable


def lazy_names(namespace: dict, table: dict[str, str]) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for a package whose names in ``table`` load on first use.

    Parameters
    ----------
    namespace : dict
        The package's ``globals()``; a loaded name is stored there, so later
        uses do not come back here.
    table : dict
        ``{name: module}``: ``module`` is relative to the package (``".summary"``);
        a name equal to the module's last part is the module itself.

    Returns
    -------
    tuple of callable
        The module-level ``__getattr__`` and ``__dir__`` of the package.
    """
    package = namespace["__name__"]

    def __getattr__(name: str):
        where = table.get(name)
        if where is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module = importlib.import_module(where, package)
        value = module if where.rsplit(".", 1)[-1] == name else getattr(module, name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(table))

    return __getattr__, __dir__
