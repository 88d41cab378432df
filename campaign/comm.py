"""The MPI communicator, imported lazily and robustly.

``world()`` returns a small wrapper around ``mpi4py.MPI.COMM_WORLD`` when the process was
started by an MPI launcher, and a one-rank stand-in otherwise, so that ``campaign grid.toml``
works without ``mpirun`` and without initialising MPI (``HOPPERFLOW_MPI=1`` forces MPI,
``HOPPERFLOW_MPI=0`` forbids it). Importing this module imports nothing from mpi4py.
"""

from __future__ import annotations

import os
import sys
from typing import Any

# Variables that MPI launchers (Hydra/MPICH/Intel MPI, Open MPI, MVAPICH, PMIx, Slurm's PMI)
# set in every process they start.
LAUNCHER_VARIABLES = ("PMI_RANK", "PMI_SIZE", "PMI_FD", "PMIX_RANK", "OMPI_COMM_WORLD_SIZE",
                      "MV2_COMM_WORLD_SIZE", "MPI_LOCALNRANKS")


class MPIUnavailable(RuntimeError):
    pass


def launched_by_mpi() -> bool:
    return any(name in os.environ for name in LAUNCHER_VARIABLES)


def _launcher_size() -> int:
    for name in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MV2_COMM_WORLD_SIZE"):
        try:
            return int(os.environ[name])
        except (KeyError, ValueError):
            continue
    return 1


def world() -> "SerialComm | MPIComm":
    choice = os.environ.get("HOPPERFLOW_MPI", "").strip()
    if choice == "0" or (choice != "1" and not launched_by_mpi()):
        return SerialComm()
    try:
        from mpi4py import MPI
    except Exception as exc:  # ImportError, or a broken MPI library under mpi4py
        if _launcher_size() > 1 or choice == "1":
            raise MPIUnavailable(
                f"started by an MPI launcher with {_launcher_size()} ranks but mpi4py cannot be "
                f"imported ({type(exc).__name__}: {exc}); install mpi4py built against this "
                "MPI (docs/clusters.md) or run without mpirun") from exc
        print(f"campaign: warning: mpi4py unavailable ({exc}); running on one rank",
              file=sys.stderr)
        return SerialComm()
    return MPIComm(MPI)


class SerialComm:
    """One rank, no MPI: the manager never has anyone to talk to."""

    rank = 0
    size = 1
    is_mpi = False

    def iprobe(self, source: int | None = None, tag: int | None = None):
        return None

    def recv(self, source: int, tag: int) -> Any:
        raise RuntimeError("SerialComm.recv: there is no other rank")

    def send(self, obj: Any, dest: int, tag: int) -> None:
        raise RuntimeError("SerialComm.send: there is no other rank")

    def isend(self, obj: Any, dest: int, tag: int) -> None:
        raise RuntimeError("SerialComm.isend: there is no other rank")

    def bcast(self, obj: Any, root: int = 0) -> Any:
        return obj

    def allgather(self, obj: Any) -> list:
        return [obj]

    def test_sends(self) -> None:
        pass

    def library_version(self) -> str:
        return mpi_library_version()

    def abort(self, code: int) -> None:
        raise SystemExit(code)


class MPIComm:
    """The few operations the scheduler needs, on COMM_WORLD."""

    is_mpi = True

    def __init__(self, MPI):
        self.MPI = MPI
        self.comm = MPI.COMM_WORLD
        self.rank = self.comm.Get_rank()
        self.size = self.comm.Get_size()
        self._requests: list = []

    def iprobe(self, source: int | None = None, tag: int | None = None):
        """(source, tag) of a waiting message, or None. Never blocks."""
        status = self.MPI.Status()
        source = self.MPI.ANY_SOURCE if source is None else source
        tag = self.MPI.ANY_TAG if tag is None else tag
        if self.comm.iprobe(source=source, tag=tag, status=status):
            return status.Get_source(), status.Get_tag()
        return None

    def recv(self, source: int, tag: int) -> Any:
        return self.comm.recv(source=source, tag=tag)

    def send(self, obj: Any, dest: int, tag: int) -> None:
        self.comm.send(obj, dest=dest, tag=tag)

    def isend(self, obj: Any, dest: int, tag: int) -> None:
        """Send without blocking; the request is completed later by :meth:`test_sends`."""
        self._requests.append(self.comm.isend(obj, dest=dest, tag=int(tag)))
        self.test_sends()

    def test_sends(self) -> None:
        self._requests = [r for r in self._requests if not r.Test()]

    def wait_sends(self) -> None:
        for request in self._requests:
            request.Wait()
        self._requests = []

    def bcast(self, obj: Any, root: int = 0) -> Any:
        return self.comm.bcast(obj, root=root)

    def allgather(self, obj: Any) -> list:
        return self.comm.allgather(obj)

    def library_version(self) -> str:
        return self.MPI.Get_library_version().strip().splitlines()[0]

    def abort(self, code: int) -> None:
        """Stop every rank now (an unexpected error on one rank must not leave the others
        waiting for it)."""
        self.comm.Abort(code)


def mpi_library_version() -> str:
    """The MPI library's version line without initialising MPI, or "" if unavailable."""
    try:
        import mpi4py

        if "mpi4py.MPI" not in sys.modules:
            mpi4py.rc.initialize = False
            mpi4py.rc.finalize = False
        from mpi4py import MPI

        return MPI.Get_library_version().strip().splitlines()[0]
    except Exception:
        return ""
