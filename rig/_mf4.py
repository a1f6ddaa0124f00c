"""python-can's MF4 support loaded when first used, not with ``import can``.

python-can 4 imports ``can.io.mf4`` with ``can`` itself, and that module imports asammdf
(and pandas with it) whenever asammdf is installed, as it is with the ``[mf4]`` extra: about
0.6 s at the start of every process, for ``rig export --format mf4`` alone. So ``import rig``
puts a finder first on ``sys.meta_path`` for ``can.io.mf4`` only (``import rig`` itself does
not import ``can``): when ``can`` is imported, its MF4 module is loaded with asammdf hidden
(python-can's own fallback for a missing asammdf), and ``MF4Writer`` and ``MF4Reader`` load
it when one is first made (:func:`load_mf4`: the module is reloaded in place, so every name
python-can bound to those classes, ``can.MF4Writer``, ``can.Logger``'s and
``can.LogReader``'s ``.mf4``, works as before). Nothing changes when ``can`` or asammdf was
imported before ``rig``, or when asammdf is not installed.
"""

from __future__ import annotations

import functools
import importlib
import importlib.abc
import importlib.machinery
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import Any

_MODULE = "can.io.mf4"


class _DeferringFinder(importlib.abc.MetaPathFinder):
    """Finds ``can.io.mf4`` as the path finder does, with a loader that hides asammdf."""

    def find_spec(self, name: str, path: Sequence[str] | None = None,
                  target: ModuleType | None = None) -> importlib.machinery.ModuleSpec | None:
        if name != _MODULE or "asammdf" in sys.modules:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path, target)
        if spec is None or not hasattr(spec.loader, "exec_module"):
            return None
        spec.loader = _DeferringLoader(spec.loader)
        return spec


class _DeferringLoader(importlib.abc.Loader):
    def __init__(self, loader: Any) -> None:
        self.loader = loader

    def __getattr__(self, name: str) -> Any:  # get_source, get_code ... (tracebacks)
        return getattr(self.loader, name)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self.loader.create_module(spec)  # type: ignore[no-any-return]

    def exec_module(self, module: ModuleType) -> None:
        sys.modules["asammdf"] = None  # type: ignore[assignment]  # python-can's import fails
        try:
            self.loader.exec_module(module)
        finally:
            if "asammdf" in sys.modules and sys.modules["asammdf"] is None:
                del sys.modules["asammdf"]
        if getattr(module, "asammdf", False) is not None:
            return  # a python-can whose MF4 module is not as expected: left alone
        for cls in (getattr(module, "MF4Writer", None), getattr(module, "MF4Reader", None)):
            if isinstance(cls, type):
                _load_on_first_use(cls)


_FINDER = _DeferringFinder()


def defer_mf4() -> None:
    """Until ``can`` is imported: its MF4 module without asammdf, loaded on first use."""
    if _MODULE in sys.modules or "asammdf" in sys.modules or _FINDER in sys.meta_path:
        return
    sys.meta_path.insert(0, _FINDER)


def _load_on_first_use(cls: type) -> None:
    init: Any = cls.__dict__.get("__init__") or getattr(cls, "__init__")  # noqa: B009

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        load_mf4()
        init(self, *args, **kwargs)

    cls.__init__ = __init__  # type: ignore[misc]


def load_mf4() -> None:
    """Load asammdf into python-can's MF4 module now (nothing when it is loaded already or
    asammdf is not installed: python-can's writer then says so itself)."""
    mf4 = sys.modules.get(_MODULE)
    if mf4 is None or getattr(mf4, "asammdf", None) is not None:
        return
    try:
        import asammdf  # noqa: F401
    except ImportError:
        return
    importlib.reload(mf4)  # in place: the old classes' methods read the same globals
