"""The jam monitor (kernel/monitor.py): what counts as flow in the region below the outlet.

The region starts at the rims' centre line (y = 0), so a keystone friction-wedged in the
opening can sit in it with its centre just below that line for as long as the jam lasts
(seen in the shake study: sine profile, A = 2.5 mm, seed 2 held a grain at y = -0.25 mm from
0.54 s to the 20 s time limit). A grain counts only while it falls through the region faster
than the scene's ``monitor_fall_speed``: the wedge below is detected as a jam, a falling grain
keeps the flow going.
"""

import math

import numpy as np
import pytest

from kernel import Scene
from kernel import layout as L
from kernel.monitor import count_monitor_regions, jam_monitor
from kernel.scene import GRAVITY
from kernel.system import System

SCENE = Scene(outlet_width=0.02, shaking=False)


def _tally(scene, grains, arch_height=1.0):
    """(region, above, in_hopper) counts of ``grains`` [(x, y, v_y)] (hopper frame, m, m/s)."""
    region = above = inside = 0
    for qx, qy, vy in grains:
        region, above, inside = count_monitor_regions(
            qx, qy, vy, 0.5 * scene.outlet_width, 2.0 * scene.large_diameter,
            scene.monitor_fall_speed, arch_height, region, above, inside, True)
    return region, above, inside


def test_fall_speed_is_a_tenth_of_the_free_fall_scale():
    d_l = SCENE.large_diameter
    assert SCENE.monitor_fall_speed == pytest.approx(0.1 * math.sqrt(GRAVITY * d_l))
    # A grain dropped from rest reaches it after t_check/20, having fallen d_l/200.
    assert SCENE.monitor_fall_speed / GRAVITY == pytest.approx(SCENE.check_time / 20)


def test_only_grains_falling_through_the_region_count():
    d_l = SCENE.large_diameter
    v = SCENE.monitor_fall_speed
    # The keystone of the shake study: at rest with its centre 0.25 mm below the rims' line.
    assert _tally(SCENE, [(-0.00621, -0.00025, 6.9e-7)]) == (0, 0, 0)
    assert _tally(SCENE, [(-0.00621, -0.00025, -0.5 * v)]) == (0, 0, 0)  # creeping
    assert _tally(SCENE, [(0.0, -d_l, -0.3)]) == (1, 0, 0)  # falling
    assert _tally(SCENE, [(0.0, -d_l, 0.3)]) == (0, 0, 0)  # thrown up by a collision
    assert _tally(SCENE, [(0.0, -2.1 * d_l, -0.3)]) == (0, 0, 0)  # below the region
    assert _tally(SCENE, [(0.011, -d_l, -0.3)]) == (0, 0, 0)  # beside the opening
    # Grains over the opening (an arch) and in the hopper are counted whatever they do.
    assert _tally(SCENE, [(0.0, 0.003, 0.0), (0.05, 0.003, -1.0)]) == (0, 1, 2)


def _monitor_arrays(scene):
    prm = np.zeros(L.N_PRM)
    prm[L.P_DT] = scene.time_step
    prm[L.P_CHECK_TIME] = scene.check_time
    prm[L.P_SHAKE_PERIOD] = scene.shake_period
    iprm = np.zeros(L.N_IPRM, np.int64)
    iprm[L.I_SHAKING] = 1
    iprm[L.I_MAX_SHAKES] = scene.max_shakes
    return (prm, iprm, np.zeros(L.N_FS), np.zeros(L.N_IST, np.int64), np.zeros((4, 3)),
            np.zeros((4, 2), np.int64), np.zeros(4))


def test_a_wedged_keystone_below_the_rim_line_is_a_jam_and_is_shaken():
    """Grains fall through the region until t = 0.1 s; from then on only the keystone (at rest
    below y = 0) and the arch over it remain: the jam is detected t_check after the last fall
    and a shake begins. Counting every grain in the region (the rule before) never detects it."""
    scene = SCENE.replace(shaking=True)
    prm, iprm, fs, ist, jam_f, jam_i, shake_log = _monitor_arrays(scene)
    dt = scene.time_step
    arch = [(-0.00621, -0.00025, 6.9e-7), (0.0, 0.0048, 7.8e-7), (0.0069, 0.0031, -7.3e-8)]
    falling = [(0.001, -0.006, -0.4)]
    detected = None
    for step in range(1, int(0.4 / dt)):
        t = step * dt
        region, above, inside = _tally(scene, arch + (falling if t <= 0.1 else []))
        status = jam_monitor(t, region, above, inside, 1000, prm, iprm, fs, ist, jam_f, jam_i,
                             shake_log)
        assert status == L.RUNNING
        if ist[L.S_PHASE] == L.SHAKING:
            detected = t
            break
    assert detected == pytest.approx(0.1 + scene.check_time, abs=2 * dt)
    assert ist[L.S_N_JAMS] == 1 and ist[L.S_N_SHAKES] == 1
    assert jam_f[0, 0] == pytest.approx(0.1, abs=2 * dt)  # the jam began at the last fall
    assert jam_f[0, 2] == pytest.approx(0.1, abs=2 * dt)  # flowing since the opening


def test_a_restart_after_a_shake_restarts_the_jam_clock():
    """The grain whose passing restarts the flow still moves slowly when it passes the outlet:
    the jam clock starts at the restart, not at the last fall before the jam."""
    scene = SCENE.replace(shaking=True)
    prm, iprm, fs, ist, jam_f, jam_i, shake_log = _monitor_arrays(scene)
    ist[L.S_PHASE] = L.CHECKING
    ist[L.S_N_JAMS] = 1
    ist[L.S_SHAKES_THIS] = 1
    ist[L.S_HOPPER_AT_CHECK] = 500
    fs[L.F_LAST_OCCUPIED] = 1.0  # the last fall before the jam
    fs[L.F_CHECK_START] = 1.2
    t = 1.21
    status = jam_monitor(t, 0, 1, 499, 900, prm, iprm, fs, ist, jam_f, jam_i, shake_log)
    assert status == L.RUNNING and ist[L.S_PHASE] == L.FLOWING
    assert fs[L.F_LAST_OCCUPIED] == t and fs[L.F_FLOW_START] == 1.2
    status = jam_monitor(t + scene.time_step, 0, 1, 499, 900, prm, iprm, fs, ist, jam_f, jam_i,
                         shake_log)
    assert status == L.RUNNING and ist[L.S_N_JAMS] == 1  # no jam at once


def _monitored(system):
    """Switch the jam monitor (shaking off) and the outflow on in a hand-placed system."""
    st = system.state
    st["iprm"][L.I_LID] = 0
    st["iprm"][L.I_JAM] = 1
    st["iprm"][L.I_SHAKING] = 0
    st["ist"][L.S_PHASE] = L.FLOWING
    return st


def test_engine_a_friction_wedged_keystone_is_detected_as_a_jam():
    """A large grain squeezed between the two rim particles of an opening slightly narrower
    than itself, its centre 0.25 mm below their centre line, held by friction, with a small
    grain resting on it: the kernel keeps the wedge in place and reports a jam t_check after
    the opening (under the rule before, it ran on as if flowing)."""
    d_l, d_s = SCENE.large_diameter, SCENE.small_diameter
    opening = d_l - 0.0001
    scene = SCENE.replace(outlet_width=opening, rim_length=0.0)  # rims with the walls' μ_w
    r_w = 0.5 * scene.wall_particle_diameter
    rims = [(-(0.5 * opening + r_w), 0.0), (0.5 * opening + r_w, 0.0)]
    keystone_y = -0.00025
    position = [(0.0, keystone_y), (0.0, keystone_y + 0.5 * (d_l + d_s) - 1e-6)]
    system = System(scene, position, (0.0, 0.0), [d_l, d_s], wall_position=rims)
    st = _monitored(system)
    status = system.step(int(0.3 / scene.time_step))
    assert status == L.JAMMED
    assert system.time == pytest.approx(scene.check_time, abs=2 * scene.time_step)
    keystone = system.position[0]
    assert abs(keystone[0]) < 0.5 * opening and -2 * d_l < keystone[1] < 0.0  # in the region
    assert st["jam_f"][0, 0] == 0.0  # no grain ever fell through the region


def test_engine_a_falling_grain_is_flow_until_it_leaves_the_region():
    """A grain dropped from rest at the rims' line falls through the region (depth 2 d_l) in
    t_check = 2 √(d_l/g); it counts from the moment it falls faster than the fall speed (after
    t_check/20) until it leaves, and the empty region then stalls the run (nothing over the
    opening) t_check later."""
    d_l = SCENE.large_diameter
    scene = SCENE.replace(exit_depth=0.2)
    system = System(scene, [(0.0, -1e-9)], (0.0, 0.0), [d_l])
    st = _monitored(system)
    status = system.step(int(0.5 / scene.time_step))
    assert status == L.STALLED
    dt = scene.time_step
    assert st["fs"][L.F_LAST_OCCUPIED] == pytest.approx(scene.check_time, abs=2 * dt)
    assert system.time == pytest.approx(2 * scene.check_time, abs=2 * dt)


def test_a_checkpoint_from_before_the_fall_speed_loads_with_it(tmp_path):
    """Checkpoints written before the monitor's fall speed had its slot in ``prm`` continue
    under today's rule; a parameter vector of any other length is refused by name."""
    import h5py

    from kernel import Realization

    scene = Scene(n_grains=40, hopper_width=0.05, outlet_width=0.02)
    path = tmp_path / "old.h5"
    Realization(scene, 1, packing_cache=False).save_checkpoint(path)
    with h5py.File(path, "r+") as f:
        prm = f["prm"][()]
        del f["prm"]
        f["prm"] = prm[:L.P_FALL_SPEED]
    run = Realization.load_checkpoint(path)
    assert run.state["prm"].shape == (L.N_PRM,)
    assert run.state["prm"][L.P_FALL_SPEED] == scene.monitor_fall_speed
    np.testing.assert_array_equal(run.state["prm"][:L.P_FALL_SPEED], prm[:L.P_FALL_SPEED])
    # The rim's slots came first on one branch: 36 values, the rim's after P_FALL_SPEED - 1.
    with h5py.File(path, "r+") as f:
        del f["prm"]
        f["prm"] = np.delete(prm[:L.P_INSERT_HALF_WIDTH], L.P_FALL_SPEED)
    run = Realization.load_checkpoint(path)
    np.testing.assert_array_equal(run.state["prm"], prm)
    # Before recirculation: 37 values, without where grains are put back.
    with h5py.File(path, "r+") as f:
        del f["prm"]
        f["prm"] = prm[:L.P_INSERT_HALF_WIDTH]
    run = Realization.load_checkpoint(path)
    np.testing.assert_array_equal(run.state["prm"], prm)
    with h5py.File(path, "r+") as f:
        del f["prm"]
        f["prm"] = prm[:L.P_FALL_SPEED - 1]
    with pytest.raises(ValueError, match="float parameters"):
        Realization.load_checkpoint(path)


def _detect_a_jam(scene, prm, iprm, fs, ist, jam_f, jam_i, shake_log, above=1):
    """Step the monitor from a flow that stops at t = 0.1 s until it acts; the time and status."""
    dt = scene.time_step
    for step in range(1, int(0.5 / dt)):
        t = step * dt
        region = 1 if t <= 0.1 else 0
        status = jam_monitor(t, region, above, 500, 900, prm, iprm, fs, ist, jam_f, jam_i,
                             shake_log)
        if status != L.RUNNING or ist[L.S_PHASE] != L.FLOWING:
            return t, status
    raise AssertionError("the monitor never acted")


def test_a_jams_shakes_are_counted_as_each_starts():
    """The count of a jam's shakes is written when each shake starts, so a hopper that empties
    during the shakes of its last jam keeps them (before, that jam recorded 0: a θ = 30°,
    D = 2.7 cm discharge logged 25 shake starts while its per-jam counts summed to 6)."""
    scene = SCENE.replace(shaking=True)
    prm, iprm, fs, ist, jam_f, jam_i, shake_log = _monitor_arrays(scene)
    t, status = _detect_a_jam(scene, prm, iprm, fs, ist, jam_f, jam_i, shake_log)
    assert status == L.RUNNING and ist[L.S_PHASE] == L.SHAKING
    assert jam_i[0, 0] == 1  # the first shake is counted as it starts
    dt = scene.time_step
    # The shake ends, the check finds no grain gone from the hopper: a second shake.
    while ist[L.S_N_SHAKES] < 2:
        t += dt
        jam_monitor(t, 0, 1, 500, 900, prm, iprm, fs, ist, jam_f, jam_i, shake_log)
    assert jam_i[0, 0] == 2 and ist[L.S_PHASE] == L.SHAKING
    # The flow starts again after it: the count stays.
    while ist[L.S_PHASE] != L.CHECKING:
        t += dt
        jam_monitor(t, 0, 1, 500, 900, prm, iprm, fs, ist, jam_f, jam_i, shake_log)
    jam_monitor(t + dt, 0, 1, 499, 900, prm, iprm, fs, ist, jam_f, jam_i, shake_log)
    assert ist[L.S_PHASE] == L.FLOWING and jam_i[0, 0] == 2


@pytest.mark.parametrize("shake_stalls", [False, True])
def test_a_stall_ends_the_run_or_is_shaken_like_a_jam(shake_stalls):
    """No flow and nothing over the opening: without shake_stalls the run ends "stalled" and
    no jam is logged; with it (the paper's monitor, which sees only the empty region) the
    stall is logged and shaken, and when max_shakes do not start the flow the run still ends
    "stalled", not "unjammable"."""
    scene = SCENE.replace(shaking=True, max_shakes=3, shake_stalls=shake_stalls)
    prm, iprm, fs, ist, jam_f, jam_i, shake_log = _monitor_arrays(scene)
    iprm[L.I_SHAKE_STALLS] = int(shake_stalls)
    t, status = _detect_a_jam(scene, prm, iprm, fs, ist, jam_f, jam_i, shake_log, above=0)
    if not shake_stalls:
        assert status == L.STALLED and ist[L.S_N_JAMS] == 0 and ist[L.S_N_SHAKES] == 0
        return
    assert status == L.RUNNING and ist[L.S_N_JAMS] == 1 and ist[L.S_PHASE] == L.SHAKING
    dt = scene.time_step
    while status == L.RUNNING:
        t += dt
        status = jam_monitor(t, 0, 0, 500, 900, prm, iprm, fs, ist, jam_f, jam_i, shake_log)
    assert status == L.STALLED and ist[L.S_N_SHAKES] == 3 and jam_i[0, 0] == 3


def test_a_scene_with_shaken_stalls_sets_the_monitors_flag():
    from kernel.geometry import build_hopper
    from kernel.state import parameters

    for value in (False, True):
        scene = SCENE.replace(shake_stalls=value)
        _, iprm = parameters(scene, build_hopper(scene, 0.1), lid_closed=False)
        assert iprm[L.I_SHAKE_STALLS] == int(value)
