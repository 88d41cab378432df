"""The package layout holds: the kernel is the engine and its driver only (the measurement
harnesses live in ``bench``), and importing it pulls in no plotting or LAMMPS."""

from __future__ import annotations

import json
import subprocess
import sys

import kernel

_PROBE = """
import json, pkgutil, importlib, sys
import kernel
names = [m.name for m in pkgutil.iter_modules(kernel.__path__, "kernel.")]
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted(sys.modules)}))
"""


def test_kernel_imports_neither_matplotlib_nor_lammps():
    # A fresh interpreter: this test process has long imported matplotlib for other tests.
    out = subprocess.run([sys.executable, "-c", _PROBE], check=True, capture_output=True,
                         text=True).stdout
    probe = json.loads(out.strip().splitlines()[-1])
    assert "kernel.engine" in probe["modules"]  # the probe did import the submodules
    heavy = [m for m in probe["loaded"]
             if m.split(".")[0] in ("matplotlib", "lammps", "bench", "campaign", "analysis")]
    assert heavy == [], f"importing kernel's modules loaded {heavy}"


def test_harnesses_live_in_bench():
    import pkgutil

    modules = {m.name for m in pkgutil.iter_modules(kernel.__path__)}
    assert not modules & {"bench", "lammps_bench", "converge"}
    import bench.ensemble
    import bench.speed
    import bench.work_precision

    assert callable(bench.speed.main) and callable(bench.work_precision.main)
    assert callable(bench.ensemble.main)


def test_architecture_lists_every_kernel_module():
    """docs/ARCHITECTURE.md has a row for each module of kernel/, so a new one is described."""
    import pkgutil
    import re
    from pathlib import Path

    text = (Path(kernel.__file__).parent.parent / "docs" / "ARCHITECTURE.md").read_text(
        encoding="utf-8")
    section = text.split("## kernel/ — the modules")[1].split("\n## ")[0]
    rows = set(re.findall(r"^\| `(\w+)\.py` \|", section, flags=re.M))
    assert rows == {m.name for m in pkgutil.iter_modules(kernel.__path__)}


def test_jitcache_finds_compiled_modules_from_their_source(tmp_path):
    from kernel.jitcache import jit_modules

    (tmp_path / "slots.py").write_text("A = 1\n")
    (tmp_path / "helpers.py").write_text("def plain(x):\n    return x\n")
    (tmp_path / "newloop.py").write_text(
        "import numba\nfrom . import slots\n\n\n@numba.njit(cache=True, inline='always')\n"
        "def step(x):\n    return x + slots.A\n")
    (tmp_path / "driver.py").write_text("from .newloop import step\n")
    # The new compiled module and the constants frozen into it; not the Python around them.
    assert jit_modules(tmp_path) == ("newloop", "slots")


def test_every_module_defining_a_kernel_is_in_the_source_hash():
    """Cross-check the source scan against the dispatchers Numba registers at import."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    from kernel.jitcache import jit_modules

    compiled = set()
    for info in pkgutil.iter_modules(kernel.__path__, "kernel."):
        module = importlib.import_module(info.name)
        for value in vars(module).values():
            if isinstance(value, CPUDispatcher) and value.py_func.__module__ == info.name:
                compiled.add(info.name.split(".")[1])
    assert {"engine", "forces", "neighbours", "contacts"} <= compiled
    assert compiled <= set(jit_modules())
    assert "layout" in jit_modules()  # its slot numbers are compile-time constants


def test_stale_kernels_are_dropped_from_the_source_trees_cache(tmp_path, monkeypatch):
    """Numba's cache beside the source (kernel/__pycache__) holds one version's kernels:
    cached kernels compiled from other sources must be dropped (the stale-cache bug)."""
    from kernel import jitcache

    kernel_dir = tmp_path / "kernel"
    cache = kernel_dir / "__pycache__"
    cache.mkdir(parents=True)
    stale = [cache / "engine.advance-64.py311.nbi", cache / "forces.compute_forces-9.py311.1.nbc"]
    other = cache / "unrelated.helper-3.py311.nbi"
    for path in stale + [other]:
        path.write_bytes(b"old")
    (cache / "hopperflow-kernel-source.txt").write_text("0000000000000000")
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setattr(jitcache, "_checked", False)
    monkeypatch.setattr(jitcache, "KERNEL_DIR", kernel_dir)
    monkeypatch.setattr(jitcache, "_kernel_jit_modules", lambda: ("engine", "forces"))
    monkeypatch.setattr(jitcache, "source_hash", lambda: "1111111111111111")
    jitcache.ensure_fresh()
    assert not any(path.exists() for path in stale)
    assert other.exists()
    assert (cache / "hopperflow-kernel-source.txt").read_text() == "1111111111111111"


def test_two_versions_sharing_a_numba_cache_dir_keep_their_kernels_side_by_side(
        tmp_path, monkeypatch):
    """A cluster's shared NUMBA_CACHE_DIR: each source compiles into its own
    hopperflow-<hash>/ there, and starting one version deletes nothing of the other's."""
    from numba.core import config

    from kernel import jitcache

    other = tmp_path / "hopperflow-0000000000000000" / "kernel_3690558a0acf9bff"
    other.mkdir(parents=True)
    theirs = other / "engine.advance-64.py311.nbi"
    theirs.write_bytes(b"the other version's kernel")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(jitcache, "_checked", False)
    monkeypatch.setattr(jitcache, "KERNEL_DIR", tmp_path / "no-pycache-here")
    monkeypatch.setattr(jitcache, "_kernel_jit_modules", lambda: ("engine",))
    monkeypatch.setattr(jitcache, "source_hash", lambda: "1111111111111111")
    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)  # restored after the test
    jitcache.ensure_fresh()
    assert config.CACHE_DIR == str(tmp_path / "hopperflow-1111111111111111")
    assert theirs.read_bytes() == b"the other version's kernel"
