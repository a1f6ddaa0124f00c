"""Ahead-of-time compiled build of the simulation kernel, so a run starts without numba.

``rig simulate`` is a short process: importing numba and loading even cached numba functions
costs about half a second, more than a long simulation itself. This module compiles the entry
points of :mod:`sim.model._kernel` once with ``numba.pycc`` into a small extension module
(cached beside numba's cache, keyed by a hash of the kernel source, numba and Python
versions) and loads it with numpy alone afterwards. The compiled code is the same numba
compilation of the same source (no fastmath), so results are the same as the jit path.

``load()`` returns the extension module (``run_packed``, ``step_packed``, ``steady_profile``,
``blade_depths``) or None when it is not built; ``build()`` builds it (about 20 s, once).
``RIG_SIM_KERNEL=njit`` in the environment turns the AOT path off.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import sys
import sysconfig
import tempfile
import warnings
from pathlib import Path
from types import ModuleType

_HERE = Path(__file__).resolve().parent
_SOURCES = ("_kernel.py", "_kernel_layout.py", "_kernel_bitrock.py", "_kernel_aot.py")

SIGNATURES = {
    "run_packed": "i8(f8[::1], i8[::1], f8, i8, i8, f8[:, ::1], i8, i8)",
    "step_packed": "void(f8[::1], i8[::1], f8, i8, f8[:, ::1])",
    "steady_profile": "void(f8, f8, f8, f8[::1], i8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8)",
    "blade_depths": "void(f8, f8, f8[::1], i8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8, f8[::1])",
}

_loaded: ModuleType | None = None


def enabled() -> bool:
    return os.environ.get("RIG_SIM_KERNEL", "auto").lower() != "njit"


def _numba_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("numba")
    except PackageNotFoundError:
        return "none"


def module_name() -> str:
    digest = hashlib.sha256()
    for name in _SOURCES:
        digest.update((_HERE / name).read_bytes())
    digest.update(_numba_version().encode())
    digest.update(sys.version.encode())
    return "_drill_kernel_" + digest.hexdigest()[:12]


def cache_dir() -> Path:
    """Where the extension lives: NUMBA_CACHE_DIR if set, else the package's __pycache__."""
    base = os.environ.get("NUMBA_CACHE_DIR")
    return Path(base) / "sim_model_aot" if base else _HERE / "__pycache__"


def _path() -> Path:
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    return cache_dir() / (module_name() + suffix)


def load() -> ModuleType | None:
    """The compiled extension, or None if it is not built (or the AOT path is off)."""
    global _loaded
    if _loaded is not None:
        return _loaded
    if not enabled():
        return None
    path = _path()
    if not path.is_file():
        return None
    name = path.name.split(".")[0]
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, str(path), loader=loader)
    if spec is None:
        return None
    try:
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
    except ImportError:
        return None
    _loaded = module
    return module


def build() -> ModuleType | None:
    """Compile the extension (once; atomic, so concurrent builders do not clash)."""
    if not enabled():
        return None
    target = _path()
    if target.is_file():
        return load()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from numba.pycc import CC

            from sim.model import _kernel

            name = target.name.split(".")[0]
            with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
                cc = CC(name)  # type: ignore[no-untyped-call]
                cc.output_dir = tmp
                cc.verbose = False
                for fn, sig in SIGNATURES.items():
                    cc.export(fn, sig)(getattr(_kernel, fn).py_func)  # type: ignore[no-untyped-call]
                cc.compile()
                built = next(Path(tmp).glob(name + "*"))
                os.replace(built, target)
        for stale in target.parent.glob("_drill_kernel_*"):  # builds of older sources
            if stale.name != target.name and stale.is_file():
                stale.unlink(missing_ok=True)
    except Exception:
        return None
    return load()
