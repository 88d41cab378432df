"""The same scene in LAMMPS, for a side-by-side speed benchmark of our kernel.

:func:`run_lammps` takes a grain state (positions, velocities, diameters) and the wall
particles, builds the same 2D system in LAMMPS in this process through the ``lammps`` Python
module (the PyPI wheel, ``pip install -e '.[bench]'``), runs ``warmup_steps`` and then times
``n_steps`` on one core, and returns grain-steps per second.

How the LAMMPS set-up matches our model (docs/model.md, kernel/scene.py)
------------------------------------------------------------------------
- ``dimension 2``, ``atom_style sphere``, ``units si``; z is periodic and ignored
  (``fix enforce2d``).
- Grains are atom type 1, wall particles type 2. Walls are not integrated (only type 1 is in
  ``fix nve/sphere``) and are in ``fix freeze``, which zeroes their forces *and* marks them
  frozen for the granular pair styles, which then use the grain's own mass as the reduced mass
  of a grain-wall contact, as our model does. Wall-wall pairs are excluded from the neighbour
  list (``neigh_modify exclude type 2 2``).
- Masses are those of disks, m = ρ h π d²/4, written per atom into LAMMPS's ``rmass`` (not left
  to LAMMPS's sphere-volume density rule) and read back to check.
- Inertia: ``fix nve/sphere disc`` gives I = m r²/2 = m d²/8, the solid disk of our model
  (plain ``nve/sphere`` would use the sphere's 2/5 m r²).
- Gravity: ``fix gravity g vector 0 -1 0`` on the grains.
- Contacts: F_n = k_n x − γ_n m̄ v_n; F_t = −k_t ξ − γ_t m̄ v_t with γ_t = γ_n/2, ξ the
  Cundall–Strack spring integrated from the contact-point slip (rotations included) and projected
  onto the tangent plane each step, capped at μ|F_n|. Two LAMMPS pair styles give this:

  * ``gran/hooke/history kn kt γ_n γ_n/2 μ 1`` — the closest to our model: the history is
    projected as ξ' = ξ − n(n·ξ) without rescaling (as ours), and it is LAMMPS's fastest granular
    path. It has one set of coefficients for all pairs, so it is used when the walls have the
    grains' damping and friction (the default scene: e_w = e_n, μ_w = μ).
  * ``granular`` with per-pair ``pair_coeff I J hooke kn γ_n tangential linear_history kt 0.5 μ
    damping mass_velocity`` — allows other wall damping/friction (pair 1 2). Differences: it
    rescales the projected ξ to keep its length, and it is slower (general sub-model code).

  ``pair_style="auto"`` (default) picks the first when wall and grain coefficients agree, the
  second otherwise. Whether F_n is clipped at zero near the end of a contact is
  ``clip_normal`` (LAMMPS's ``limit_damping``; default off, so F_n may turn slightly attractive
  while the overlap closes, which is LAMMPS's default).
  When the Coulomb cap binds, LAMMPS resets ξ so that −k_t ξ − γ_t m̄ v_t equals the capped
  force (the dashpot part is kept inside the cap).
- Integrator: LAMMPS uses velocity Verlet (``nve/sphere``); compare with our ``verlet``
  integrator for a like-for-like cost per step (Gear-4 does more work per step).
- Neighbour list: skin ``skin`` (default 0.25 × the smallest grain diameter, as ours),
  ``neigh_modify delay 0 every 1 check yes``, binned.
- Grains leaving: with ``exit_y`` the lower y boundary of the box is a fixed boundary at
  ``exit_y`` and atoms that cross it are dropped (``thermo_modify lost ignore``) — the cheapest
  way; grain-steps are counted with the mean of the grain counts before and after the timed run.
- Boundaries: by default x and the top are shrink-wrapped (LAMMPS resets and re-bins the box
  at every rebuild); with ``box`` they are fixed there, which is what the benchmark uses (the
  hopper's walls bound the grains, so the box is known in advance).
- One core: one MPI rank (``MPI.COMM_SELF`` through mpi4py, so even under ``mpirun`` each
  process runs its own one-rank LAMMPS), with the plain styles (single-threaded whatever
  OMP_NUM_THREADS says) or, with ``accelerator="omp"``, the OPENMP package's styles on one
  thread for the pair style (``-pk omp 1`` and gran/hooke/history/omp; there is no
  granular/omp; not
  ``-sf omp``, whose nve/sphere/omp ignores ``disc`` and gives spins a sphere's inertia;
  the environment is not touched, so our kernel's threads in the same process are not affected). LAMMPS writes
  nothing to stdout (``-screen none``); its log goes to ``log_file`` if given, otherwise to a
  temporary file that is read (:func:`parse_log`: loop time, task breakdown, neighbour-list
  builds) and deleted. Rates are grain-steps over LAMMPS's own loop time of the timed run,
  which leaves out set-up and Python.

Validation (tests/test_lammps_bench.py): with both pair styles, LAMMPS reproduces the analytic
restitution of the linear spring-dashpot for grain-grain (m̄ = m/2) and grain-wall (m̄ = m, and
the wall's own γ_n) head-on impacts to 0.5 % at Δt = τ_c/500 (≈ 1 % at the scene's τ_c/50, from
contact start/end falling between steps); the closed form of a sticking oblique impact on a wall
particle (k_t, γ_t = γ_n/2 on m̄, disk inertia) to 1 % in v_x and 0.5 % in ω; and a settled pile
weighs Σ ρ h π d²/4 g on the frozen wall row to 1e-4.

The LAMMPS wheel loads ``libmpi.so.12``, which the ``mpich`` wheel installs in ``<venv>/lib``, a
directory the dynamic loader does not search. :func:`import_lammps` preloads that library from
the running interpreter's prefix, so ``import`` works without ``LD_LIBRARY_PATH``; if that fails
it raises an ImportError that says how to fix it.

Run as a script (``python -m bench.lammps``) it builds a dense settled pile of the default
8,750 grains on a row of wall particles in a 43 cm box and prints the LAMMPS rate.
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
import tempfile
import time
from typing import Any

import numpy as np

from kernel.scene import GRAVITY, Scene, disk_mass

GRAIN_TYPE = 1
WALL_TYPE = 2
RIM_TYPE = 3
"""The outlet's rim particles, when the scene gives them their own friction (rim_length > 0)."""

PAIR_STYLES = ("auto", "gran/hooke/history", "granular")
ACCELERATORS = ("none", "omp")
"""LAMMPS styles: the plain ones, or the OPENMP package's (``-sf omp -pk omp 1``: one thread)."""
BREAKDOWN_SECTIONS = ("Pair", "Bond", "Kspace", "Neigh", "Comm", "Output", "Modify", "Other")


def _preload_mpi() -> str | None:
    """Load the mpich wheel's libmpi.so.12 globally so the LAMMPS library finds it; return the
    path loaded, or None if none was found."""
    candidates = []
    for prefix in dict.fromkeys((sys.prefix, sys.exec_prefix, os.path.dirname(os.path.dirname(
            os.path.abspath(sys.executable))))):
        candidates.append(os.path.join(prefix, "lib", "libmpi.so.12"))
    for path in candidates:
        if os.path.exists(path):
            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
                return path
            except OSError:
                continue
    return None


def import_lammps():
    """Return the ``lammps.lammps`` class, making the mpich wheel's libmpi visible first.

    Raises ImportError with a fix when the module or its MPI library cannot be loaded.
    """
    preloaded = _preload_mpi()
    try:
        from lammps import lammps  # noqa: PLC0415

        # The wheel loads liblammps lazily, when an instance is made; make one now so a
        # missing libmpi is reported here and not in the middle of a benchmark.
        probe = lammps(cmdargs=["-screen", "none", "-log", "none", "-nocite"])
        probe.close()
    except ModuleNotFoundError as err:
        raise ImportError(
            "the 'lammps' Python module is not installed; install the benchmark extra: "
            ".venv/bin/pip install -e '.[bench]'"
        ) from err
    except OSError as err:
        venv_lib = os.path.join(sys.prefix, "lib")
        raise ImportError(
            f"the LAMMPS library could not be loaded ({err}). The PyPI 'lammps' wheel needs "
            "libmpi.so.12 from the 'mpich' wheel, which lives in <venv>/lib"
            + (" and was preloaded from " + preloaded if preloaded else
               ", but no libmpi.so.12 was found there")
            + f". Install mpich (.venv/bin/pip install mpich) or run with "
            f"LD_LIBRARY_PATH={venv_lib}:$LD_LIBRARY_PATH"
        ) from err
    return lammps


def _comm_self():
    """MPI.COMM_SELF when mpi4py is available, so that a process launched under mpirun (e.g.
    one rank of a campaign) still runs a one-rank LAMMPS; None otherwise (LAMMPS then uses
    MPI_COMM_WORLD, which is one rank in a serial process)."""
    try:
        from mpi4py import MPI  # noqa: PLC0415
    except ImportError:
        return None
    return MPI.COMM_SELF


def _f(value) -> str:
    """A float as LAMMPS input text, exactly (shortest repr that round-trips)."""
    return repr(float(value))


def choose_pair_style(pair_style: str, *, normal_damping: float, wall_normal_damping: float,
                      friction: float, wall_friction: float, rim_friction=None) -> str:
    """Resolve ``"auto"``: gran/hooke/history when walls (and the rim, when it has particles
    of its own: ``rim_friction`` not None) have the grains' coefficients."""
    if pair_style not in PAIR_STYLES:
        raise ValueError(f"pair_style must be one of {PAIR_STYLES}, got {pair_style!r}")
    same = (math.isclose(normal_damping, wall_normal_damping, rel_tol=1e-12, abs_tol=0.0)
            and math.isclose(friction, wall_friction, rel_tol=1e-12, abs_tol=0.0)
            and (rim_friction is None
                 or math.isclose(friction, rim_friction, rel_tol=1e-12, abs_tol=0.0)))
    if pair_style == "auto":
        return "gran/hooke/history" if same else "granular"
    if pair_style == "gran/hooke/history" and not same:
        raise ValueError("gran/hooke/history has one set of coefficients for all pairs; "
                         "wall damping/friction differ from the grains': use pair_style "
                         "'granular' (or 'auto')")
    return pair_style


def setup_lammps(grain_position, grain_velocity, grain_diameter, wall_position, wall_diameter,
                 *, density, thickness, normal_stiffness, tangential_stiffness, normal_damping,
                 wall_normal_damping, friction, wall_friction, time_step, gravity=GRAVITY,
                 skin=None, exit_y=None, grain_angular_velocity=None, pair_style="auto",
                 clip_normal=False, log_file=None, box=None, accelerator="none", rim=None,
                 rim_friction=None):
    """Build the scene in a new LAMMPS instance; return ``(lmp, info)``.

    ``lmp`` is ready to ``run``; close it with ``lmp.close()``. ``info`` holds the pair style
    used, the commands issued and the LAMMPS version. Arguments as for :func:`run_lammps`.
    """
    lammps = import_lammps()

    gpos = np.asarray(grain_position, dtype=float).reshape(-1, 2)
    n = gpos.shape[0]
    gvel = np.asarray(grain_velocity, dtype=float).reshape(n, 2)
    gdia = np.broadcast_to(np.asarray(grain_diameter, dtype=float), (n,)).copy()
    wpos = np.asarray(wall_position, dtype=float).reshape(-1, 2)
    nw = wpos.shape[0]
    wall_diameter = float(wall_diameter)
    if n < 1:
        raise ValueError("need at least one grain")
    if np.any(gdia <= 0) or wall_diameter <= 0:
        raise ValueError("diameters must be > 0")
    if time_step <= 0:
        raise ValueError(f"time_step must be > 0, got {time_step!r}")
    if grain_angular_velocity is None:
        gomega = np.zeros(n)
    else:
        gomega = np.broadcast_to(np.asarray(grain_angular_velocity, dtype=float), (n,)).copy()
    rim = np.zeros(nw, bool) if rim is None else np.asarray(rim, dtype=bool).reshape(nw)
    has_rim = bool(rim.any())
    if has_rim and rim_friction is None:
        raise ValueError("rim particles given without rim_friction")
    style = choose_pair_style(pair_style, normal_damping=normal_damping,
                              wall_normal_damping=wall_normal_damping, friction=friction,
                              wall_friction=wall_friction,
                              rim_friction=rim_friction if has_rim else None)
    if accelerator not in ACCELERATORS:
        raise ValueError(f"accelerator must be one of {ACCELERATORS}, got {accelerator!r}")
    if accelerator == "omp" and style != "gran/hooke/history":
        raise ValueError(f"the OPENMP package has no {style}/omp pair style: use "
                         "accelerator 'none', or gran/hooke/history (walls with the grains' "
                         "damping and friction)")
    if skin is None:
        skin = 0.25 * float(gdia.min())

    if exit_y is not None and np.any(gpos[:, 1] <= exit_y):
        # Grains already below the exit would be lost at once; drop them here, explicitly.
        keep = gpos[:, 1] > exit_y
        gpos, gvel, gdia, gomega = gpos[keep], gvel[keep], gdia[keep], gomega[keep]
        n = gpos.shape[0]
        if n < 1:
            raise ValueError("every grain is below exit_y")

    allpos = np.vstack([gpos, wpos]) if nw else gpos
    if box is None:
        dmax = max(float(gdia.max()), wall_diameter if nw else 0.0)
        margin = 2.0 * dmax + skin
        xlo, xhi = allpos[:, 0].min() - margin, allpos[:, 0].max() + margin
        ylo = allpos[:, 1].min() - margin if exit_y is None else float(exit_y)
        yhi = allpos[:, 1].max() + margin
        # z is periodic (2D); x and the top are shrink-wrapped with a minimum so nothing is
        # lost there; the bottom is fixed at exit_y when given (atoms below it are dropped).
        xbound, ybound = "mm", ("mm" if exit_y is None else "fm")
    else:
        # A box known in advance (the hopper's walls hold every grain): fixed boundaries, so
        # LAMMPS never resets the box or re-bins it at a rebuild.
        xlo, xhi, ylo, yhi = (float(v) for v in box)
        if exit_y is not None:
            ylo = float(exit_y)
        inside = ((allpos[:, 0] > xlo) & (allpos[:, 0] < xhi) & (allpos[:, 1] > ylo)
                  & (allpos[:, 1] < yhi))
        if not inside.all():
            raise ValueError(f"box {(xlo, xhi, ylo, yhi)} does not hold every grain and wall "
                             f"particle ({int((~inside).sum())} outside)")
        xbound, ybound = "f", "f"

    cmdargs = ["-screen", "none", "-nocite", "-log", log_file if log_file else "none"]
    suffix = ""
    if accelerator == "omp":
        # The OPENMP package on one thread, for the pair style only: not "-sf omp", which
        # would also swap in nve/sphere/omp, and that ignores "disc" (it integrates spins
        # with a sphere's inertia 2/5 m r²: tests/test_lammps_bench.py shows the difference).
        cmdargs += ["-pk", "omp", "1"]
        suffix = "/omp"
    lmp = lammps(cmdargs=cmdargs, comm=_comm_self())
    commands: list[str] = []

    def cmd(line: str) -> None:
        commands.append(line)
        lmp.command(line)

    try:
        cmd("units si")
        cmd("dimension 2")
        cmd("atom_style sphere")
        cmd("atom_modify map array")
        cmd(f"boundary {xbound} {ybound} p")
        cmd("comm_modify vel yes")
        cmd(f"region simbox block {_f(xlo)} {_f(xhi)} {_f(ylo)} {_f(yhi)} -0.5 0.5")
        cmd(f"create_box {RIM_TYPE if has_rim else WALL_TYPE} simbox")

        ids = np.arange(1, n + nw + 1, dtype=np.int64)
        types = np.concatenate([np.full(n, GRAIN_TYPE),
                                np.where(rim, RIM_TYPE, WALL_TYPE)]).astype(int)
        x3 = np.zeros((n + nw, 3))
        x3[:n, :2] = gpos
        if nw:
            x3[n:, :2] = wpos
        v3 = np.zeros((n + nw, 3))
        v3[:n, :2] = gvel
        created = lmp.create_atoms(n + nw, ids.tolist(), types.tolist(), x3.ravel().tolist(),
                                   v3.ravel().tolist())
        if created != n + nw:
            raise RuntimeError(f"LAMMPS created {created} atoms, expected {n + nw} "
                               "(atoms outside the box?)")

        # Per-atom diameter, disk mass and spin, written straight into LAMMPS's arrays.
        diameter = np.concatenate([gdia, np.full(nw, wall_diameter)])
        mass = disk_mass(density, thickness, diameter)
        omega_z = np.concatenate([gomega, np.zeros(nw)])
        nlocal = lmp.extract_global("nlocal")
        tag = lmp.numpy.extract_atom("id", nelem=nlocal)
        index = np.asarray(tag, dtype=np.int64) - 1
        radius = lmp.numpy.extract_atom("radius", nelem=nlocal)
        rmass = lmp.numpy.extract_atom("rmass", nelem=nlocal)
        omega = lmp.numpy.extract_atom("omega", nelem=nlocal, dim=3)
        radius[:] = 0.5 * diameter[index]
        rmass[:] = mass[index]
        omega[:, :] = 0.0
        omega[:, 2] = omega_z[index]
        # Read back: the masses LAMMPS will use are the disk masses.
        if not np.allclose(lmp.numpy.extract_atom("rmass", nelem=nlocal), mass[index],
                           rtol=1e-14, atol=0):
            raise RuntimeError("LAMMPS per-atom masses do not match the disk masses")

        cmd(f"group grains type {GRAIN_TYPE}")
        cmd(f"group walls type {WALL_TYPE}" + (f" {RIM_TYPE}" if has_rim else ""))

        kn, kt, gn, gw = (float(normal_stiffness), float(tangential_stiffness),
                          float(normal_damping), float(wall_normal_damping))
        if style == "gran/hooke/history":
            # Kn Kt gamma_n gamma_t xmu dampflag [limit_damping]
            cmd(f"pair_style gran/hooke/history{suffix} {_f(kn)} {_f(kt)} {_f(gn)} {_f(0.5 * gn)} "
                f"{_f(friction)} 1" + (" limit_damping" if clip_normal else ""))
            cmd("pair_coeff * *")
        else:
            cmd(f"pair_style granular{suffix}")
            limit = " limit_damping" if clip_normal else ""
            coeffs = [("1 1", gn, friction), ("1 2", gw, wall_friction),
                      ("2 2", gw, wall_friction)]
            if has_rim:  # wall-wall pairs are excluded below; their coefficients are unused
                coeffs += [("1 3", gw, rim_friction), ("2 3", gw, wall_friction),
                           ("3 3", gw, wall_friction)]
            for pair, damp, mu in coeffs:
                cmd(f"pair_coeff {pair} hooke {_f(kn)} {_f(damp)} tangential linear_history "
                    f"{_f(kt)} 0.5 {_f(mu)} damping mass_velocity{limit}")

        cmd(f"neighbor {_f(skin)} bin")
        cmd("neigh_modify delay 0 every 1 check yes")
        if nw:
            cmd(f"neigh_modify exclude type {WALL_TYPE} {WALL_TYPE}")
            if has_rim:
                cmd(f"neigh_modify exclude type {WALL_TYPE} {RIM_TYPE}")
                cmd(f"neigh_modify exclude type {RIM_TYPE} {RIM_TYPE}")
        cmd(f"timestep {_f(time_step)}")
        cmd("fix integrate grains nve/sphere disc")
        if nw:
            cmd("fix frozen walls freeze")
        if gravity:
            cmd(f"fix fall grains gravity {_f(gravity)} vector 0 -1 0")
        cmd("fix flat all enforce2d")
        cmd("thermo 0")
        cmd("thermo_modify lost ignore norm no")
        version = lmp.version()
    except Exception:
        lmp.close()
        raise
    info = {"pair_style": style, "commands": commands, "lammps_version": version,
            "skin": float(skin), "n_grains": n, "n_walls": nw, "accelerator": accelerator,
            "boundary": "fixed" if box is not None else "shrink-wrapped"}
    return lmp, info


def count_grains(lmp) -> int:
    """Grains (type 1) currently in the LAMMPS instance (one process)."""
    nlocal = lmp.extract_global("nlocal")
    if nlocal == 0:
        return 0
    types = lmp.numpy.extract_atom("type", nelem=nlocal)
    return int(np.count_nonzero(types == GRAIN_TYPE))


def grain_state(lmp) -> dict[str, np.ndarray]:
    """Positions [n,2], velocities [n,2], spins [n], diameters [n] and ids of the grains, sorted
    by id (grain ids are 1..n in input order)."""
    nlocal = lmp.extract_global("nlocal")
    tag = np.array(lmp.numpy.extract_atom("id", nelem=nlocal), dtype=np.int64)
    types = np.array(lmp.numpy.extract_atom("type", nelem=nlocal))
    x = np.array(lmp.numpy.extract_atom("x", nelem=nlocal, dim=3))
    v = np.array(lmp.numpy.extract_atom("v", nelem=nlocal, dim=3))
    w = np.array(lmp.numpy.extract_atom("omega", nelem=nlocal, dim=3))
    r = np.array(lmp.numpy.extract_atom("radius", nelem=nlocal))
    sel = types == GRAIN_TYPE
    order = np.argsort(tag[sel])
    return {"id": tag[sel][order], "position": x[sel][order, :2],
            "velocity": v[sel][order, :2], "angular_velocity": w[sel][order, 2],
            "diameter": 2.0 * r[sel][order]}


def parse_log(text: str) -> dict[str, Any]:
    """What LAMMPS reported about the last ``run`` in ``text`` (a LAMMPS log).

    Returns lammps_loop_seconds (its own timer of the step loop: no set-up, no Python), the
    loop's step and atom counts, neighbor_list_builds, dangerous_builds, neighbors_per_atom,
    and ``breakdown``: for each section of the "MPI task timing breakdown" (Pair, Neigh, Comm,
    Modify, Output, Other, ...) its seconds and percentage of the loop. Missing figures are nan
    (a breakdown is only printed by a ``run`` without ``post no``)."""
    import re  # noqa: PLC0415

    nan = float("nan")
    loops = list(re.finditer(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps "
                             r"with (\d+) atoms", text))
    if not loops:
        return {"lammps_loop_seconds": nan, "loop_steps": nan, "loop_atoms": nan,
                "neighbor_list_builds": nan, "dangerous_builds": nan,
                "neighbors_per_atom": nan, "breakdown": {}}
    last = loops[-1]
    tail = text[last.end():]
    nxt = re.search(r"^\s*(run|Loop time of) ", tail, flags=re.MULTILINE)
    if nxt:
        tail = tail[:nxt.start()]

    def find(pattern: str) -> float:
        m = re.search(pattern, tail)
        return float(m.group(1)) if m else nan

    breakdown = {}
    number = r"[0-9.eE+-]+"
    for m in re.finditer(rf"^({'|'.join(BREAKDOWN_SECTIONS)})\s*\|(.*)$", tail,
                         flags=re.MULTILINE):
        fields = [f.strip() for f in m.group(2).split("|")]
        # min | avg | max | %varavg | %total; "Other" has only avg and %total.
        if len(fields) == 5 and re.fullmatch(number, fields[1]) and re.fullmatch(number,
                                                                                 fields[4]):
            breakdown[m.group(1)] = {"seconds": float(fields[1]), "percent": float(fields[4])}
    return {
        "lammps_loop_seconds": float(last.group(1)),
        "loop_steps": int(last.group(3)),
        "loop_atoms": int(last.group(4)),
        "neighbor_list_builds": find(r"Neighbor list builds = ([0-9]+)"),
        "dangerous_builds": find(r"Dangerous builds = ([0-9]+)"),
        "neighbors_per_atom": find(r"Ave neighs/atom = ([0-9.eE+-]+)"),
        "breakdown": breakdown,
    }


def run_lammps(grain_position, grain_velocity, grain_diameter, wall_position, wall_diameter,
               *, density, thickness, normal_stiffness, tangential_stiffness, normal_damping,
               wall_normal_damping, friction, wall_friction, time_step, n_steps,
               gravity=GRAVITY, warmup_steps=200, skin=None, exit_y=None,
               grain_angular_velocity=None, pair_style="auto", clip_normal=False,
               repeats=1, log_file=None, box=None, accelerator="none", rim=None,
               rim_friction=None) -> dict[str, Any]:
    """Time ``n_steps`` of the scene in LAMMPS on one core, after ``warmup_steps``.

    Parameters (SI units)
    ---------------------
    grain_position, grain_velocity : [n, 2] arrays, m and m/s.
    grain_diameter : [n] array (or a scalar), m.
    wall_position : [nw, 2] array of immobile wall-particle centres, m.
    wall_diameter : the wall particles' diameter, m.
    density, thickness : grain ρ (kg/m³) and disk thickness h (m); m = ρ h π d²/4.
    normal_stiffness, tangential_stiffness : k_n, k_t (N/m).
    normal_damping, wall_normal_damping : γ_n between grains and grain-wall (1/s);
        the tangential dashpot is γ_n/2 on the reduced mass.
    friction, wall_friction : Coulomb μ between grains and grain-wall.
    rim, rim_friction : [nw] bool, the wall particles of the outlet's rim (atom type 3), and
        their μ with grains (None: no rim of its own; :func:`kernel.geometry.rim_mask`).
    time_step : Δt (s). n_steps : timed steps. warmup_steps : untimed steps before.
    gravity : g (m/s²), along −y. skin : neighbour skin (m), default 0.25 × smallest d.
    exit_y : grains whose centre falls below this y are removed (None: keep all).
    grain_angular_velocity : [n] spins (rad/s), default 0.
    pair_style : "auto", "gran/hooke/history" or "granular" (see the module docstring).
    clip_normal : clip F_n at zero (LAMMPS limit_damping).
    repeats : time ``repeats`` consecutive runs of ``n_steps`` (the simulation continues) and
        report the fastest.
    log_file : write LAMMPS's log here (default: a temporary file, read and deleted).
    box : (xlo, xhi, ylo, yhi), m: fixed boundaries there (ylo is exit_y when that is given);
        None: shrink-wrapped x and top.
    accelerator : "none" (plain styles) or "omp" (the OPENMP pair style on one thread;
        gran/hooke/history only).

    Returns
    -------
    dict with grain_steps_per_second (of the fastest repeat), grain_steps_per_second_median,
    grain_steps_per_second_all, repeats; and for the fastest repeat: seconds (LAMMPS's own loop
    time, from its log: the rate's denominator), stopwatch_seconds (around ``run``, set-up
    included), n_steps, n_grains (mean of the counts before and after the timed run, used for
    the rate), n_grains_start, n_grains_end; warmup_steps, lammps_version, pair_style,
    accelerator, boundary, time_step, skin; and from LAMMPS's log of that run (:func:`parse_log`):
    lammps_loop_seconds, neighbor_list_builds, dangerous_builds, neighbors_per_atom (half-list
    pairs per atom, walls included, within contact distance + skin) and breakdown.
    """
    n_steps = int(n_steps)
    warmup_steps = int(warmup_steps)
    repeats = int(repeats)
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    if warmup_steps < 0:
        raise ValueError(f"warmup_steps must be >= 0, got {warmup_steps}")
    own_log = log_file is None
    if own_log:  # LAMMPS's log is parsed for its loop time and neighbour-list builds
        fd, log_file = tempfile.mkstemp(prefix="lammps_bench_", suffix=".log")
        os.close(fd)
    try:
        lmp, info = setup_lammps(
            grain_position, grain_velocity, grain_diameter, wall_position, wall_diameter,
            density=density, thickness=thickness, normal_stiffness=normal_stiffness,
            tangential_stiffness=tangential_stiffness, normal_damping=normal_damping,
            wall_normal_damping=wall_normal_damping, friction=friction,
            wall_friction=wall_friction, time_step=time_step, gravity=gravity, skin=skin,
            exit_y=exit_y, grain_angular_velocity=grain_angular_velocity,
            pair_style=pair_style, clip_normal=clip_normal, log_file=log_file, box=box,
            accelerator=accelerator, rim=rim, rim_friction=rim_friction)
        try:
            if warmup_steps:
                lmp.command(f"run {warmup_steps} post no")
            timings = []  # (rate, log stats, stopwatch, n_start, n_end) per repeat
            for _ in range(repeats):
                n_start = count_grains(lmp)
                t0 = time.perf_counter()
                lmp.command(f"run {n_steps}")
                stopwatch = time.perf_counter() - t0
                n_end = count_grains(lmp)
                lmp.command("log none")  # flush and close the log before reading it
                with open(log_file, encoding="utf-8", errors="replace") as fh:
                    stats = parse_log(fh.read())
                lmp.command(f"log \"{log_file}\" append")
                if stats["loop_steps"] != n_steps:
                    raise RuntimeError(f"LAMMPS log reports {stats['loop_steps']} steps for "
                                       f"a run of {n_steps}: cannot time it")
                rate = 0.5 * (n_start + n_end) * n_steps / stats["lammps_loop_seconds"]
                timings.append((rate, stats, stopwatch, n_start, n_end))
        finally:
            lmp.close()
    finally:
        if own_log and os.path.exists(log_file):
            os.unlink(log_file)
    rate, log_stats, stopwatch, n_start, n_end = max(timings, key=lambda t: t[0])
    rates = [t[0] for t in timings]
    return {
        "grain_steps_per_second": rate,
        "grain_steps_per_second_median": float(np.median(rates)),
        "grain_steps_per_second_all": rates,
        "repeats": repeats,
        "seconds": log_stats["lammps_loop_seconds"],
        "stopwatch_seconds": stopwatch,
        "n_steps": n_steps,
        "n_grains": 0.5 * (n_start + n_end),
        "n_grains_start": n_start,
        "n_grains_end": n_end,
        "warmup_steps": warmup_steps,
        "lammps_version": info["lammps_version"],
        "pair_style": info["pair_style"],
        "accelerator": info["accelerator"],
        "boundary": info["boundary"],
        "time_step": float(time_step),
        "skin": info["skin"],
        **log_stats,
    }


# --- a dense pile for the stand-alone benchmark ----------------------------------------------

def dense_pile(n_grains=8750, width=0.43, small_diameter=0.00602, large_diameter=0.00770,
               small_fraction=0.62, wall_diameter=0.0077, seed=0):
    """A square lattice (spacing 1.02 d_l) of bidisperse grains above a floor row of wall
    particles, between two vertical wall columns; clear width ``width``. Returns
    (grain_position, grain_diameter, wall_position)."""
    rng = np.random.default_rng(seed)
    d = np.where(rng.random(n_grains) < small_fraction, small_diameter, large_diameter)
    rw = 0.5 * wall_diameter
    x_left, x_right = -0.5 * width - rw, 0.5 * width + rw   # wall centres
    spacing = 1.02 * large_diameter
    per_row = int((width - spacing) // spacing) + 1
    i = np.arange(n_grains)
    x0 = -0.5 * (per_row - 1) * spacing
    gx = x0 + (i % per_row) * spacing + rng.uniform(-0.05, 0.05, n_grains) * large_diameter
    gy = rw + 0.6 * large_diameter + (i // per_row) * spacing
    grains = np.column_stack([gx, gy])
    height = gy.max() + 2 * large_diameter
    floor_x = np.arange(x_left, x_right + 1e-12, wall_diameter)
    floor = np.column_stack([floor_x, np.zeros_like(floor_x)])
    side_y = np.arange(wall_diameter, height, wall_diameter)
    left = np.column_stack([np.full_like(side_y, x_left), side_y])
    right = np.column_stack([np.full_like(side_y, x_right), side_y])
    return grains, d, np.vstack([floor, left, right])


def lammps_parameters(scene: Scene) -> dict[str, float]:
    """The keyword arguments of :func:`setup_lammps` and :func:`run_lammps` that carry the
    physics of ``scene`` (SI units): disk density and thickness, k_n, k_t, γ_n between grains
    and grain–wall, μ between grains, grain–wall and grain–rim, the time step and gravity (the
    rim particles themselves, :func:`kernel.geometry.rim_mask`, go with the wall positions). The one place
    where a Scene becomes LAMMPS parameters: the benchmark, the script and the tests use it."""
    return {
        "density": scene.density, "thickness": scene.thickness,
        "normal_stiffness": scene.normal_stiffness,
        "tangential_stiffness": scene.tangential_stiffness,
        "normal_damping": scene.normal_damping, "wall_normal_damping": scene.wall_normal_damping,
        "friction": scene.friction, "wall_friction": scene.wall_friction,
        "rim_friction": scene.rim_friction,
        "time_step": scene.time_step, "gravity": GRAVITY,
    }


def settle_pile(grains, diameter, walls, wall_diameter, params, n_steps, pair_style="auto"):
    """Let LAMMPS settle a pile for ``n_steps``; return its grain state and contact count."""
    lmp, _ = setup_lammps(grains, np.zeros_like(grains), diameter, walls, wall_diameter,
                          pair_style=pair_style, **params)
    try:
        lmp.command("compute contacts grains contact/atom")
        lmp.command("compute total_contacts grains reduce sum c_contacts")
        lmp.command("variable contacts equal c_total_contacts")
        lmp.command(f"run {int(n_steps)} post no")
        state = grain_state(lmp)
        state["contacts"] = np.array(lmp.extract_variable("contacts"))
    finally:
        lmp.close()
    return state


def main(argv=None) -> int:
    import argparse  # noqa: PLC0415
    import json  # noqa: PLC0415

    p = argparse.ArgumentParser(
        description="LAMMPS rate (grain-steps/s, one core) on a settled dense pile of the default "
                    "scene's grains on a row of wall particles in a 43 cm box; with --outlet, "
                    "during discharge through a hole in the floor")
    p.add_argument("--grains", type=int, default=8750)
    p.add_argument("--settle-steps", type=int, default=100000)
    p.add_argument("--warmup-steps", type=int, default=200)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--repeats", type=int, default=1, help="timed runs; the fastest is reported")
    p.add_argument("--outlet", type=float, default=0.0,
                   help="clear width of a centred hole opened in the floor after settling, m "
                        "(0: closed); grains 3 cm below the floor leave")
    p.add_argument("--pair-style", default="auto", choices=PAIR_STYLES)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--settled", help="cache of the settled pile (.npz): read if it exists, "
                                     "else written")
    a = p.parse_args(argv)

    scene = Scene()
    params = lammps_parameters(scene)
    dw = scene.wall_particle_diameter
    grains, d, walls = dense_pile(a.grains, scene.hopper_width, scene.small_diameter,
                                  scene.large_diameter, scene.small_fraction, dw, a.seed)
    settle_seconds = float("nan")
    if a.settled and os.path.exists(a.settled):
        st = dict(np.load(a.settled))
    else:
        t0 = time.perf_counter()
        st = settle_pile(grains, d, walls, dw, params, a.settle_steps, a.pair_style)
        settle_seconds = time.perf_counter() - t0
        if a.settled:
            np.savez(a.settled, **st)
    exit_y = None
    if a.outlet > 0:
        floor = np.abs(walls[:, 1]) < 1e-12
        hole = floor & (np.abs(walls[:, 0]) < 0.5 * a.outlet + 0.5 * dw)
        walls = walls[~hole]
        exit_y = -scene.exit_depth
    result = run_lammps(st["position"], st["velocity"], st["diameter"], walls, dw,
                        n_steps=a.steps, warmup_steps=a.warmup_steps, pair_style=a.pair_style,
                        repeats=a.repeats,
                        grain_angular_velocity=st["angular_velocity"], exit_y=exit_y, **params)
    speed = np.linalg.norm(st["velocity"], axis=1)
    result.update({
        "outlet": a.outlet,
        "settle_steps": a.settle_steps,
        "settle_seconds": settle_seconds,
        "max_speed_after_settling": float(speed.max()),
        "mean_speed_after_settling": float(speed.mean()),
        # Overlaps per grain (a grain-grain contact counts for both grains).
        "contacts_per_grain_after_settling": float(st["contacts"]) / len(speed),
        "pile_height": float(st["position"][:, 1].max()),
        "normal_stiffness": params["normal_stiffness"],
        "tangential_stiffness": params["tangential_stiffness"],
        "normal_damping": params["normal_damping"],
        "friction": params["friction"],
    })
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
