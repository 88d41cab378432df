"""The recirculating hopper (issue 24): grains that leave go back on the fill, the run ends at a
target, and a checkpoint continues it bit for bit."""

import numpy as np
import pytest

from kernel import Realization, Scene, SceneError

SMALL = dict(n_grains=150, hopper_width=0.08, outlet_width=0.025, wall_angle=45.0,
             max_time=3.0, rim_length=0.0, preset="fast")
"""The small hopper of tests/test_kernel_engine.py (walls all alike, jams within seconds at
2.1 cm), with the fast preset."""


@pytest.fixture(scope="module")
def recirculating():
    # The default (frictionless) rim flows fast: ~100 grains a second through a 150-grain fill,
    # the case where grains put back onto grains still falling once stacked out of the hopper.
    scene = Scene(**dict(SMALL, outlet_width=0.026, rim_length=0.024, max_time=5.0),
                  recirculate=True)
    run = Realization(scene, 7, packing_cache=False)
    run.settle()
    fill_top = float(run.state["x"][:, 0, 1].max())
    result = run.run(0.5)
    return scene, run, result, fill_top


def test_a_recirculating_hopper_keeps_its_fill_and_discharges_more_than_it_holds(recirculating):
    scene, run, r, fill_top = recirculating
    assert r.status == "time_limit" and r.recirculating
    assert r.grains_discharged > 2 * scene.n_grains
    assert run.n_grains_left == scene.n_grains
    assert (r.grains_remaining == scene.n_grains).all()
    series = r.grains_discharged_series
    assert series[0] == 0 and (np.diff(series) >= 0).all()
    assert series[-1] <= r.grains_discharged
    # The flux is steady: the first and second halves of the run discharge alike (±25 %).
    half = len(series) // 2
    first, second = series[half] - series[0], series[-1] - series[half]
    assert second == pytest.approx(first, rel=0.25)
    # Every grain put back landed on the pile, none inside another, and the fill stays put.
    assert r.max_overlap_fraction < 0.05
    y = run.state["x"][:, 0, 1]
    assert y.max() < fill_top + 2 * scene.large_diameter
    assert r.mass_flux > 0
    # Exits per second of flow, in mass, match the mean flux.
    mean_mass = scene.grain_mass(r.grain_diameter).mean()
    flowing = r.survival_time.sum() + r.final_flow_time
    assert r.mass_flux == pytest.approx(r.grains_discharged * mean_mass / flowing, rel=0.1)
    np.testing.assert_array_equal(np.diff(r.jam_grains_discharged) >= 0, True)


def test_targets_end_a_run_where_they_are_reached():
    by_grains = Realization(Scene(**dict(SMALL, max_time=20.0), recirculate=True,
                                  target_grains=400), 7,
                            packing_cache=False).run(0.5)
    assert by_grains.status == "grain_target"
    # Grains leave one step at a time, rarely more than one in the same step.
    assert 400 <= by_grains.grains_discharged <= 403
    jamming = dict(SMALL, outlet_width=0.021, max_time=60.0)
    by_jams = Realization(Scene(**jamming, recirculate=True, target_jams=2), 4,
                          packing_cache=False).run(0.5)
    assert by_jams.status == "jam_target" and by_jams.n_jams == 2 and by_jams.ended_in_jam
    # The run ends at the jam's detection, before any shake of it.
    assert by_jams.detection_time[-1] == pytest.approx(by_jams.end_time)
    assert len(by_jams.shake_start) == by_jams.shakes[:-1].sum()
    assert by_jams.final_flow_time == 0.0


def test_a_recirculating_run_continues_bit_identically_from_a_checkpoint(tmp_path):
    scene = Scene(**dict(SMALL, max_time=1.2), recirculate=True)
    straight = Realization(scene, 11, packing_cache=False).run(0.3)
    run = Realization(scene, 11, packing_cache=False)
    run.settle()
    run.advance(0.55)
    run.save_checkpoint(tmp_path / "r.h5")
    del run
    resumed = Realization.load_checkpoint(tmp_path / "r.h5").run(0.3)
    for field in ("jam_time", "survival_time", "shakes", "grains_discharged_series",
                  "jam_grains_discharged", "exit_time"):
        np.testing.assert_array_equal(getattr(straight, field), getattr(resumed, field))
    assert resumed.grains_discharged == straight.grains_discharged > scene.n_grains
    assert resumed.mass_flux == straight.mass_flux


def test_a_discharge_counts_its_grains_discharged_as_the_grains_gone():
    scene = Scene(**dict(SMALL, outlet_width=0.021, max_time=60.0))
    r = Realization(scene, 4, packing_cache=False).run(0.5)
    assert not r.recirculating
    assert r.grains_discharged == np.isfinite(r.exit_time).sum()
    np.testing.assert_array_equal(r.jam_grains_discharged,
                                  scene.n_grains - r.jam_grains_remaining)
    np.testing.assert_array_equal(r.grains_discharged_series,
                                  scene.n_grains - r.grains_remaining)


@pytest.mark.parametrize("changes, key", [
    ({"target_grains": 151}, "target_grains"),
    ({"target_jams": -1}, "target_jams"),
    ({"target_jams": 3, "jam_detection": False}, "target_jams"),
    ({"recirculate": 1}, "recirculate"),
])
def test_bad_targets_are_refused_naming_the_key(changes, key):
    with pytest.raises(SceneError, match=f"'{key}'"):
        Scene(**{**SMALL, **changes})


def test_the_cost_model_prices_a_recirculating_run_by_its_target():
    from kernel import estimate_cost
    from kernel.cost import jam_probability

    base = Scene(outlet_width=0.031, max_time=1e6)
    discharge = estimate_cost(base)
    by_grains = estimate_cost(base.replace(recirculate=True, target_grains=10 * base.n_grains))
    settle = estimate_cost(base.replace(recirculate=True, target_grains=1))["simulated_time"]
    # Ten hopper-fulls take ten times the flow of one, at all N grains instead of N/2 on average.
    flow = discharge["simulated_time"] - settle
    assert by_grains["simulated_time"] - settle == pytest.approx(10 * flow, rel=1e-3)
    assert by_grains["grain_steps"] > 15 * (discharge["grain_steps"] - estimate_cost(
        base.replace(recirculate=True, target_grains=1))["grain_steps"])
    # 100 jams at 3.5 cm take as much longer than at 2.7 cm as the jams are rarer per grain.
    t27, t35 = (estimate_cost(base.replace(outlet_width=w, recirculate=True, target_jams=100))
                for w in (0.027, 0.035))
    rarer = jam_probability(0.027) / jam_probability(0.035)
    assert rarer == pytest.approx(117, rel=0.02)  # the measured law: exp(595 m⁻¹ × 0.8 cm)
    # The wider outlet discharges its grains faster, by less than a factor of two.
    assert (t35["simulated_time"] - settle) > rarer * (t27["simulated_time"] - settle) * 0.5
    # max_time caps every target.
    capped = estimate_cost(base.replace(recirculate=True, target_jams=100, max_time=50.0))
    assert capped["simulated_time"] == pytest.approx(settle + 50.0, rel=1e-3)


def test_a_checkpoint_from_before_recirculation_continues_its_discharge(tmp_path):
    import h5py

    from kernel import layout as L

    scene = Scene(**dict(SMALL, max_time=1.0))
    straight = Realization(scene, 12, packing_cache=False).run(0.3)
    run = Realization(scene, 12, packing_cache=False)
    run.settle()
    run.advance(0.4)
    run.save_checkpoint(tmp_path / "old.h5")
    with h5py.File(tmp_path / "old.h5", "r+") as f:
        for key, size in (("prm", L.P_INSERT_HALF_WIDTH), ("iprm", L.I_RECIRCULATE),
                          ("fs", L.F_EXIT_MASS), ("ist", L.S_N_EXITS)):
            value = f[key][()]
            del f[key]
            f[key] = value[:size]
    resumed = Realization.load_checkpoint(tmp_path / "old.h5").run(0.3)
    for field in ("exit_time", "jam_time", "survival_time", "grains_remaining"):
        np.testing.assert_array_equal(getattr(straight, field), getattr(resumed, field))
    assert resumed.grains_discharged == straight.grains_discharged
