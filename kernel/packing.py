"""The cache of settled packings: one HDF5 state per (packing-relevant scene, seed, kernel).

Settling is a third of a small realization's cost and does not depend on what acts only after
the outlet opens, so a packing settled once is reused by every scene that differs only in
that. The key hashes everything else, the seed, the state format and the compiled kernels'
source (a kernel change changes packings at the bit level).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import NamedTuple

from . import state as S
from .jitcache import source_hash
from .scene import Scene

PACKING_FORMAT = 2
"""Bump when the state layout or the attributes change, to invalidate cached packings (a change
to the compiled kernels' source invalidates them by itself: the key includes its hash).
2: the settling's cost (wall time, grain-steps) is recorded with the packing."""

POST_OPENING = frozenset({
    "max_time", "jam_detection", "shaking", "shake_period", "shake_direction", "shake_profile",
    "max_shakes", "shake_stalls", "sample_interval", "fields", "field_window", "field_cell_size",
    "restitution", "wall_restitution", "recirculate", "target_jams", "target_grains",
    "jam_check_time"})
"""Scene parameters that only act after the outlet opens: they do not change a settled
packing (each is tested: ``test_what_acts_after_the_opening_leaves_the_packing_alone``).
Not ``shake_amplitude``: the cell grid's margin holds the shaken walls, so it changes the
grid the packing settles on, and the packing's bits."""


def packing_key(scene: Scene, seed: int) -> str:
    """Hash of everything that determines the settled packing."""
    relevant = {k: v for k, v in scene.to_dict().items() if k not in POST_OPENING}
    # Settling uses min(e, SETTLE_RESTITUTION): only that value matters.
    relevant["settle_restitution"] = min(scene.restitution, S.SETTLE_RESTITUTION)
    relevant["settle_wall_restitution"] = min(scene.wall_restitution, S.SETTLE_RESTITUTION)
    relevant["seed"] = int(seed)
    relevant["format"] = PACKING_FORMAT
    # Any change to the compiled kernels changes packings at the bit level.
    relevant["kernel_source"] = source_hash()
    text = json.dumps(relevant, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def default_cache_dir() -> Path:
    """``$HOPPERFLOW_CACHE``, else ``~/.cache/hopperflow/packings``."""
    env = os.environ.get("HOPPERFLOW_CACHE")
    if env:
        return Path(env)
    return Path.home() / ".cache" / "hopperflow" / "packings"


def packing_path(cache_dir: Path, scene: Scene, seed: int) -> Path:
    """Where the packing of (scene, seed) is cached in ``cache_dir``."""
    return cache_dir / f"packing-{packing_key(scene, seed)}.h5"


class Packing(NamedTuple):
    """A cached settled packing and what settling it took where it was settled."""

    state: S.State
    settle_time: float
    """Simulated settling time, s."""
    residual_speed: float
    """Fastest grain at the end of settling, m/s."""
    settle_wall_time: float
    """Wall-clock seconds the settling took (on the machine that settled it)."""
    settle_grain_steps: int
    """Grains times time steps of the settling."""


def load_packing(path: Path) -> Packing | None:
    """The cached packing at ``path``; None when the file is missing or damaged (it is then
    simply settled again)."""
    if not path.exists():
        return None
    try:
        st, attrs = S.load(path)
        return Packing(st, float(attrs["settle_time"]), float(attrs["settle_residual_speed"]),
                       float(attrs["settle_wall_time"]), int(attrs["settle_grain_steps"]))
    except (OSError, KeyError):
        return None


def save_packing(path: Path, st: S.State, scene: Scene, seed: int, settle_time: float,
                 residual_speed: float, settle_wall_time: float,
                 settle_grain_steps: int) -> None:
    """Cache a settled state with its settling cost (atomically: concurrent workers may settle
    the same packing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    S.save(st, path, {"settle_time": settle_time, "settle_residual_speed": residual_speed,
                      "settle_wall_time": settle_wall_time,
                      "settle_grain_steps": int(settle_grain_steps),
                      "scene": json.dumps(scene.to_dict()), "seed": seed})
