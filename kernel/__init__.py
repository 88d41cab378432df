"""One realization of 2D hopper discharge: a Numba DEM kernel and the Python around it.

Importing this package compiles nothing; kernels compile (or load from Numba's on-disk cache)
the first time a realization runs. See docs/ARCHITECTURE.md for the API.

Modules, by concept. Configuration and state: ``scene`` (parameters, derived physics),
``geometry`` (hopper walls, initial lattice), ``state`` (the arrays, checkpoints), ``layout``
(slots of the parameter and scalar-state vectors the kernels share). Compiled: ``engine`` (the
run loop), ``forces`` (contact loops), ``contacts`` (the contact law), ``neighbours`` (cell
lists), ``integrators``, ``walls`` (the shake), ``monitor`` (jam monitor, fields). Python
driver: ``realization`` (Realization, RunResult, KernelError), ``measurements`` (flux, packing
fraction, field maps), ``cost`` (estimate_cost), ``packing`` (the settled-packing cache),
``jitcache`` (keeps Numba's cache in step with the source), ``system`` (hand-placed particles
for validation), ``theory`` (closed forms the tests compare with). The measurement harnesses
(speed, LAMMPS, work-precision) are the separate ``bench`` package.
"""

import llvmlite.binding as _llvm

# The run loop's correcting loop (kernel.engine._correct_and_survey) reads and writes ~25 rows.
# Numba cannot tell LLVM that two arrays do not overlap, so LLVM vectorizes a loop only after
# checking that at run time, and by default gives up beyond 128 such checks: the loop then runs
# one grain at a time, at twice the cost. It needs ~500 (under a microsecond, once a step). The
# option is read when a loop is compiled and is process-wide, so it is set here, where every
# import of a kernel module passes first; it also lets other Numba loops in the process take
# more checks (compile time, not results). LLVM has had it since release 11, and an option it
# does not know would end the process.
if _llvm.llvm_version_info >= (11,):
    _llvm.set_option("hopperflow", "-vectorize-memory-check-threshold=512")

# Before any module with a cached kernel is imported (Numba fixes a function's cache directory
# when it is defined): under NUMBA_CACHE_DIR, cache this source's kernels side by side with
# other versions' (kernel.jitcache).
from .jitcache import redirect_cache as _redirect_cache  # noqa: E402

_redirect_cache()

from .cost import estimate_cost  # noqa: E402
from .packing import packing_key  # noqa: E402
from .realization import KernelError, Realization, RunResult  # noqa: E402
from .scene import Scene, SceneError  # noqa: E402

__all__ = ["Scene", "SceneError", "Realization", "RunResult", "KernelError", "estimate_cost",
           "packing_key"]
