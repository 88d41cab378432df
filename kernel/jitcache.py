"""Keep Numba's on-disk cache of the kernels consistent with their source.

Numba invalidates a cached function only when the file that defines it changes, not when a
function it calls (and inlines) from another module does: after an edit to
``kernel/contacts.py`` the cached ``engine.advance`` would still run the old contact law. Before
the kernels are first imported in a process, :func:`ensure_fresh` hashes the source of every
compiled kernel module (found by :func:`jit_modules` from the source, not listed by hand) and,
when the hash differs from the one recorded beside the cache, deletes the cached kernels so
that they are compiled afresh (once, then cached again).

Under ``NUMBA_CACHE_DIR`` (a cluster's shared or node-local cache) nothing is deleted: the
kernels are cached in ``<NUMBA_CACHE_DIR>/hopperflow-<source hash>/``, so that two checkouts of
different versions sharing one cache directory keep their kernels side by side instead of each
deleting the other's on every start (issue 25) and recompiling. Numba reads the directory from
``numba.core.config.CACHE_DIR`` when a cached function is defined, so :func:`redirect_cache`
points it there when ``kernel`` is imported; the stale kernels of the source tree's own cache
are dropped later, by :func:`ensure_fresh` before the kernels first run (Numba reads a cache
entry only then), so importing ``kernel`` hashes nothing without ``NUMBA_CACHE_DIR``.
"""

from __future__ import annotations

import ast
import hashlib
import os
from functools import lru_cache
from pathlib import Path

KERNEL_DIR = Path(__file__).resolve().parent
JIT_DECORATORS = frozenset({"njit", "jit", "vectorize", "guvectorize", "cfunc"})
_checked = False


def _decorator_name(node: ast.expr) -> str | None:
    if isinstance(node, ast.Call):
        node = node.func
    if isinstance(node, ast.Attribute):  # numba.njit
        return node.attr
    if isinstance(node, ast.Name):
        return node.id
    return None


def _is_compiled(tree: ast.Module) -> bool:
    return any(_decorator_name(d) in JIT_DECORATORS
               for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)
               for d in node.decorator_list)


def _sibling_imports(tree: ast.Module) -> set[str]:
    """Modules of this package that a module imports (``from . import x``, ``from .x import``)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(alias.name for alias in node.names)
    return out


def jit_modules(directory: Path = KERNEL_DIR) -> tuple[str, ...]:
    """Names of the modules in ``directory`` whose source the compiled kernels are built from:
    every module that defines a Numba-compiled function, and every sibling module those import
    (transitively), whose globals (e.g. the slot constants of ``layout``) are frozen into the
    compiled code. Found from the source itself, so that a new compiled module cannot be left
    out (a hand-kept list could miss one and bring back stale cached kernels)."""
    trees = {p.stem: ast.parse(p.read_text(), str(p)) for p in sorted(directory.glob("*.py"))}
    found = {name for name, tree in trees.items() if _is_compiled(tree)}
    todo = list(found)
    while todo:
        for dep in _sibling_imports(trees[todo.pop()]):
            if dep in trees and dep not in found:
                found.add(dep)
                todo.append(dep)
    return tuple(sorted(found))


@lru_cache(maxsize=1)
def _kernel_jit_modules() -> tuple[str, ...]:
    return jit_modules(KERNEL_DIR)


def source_hash() -> str:
    """Hash of the source of every compiled module (:func:`jit_modules`) of the kernel."""
    h = hashlib.sha256()
    for name in _kernel_jit_modules():
        h.update((KERNEL_DIR / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


def load_kernels():
    """The compiled entry points the Python driver calls, ``(advance, bin_walls)``, after
    :func:`ensure_fresh`. Imported here, not at module level, so that importing kernel (or
    campaign, analysis) compiles nothing."""
    ensure_fresh()
    from .engine import advance
    from .neighbours import bin_walls

    return advance, bin_walls


def _is_kernel_cache(path: Path) -> bool:
    # Numba names the cache of a source directory "<dir name>_<sha1 of its path>" (kernel_3690…)
    # under NUMBA_CACHE_DIR and ~/.cache/numba; older releases used the bare name.
    return path.is_dir() and (path.name == "kernel" or path.name.startswith("kernel_"))


def _cache_dirs() -> list[Path]:
    """The caches of this kernel that can hold another source's kernels: the source tree's
    ``__pycache__`` and Numba's per-user cache (both per checkout, whatever their version)."""
    dirs = [KERNEL_DIR / "__pycache__"]
    user = Path.home() / ".cache" / "numba"
    if user.is_dir():
        dirs += [p for p in user.rglob("*") if _is_kernel_cache(p)]
    return dirs


def source_cache_dir(current: str | None = None) -> Path | None:
    """Where the kernels of this source are cached under ``NUMBA_CACHE_DIR`` (None without
    it): one directory per source hash."""
    root = os.environ.get("NUMBA_CACHE_DIR")
    if not root:
        return None
    return Path(root) / f"hopperflow-{current or source_hash()}"


def redirect_cache(current: str | None = None) -> None:
    """Under ``NUMBA_CACHE_DIR``, point Numba at this source's own directory there
    (:func:`source_cache_dir`); nothing to do (and nothing computed) without it. Called when
    ``kernel`` is imported, before any cached function is defined."""
    side_by_side = source_cache_dir(current)
    if side_by_side is not None:
        from numba.core import config

        config.CACHE_DIR = str(side_by_side)


def ensure_fresh() -> None:
    """Drop cached kernels compiled from other sources than the ones on disk now."""
    global _checked
    if _checked:
        return
    _checked = True
    current = source_hash()
    redirect_cache(current)
    compiled = _kernel_jit_modules()
    for cache in _cache_dirs():
        stamp = cache / "hopperflow-kernel-source.txt"
        try:
            if stamp.read_text().strip() == current:
                continue
        except OSError:
            pass
        if not cache.is_dir():
            continue
        for entry in cache.iterdir():
            if entry.name.split(".")[0] in compiled and entry.suffix in (".nbi", ".nbc"):
                try:
                    entry.unlink()
                except OSError:
                    pass  # another process got there first
        try:
            tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}")
            tmp.write_text(current)
            os.replace(tmp, stamp)
        except OSError:
            pass
