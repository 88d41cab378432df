"""Jams as stored (issue 25): the outlet's snapshot at each detection, the arch read off it, the
arch statistics in the dataset, and the picture drawn from the task file alone."""

import math

import numpy as np
import pytest

from kernel import Realization, Scene
from kernel.arches import NO_ARCH, Jam, find_arch, jam_snapshot

R = 0.0035
"""Grain radius of the hand-built jams, m (a large grain's)."""


def _jam(grains, walls, pairs, wall_rim=None):
    """A snapshot from grain centres, wall centres and the touching pairs (b < 0: wall -1 - b),
    every contact pressing with 1 N."""
    walls = np.asarray(walls, float)
    return Jam(xy=np.asarray(grains, float), diameter=np.full(len(grains), 2 * R),
               wall_xy=walls,
               wall_rim=np.zeros(len(walls), bool) if wall_rim is None else np.asarray(wall_rim),
               pairs=np.asarray(pairs, np.int64), normal_force=np.ones(len(pairs)))


def _dome():
    """Five grains on a circle of radius 1.6 cm over the opening, feet on one wall particle
    each side; two grains carried above; one grain hanging below the middle of the arch (a
    dead end the arch must not include)."""
    angles = np.radians([160, 125, 90, 55, 20])
    arch = [(0.016 * math.cos(a), 0.016 * math.sin(a) - 0.004) for a in angles]
    above = [(-0.004, 0.019), (0.004, 0.019)]
    below = [(0.0, 0.012 - 0.004 - 0.0065)]
    walls = [(-0.0215, 0.0), (0.0215, 0.0)]
    pairs = [(0, 1), (1, 2), (2, 3), (3, 4),         # the arch
             (5, 6), (5, 1), (5, 2), (6, 2), (6, 3),  # the carried grains
             (7, 2),                                  # the dead end
             (0, -1), (4, -2)]                        # the feet
    return _jam(arch + above + below, walls, pairs, wall_rim=[True, False])


def test_the_arch_is_the_lowest_chain_from_wall_to_wall_without_dead_ends():
    jam = _dome()
    arch = find_arch(jam)
    assert arch.grains.tolist() == [0, 1, 2, 3, 4]
    assert arch.size == 5
    # The arch vector, first to last grain: 2 · 1.6 cm cos 20° across, level.
    assert arch.span_x == pytest.approx(2 * 0.016 * math.cos(math.radians(20)), rel=1e-9)
    assert arch.span_y == pytest.approx(0.0, abs=1e-12)
    assert arch.rim_feet == 1


def test_a_lower_chain_is_the_arch_even_with_a_shorter_one_above():
    # Two chains span the opening: a low one of 4 grains and, resting on it, a high one of 3
    # (wider grains' worth of span, fewer grains). The arch is the low one.
    low = [(-0.012, 0.002), (-0.004, 0.004), (0.004, 0.004), (0.012, 0.002)]
    high = [(-0.014, 0.010), (0.0, 0.011), (0.014, 0.010)]
    walls = [(-0.019, 0.0), (0.019, 0.0), (-0.021, 0.008), (0.021, 0.008)]
    pairs = [(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (4, 0), (5, 1), (5, 2), (6, 3),
             (0, -1), (3, -2), (4, -3), (6, -4)]
    arch = find_arch(_jam(low + high, walls, pairs))
    assert arch.grains.tolist() == [0, 1, 2, 3]
    assert arch.rim_feet == 0


def test_no_arch_without_a_contact_chain_across():
    jam = _jam([(-0.01, 0.0), (0.01, 0.0)], [(-0.015, 0.0), (0.015, 0.0)],
               [(0, -1), (1, -2)])
    assert find_arch(jam) is NO_ARCH
    # Overlapping without pressing carries no load: the left foot holds nothing up, no arch.
    jam = _dome()
    jam = Jam(jam.xy, jam.diameter, jam.wall_xy, jam.wall_rim, jam.pairs,
              np.where(np.arange(len(jam.pairs)) == 0, 0.0, jam.normal_force))
    assert find_arch(jam) is NO_ARCH


JAMMING = dict(n_grains=150, hopper_width=0.08, outlet_width=0.021, wall_angle=45.0,
               max_time=20.0, rim_length=0.0, preset="fast")
"""The small hopper of tests/test_kernel_engine.py at an outlet it jams at within seconds."""


@pytest.fixture(scope="module")
def jammed():
    scene = Scene(**JAMMING)
    return scene, Realization(scene, 7, packing_cache=False).run(0.5)


def test_each_detected_jam_stores_its_outlet_and_its_arch(jammed):
    scene, r = jammed
    assert r.n_jams >= 1
    snaps = r.arch_snapshots
    assert sorted(set(snaps["arch_grains"][:, 0].astype(int))) == list(range(r.n_jams))
    for k in range(r.n_jams):
        jam = jam_snapshot(snaps, k)
        # Every grain near the outlet is in it, at rest (the flow has stopped), none below.
        assert len(jam.xy) > 5
        reach = 0.5 * scene.outlet_width + 3 * scene.large_diameter
        assert (np.hypot(*jam.xy.T) < reach).all()
        # Pairs touch; forces are of the order of the weights they carry (N).
        d = np.where(jam.pairs[:, 1:2] >= 0, jam.xy[np.maximum(jam.pairs[:, 1], 0)],
                     jam.wall_xy[np.maximum(-1 - jam.pairs[:, 1], 0)])
        reach = 0.5 * jam.diameter[jam.pairs[:, 0]] + np.where(
            jam.pairs[:, 1] >= 0, 0.5 * jam.diameter[np.maximum(jam.pairs[:, 1], 0)],
            0.5 * scene.wall_particle_diameter)
        assert (np.hypot(*(jam.xy[jam.pairs[:, 0]] - d).T) < reach).all()
        weight = scene.grain_mass(scene.large_diameter) * 9.81
        assert 0 < jam.normal_force.max() < 1000 * weight
        # An arch across the opening, its feet on the walls either side of it.
        assert r.arch_size[k] >= 2
        assert r.arch_span_x[k] > scene.outlet_width - scene.large_diameter
        assert r.arch_span_y[k] >= 0
        assert r.arch_rim_feet[k] == 0  # rim_length = 0: no rim particles


def test_storing_jams_leaves_the_run_as_it_was(jammed):
    """The run pauses at each detection to read the snapshot: the pause must not change it.
    Chunks of 0.5 s and one chunk of the whole run meet the same jams at the same steps."""
    scene, r = jammed
    whole = Realization(scene, 7, packing_cache=False).run(scene.max_time)
    np.testing.assert_array_equal(whole.jam_time, r.jam_time)
    np.testing.assert_array_equal(whole.exit_time, r.exit_time)
    np.testing.assert_array_equal(whole.arch_snapshots["arch_grains"],
                                  r.arch_snapshots["arch_grains"])


GRID = """
[campaign]
name = "arches"
realizations = 2
seed = 7

[scene]
n_grains = 150
hopper_width = 0.08
wall_angle = 45.0
max_time = 12.0
rim_length = 0.0
preset = "fast"

[grid]
outlet_width = [0.021]
"""


def test_a_campaign_keeps_the_arches_and_shows_a_jam_without_re_running(tmp_path, capsys):
    import xarray as xr
    from PIL import Image

    from campaign.cli import main

    grid = tmp_path / "arches.toml"
    grid.write_text(GRID)
    output = tmp_path / "runs"
    assert main([str(grid), "--output", str(output), "--no-report"]) == 0
    with xr.open_dataset(output / "campaign.nc") as ds:
        n_jams = ds.sizes["jam"]
        assert n_jams >= 1
        size = ds["arch_size"].values
        assert (size >= 2).all()
        assert ds["arch_span_x"].attrs["units"] == "m"
        assert (ds["arch_span_x"].values > 0.021 - 0.0077).all()
        assert set(ds["arch_rim_feet"].values.tolist()) == {0}
        last = n_jams - 1
        owner = int(ds["jam_task"].values[last])
        task_id = str(ds["task_id"].values[owner])
        within = last - int(np.flatnonzero(ds["jam_task"].values == owner)[0])
    picture = tmp_path / "jam.png"
    assert main(["show", str(output), "--jam", str(last), "-o", str(picture)]) == 0
    assert Image.open(picture).size[0] > 600
    err = capsys.readouterr()
    assert task_id in err.out + err.err or "jam written" in err.out
    # The same jam, named by its task and its index there.
    again = tmp_path / "again.png"
    assert main(["show", str(output), "--task", task_id[:10], "--jam", str(within),
                 "-o", str(again)]) == 0
    assert again.read_bytes() == picture.read_bytes()
    # The report's arch section: its table, the distributions and the gallery from the tasks.
    from analysis.report import write_report

    report = write_report(output, snapshots=False, n_resamples=19)
    assert "Arches at the jams" in (report / "index.html").read_text()
    for name in ("arch_statistics", "arch_gallery"):
        assert Image.open(report / "figures" / f"{name}.png").size[0] > 800
    import csv

    rows = list(csv.DictReader((report / "tables" / "arches.csv").open()))
    assert len(rows) == 1 and rows[0]["n_jams"] == rows[0]["n_arches"] == str(n_jams)
    # One outlet: the span = D reference is still a visible line, not a single point.
    from analysis.arches import distributions

    with xr.open_dataset(output / "campaign.nc") as ds:
        span_axis = distributions(ds).axes[2]
    reference = [line for line in span_axis.get_lines() if line.get_label() == "span = D"]
    assert len(reference) == 1 and np.ptp(reference[0].get_xdata()) > 0
    assert float(rows[0]["arch_size"]) == pytest.approx(size.mean())
    # Bad input names the option.
    assert main(["show", str(output), "--jam", str(n_jams)]) == 2
    assert "--jam" in capsys.readouterr().err
    assert main(["show", str(output), "--jam", "0", "--time", "3"]) == 2
    assert "--jam" in capsys.readouterr().err


def test_the_snapshots_normal_forces_are_the_kernels():
    """outlet_snapshot computes each contact's normal force in numpy; summed over a grain's
    contacts it must be the load the kernel's own force loop gives that grain
    (Frame.normal_force), for every grain whose contacts all lie inside the snapshot."""
    from kernel.arches import outlet_snapshot

    scene = Scene(**{**JAMMING, "rim_length": 0.008})  # rim and wall particles both in it
    run = Realization(scene, 3, packing_cache=False)
    run.settle()
    run.advance(0.3)
    frame = run.frame()
    jam = jam_snapshot(outlet_snapshot(run.state, scene, 0), 0)
    assert jam.wall_rim.any() and not jam.wall_rim.all()
    load = np.zeros(len(jam.xy))
    np.add.at(load, jam.pairs[:, 0], jam.normal_force)
    grain = jam.pairs[:, 1] >= 0
    np.add.at(load, jam.pairs[grain, 1], jam.normal_force[grain])
    reach = 0.5 * scene.outlet_width + 3 * scene.large_diameter
    inner = np.hypot(*jam.xy.T) < reach - 2 * scene.large_diameter
    assert inner.sum() >= 5
    for i in np.flatnonzero(inner):
        k = np.flatnonzero(np.all(frame.position == jam.xy[i], axis=1))
        assert k.size == 1
        assert load[i] == pytest.approx(frame.normal_force[k[0]], rel=1e-9, abs=1e-12)
