"""Accelerators beyond the built-in ones: trees built in Python, and plugins from other packages.

    tr.register_accelerator(name, build, params=None, doc="")

`build(bounds, params)` gets `bounds`, an (N, 2, 3) float64 array of each primitive's lo and hi
exactly as the C core sees them (inf or NaN for unbounded primitives), and the checked
parameters (a dict with every parameter). It returns a `Tree`; the core checks it and
traverses it in C, nearer child first, with the scene's own primitive tests, counters and
threads. `params` maps each parameter's name to its default, or to (default, lo, hi) for a
number with a range, or to (default, [choice, ...]) for a choice.

Plugins: a package names a PyCapsule holding a `tr_plugin` (tracer/accel.h, the folder is
`tracer.get_include()`) in the entry-point group `tracer.accelerators`; `import tracer` loads
them all (docs/adding-an-accelerator.md).
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import numpy as np

from . import _core

ENTRY_POINT_GROUP = "tracer.accelerators"
_TYPES = {"int": 0, "real": 1, "choice": 2}
_python_builds: dict = {}        # name -> build function
_plugins: dict = {}              # name -> (capsule, package): keeps the plugin's table alive


@dataclass(frozen=True)
class Tree:
    """A binary tree in the flat layout: node 0 is the root; node i is a leaf holding
    prims[first[i]:first[i] + count[i]] when count[i] > 0, else an inner node whose children
    are first[i] and first[i] + 1 (both after i). lo, hi: (M, 3) node boxes."""
    lo: np.ndarray
    hi: np.ndarray
    first: np.ndarray
    count: np.ndarray
    prims: np.ndarray

    def __post_init__(self):
        def arr(name, dtype, shape):
            a = np.asarray(getattr(self, name))
            if dtype is np.int64 and a.size and not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"Tree {name} must be integers, got dtype {a.dtype}")
            a = np.ascontiguousarray(a, dtype=dtype)
            if a.ndim != len(shape) or any(s is not None and a.shape[k] != s for k, s in enumerate(shape)):
                want = ", ".join("M" if s is None else str(s) for s in shape)
                raise ValueError(f"Tree {name} must have shape ({want}{',' if len(shape) == 1 else ''}), "
                                 f"got {a.shape}")
            object.__setattr__(self, name, a)
        arr("lo", np.float64, (None, 3))
        arr("hi", np.float64, (None, 3))
        arr("first", np.int64, (None,))
        arr("count", np.int64, (None,))
        arr("prims", np.int64, (None,))
        m = len(self.lo)
        for name in ("hi", "first", "count"):
            if len(getattr(self, name)) != m:
                raise ValueError(f"Tree {name} has {len(getattr(self, name))} nodes, lo has {m}")


def _param_defs(params) -> list:
    defs = []
    for name, spec in (params or {}).items():
        if not isinstance(name, str):
            raise ValueError(f"params: names must be strings, got {name!r}")
        choices, lo, hi = None, -np.inf, np.inf
        if isinstance(spec, tuple) and len(spec) == 2 and isinstance(spec[1], (list, tuple)):
            default, options = spec
            if not options or not all(isinstance(c, str) and c and "|" not in c for c in options) \
                    or default not in options:
                raise ValueError(f"params[{name!r}]: a choice is (default, [choice, ...]) with "
                                 f"the default among the choices, got {spec!r}")
            kind, choices, default = "choice", "|".join(options), list(options).index(default)
        else:
            if isinstance(spec, tuple) and len(spec) == 3:
                default, lo, hi = spec
            elif isinstance(spec, tuple):
                raise ValueError(f"params[{name!r}] must be a default, (default, lo, hi) or "
                                 f"(default, [choices]), got {spec!r}")
            else:
                default = spec
            if isinstance(default, bool) or not isinstance(default, (int, float, np.integer, np.floating)):
                raise ValueError(f"params[{name!r}]: the default must be a number, got {default!r}")
            kind = "int" if isinstance(default, (int, np.integer)) else "real"
        defs.append((name, _TYPES[kind], float(default), float(lo), float(hi), choices, ""))
    return defs


def register_accelerator(name: str, build, params: dict | None = None, doc: str = "") -> None:
    """Registers an accelerator built in Python: `build(bounds, params) -> Tree`. The name then
    works everywhere a built-in one does (scene.intersect/occluded/build, tr.render,
    tr.accelerators(), tr.accelerator_params()). A taken name raises ValueError."""
    if not callable(build):
        raise ValueError(f"build must be callable, got {build!r}")
    if not isinstance(name, str):
        raise ValueError(f"name must be a string, got {name!r}")
    if not isinstance(doc, str):
        raise ValueError(f"doc must be a string, got {doc!r}")
    _core.register_python(name, doc, _param_defs(params))
    _python_builds[name] = build


def counter_names(name: str) -> tuple:
    """Names of an accelerator's own per-ray counters (hits.counters), in order."""
    for acc, _doc, _origin, _params, counters in _core.accelerators():
        if acc == name:
            return counters
    return ()


def python_build(name: str):
    """The build function of a Python-built accelerator, or None for the others."""
    return _python_builds.get(name)


def build_tree(core, name: str, params: dict, bounds: np.ndarray):
    """Runs a Python build and hands its tree to the core: (capsule, stats)."""
    full = _core.params(name, params)
    if len(bounds) == 0:
        tree = Tree(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64),
                    np.zeros(0, np.int64))
    else:
        tree = _python_builds[name](bounds.copy(), full)
        if not isinstance(tree, Tree):
            raise ValueError(f"accelerator {name!r}: build must return a tracer.Tree, got "
                             f"{type(tree).__name__}")
    return _core.tree_build(core, tree.lo, tree.hi, tree.first, tree.count, tree.prims)


def register_plugin(capsule, package: str) -> None:
    """Registers a tr_plugin capsule (what the entry points load); ValueError names the package."""
    name = _core.register_plugin(capsule, f"package {package}")
    _plugins[name] = (capsule, package)


def load_plugins() -> None:
    """Loads every entry point of the group tracer.accelerators. A plugin that fails (import
    error, ABI mismatch, taken name, malformed table) is skipped with a RuntimeWarning naming
    its package, or raises RuntimeError when TRACER_STRICT_PLUGINS is set."""
    from importlib.metadata import entry_points
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        package = ep.dist.name if ep.dist is not None else ep.value
        try:
            register_plugin(ep.load(), f"{package} (entry point {ep.name} = {ep.value})")
        except Exception as exc:
            message = f"tracer: accelerator plugin from {package} not loaded: {exc}"
            if os.environ.get("TRACER_STRICT_PLUGINS", "").strip().lower() not in ("", "0", "false", "no"):
                raise RuntimeError(message) from exc
            warnings.warn(message, RuntimeWarning, stacklevel=2)


def get_include() -> str:
    """The folder to compile accelerator plugins against: it holds tracer/accel.h."""
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "include")
