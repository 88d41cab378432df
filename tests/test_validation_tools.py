"""The tools behind docs/validation.md: the effective-restitution table and the fidelity
study's kernel edits."""

import math

import numpy as np
import pytest

import bench.fidelity as fidelity
from bench.fidelity import CANDIDATES, kernel_copy, summary
from bench.restitution import effective_restitution
from kernel import KernelError, Scene


def test_effective_restitution_of_the_default_scene_matches_the_documented_table():
    table = effective_restitution(Scene())
    documented = {"large-large": (0.543, 0.491), "large-small": (0.583, 0.541),
                  "small-small": (0.613, 0.577), "large-wall": (0.439, 0.356),
                  "small-wall": (0.514, 0.454)}
    for kind, (clipped, unclipped) in documented.items():
        assert table[kind]["restitution"] == pytest.approx(clipped, abs=5e-4)
        assert table[kind]["restitution_unclipped"] == pytest.approx(unclipped, abs=5e-4)
    # Without the clip a contact of two large grains has e = exp(−ηπ/ω) with η = γ/2 and
    # ω = sqrt(k/m̄ − η²): close to, not exactly, the nominal 0.5 (τ_c is the undamped period).
    scene = Scene()
    eta = 0.5 * scene.normal_damping
    omega = math.sqrt(scene.normal_stiffness / (0.5 * scene.large_mass) - eta**2)
    assert table["large-large"]["restitution_unclipped"] == pytest.approx(
        math.exp(-eta * math.pi / omega), rel=1e-12)


@pytest.mark.parametrize("name", [n for n, c in CANDIDATES.items() if c.edits])
def test_every_kernel_edit_of_the_fidelity_study_still_applies(name, tmp_path):
    root = kernel_copy(name, tmp_path)
    for file, old, new in CANDIDATES[name].edits:
        assert new in (root / "kernel" / file).read_text()


def test_summary_gives_changes_against_the_baseline_mean():
    rows = [{"candidate": "base", "outlet_width": 0.027, "flux": 0.02},
            {"candidate": "base", "outlet_width": 0.027, "flux": 0.022},
            {"candidate": "base", "outlet_width": 0.045, "flux": 0.06},
            {"candidate": "wall_frictionless", "outlet_width": 0.027, "flux": 0.0252},
            {"candidate": "wall_frictionless", "outlet_width": 0.045, "flux": 0.066}]
    table = {e["candidate"]: e for e in summary(rows)}
    assert table["wall_frictionless"]["change_2.7cm"] == pytest.approx(0.2)
    assert table["wall_frictionless"]["change_4.5cm"] == pytest.approx(0.1)
    assert table["base"]["flux_ratio"] == pytest.approx(0.06 / 0.021)


def test_shake_study_counts_what_the_run_logged():
    """bench.shake's figures on a small jamming hopper agree with the run's own jam log, and a
    shake adds kinetic energy to a jammed packing."""
    from bench.shake import one_run, shake_effects

    scene = Scene(n_grains=200, hopper_width=0.08, outlet_width=0.014, wall_angle=45.0,
                  max_time=3.0)
    run = one_run(scene, 1, 0.004, None)
    res = run["result"]
    effects = shake_effects([run], scene.shake_period)
    assert effects["jams"] == res.n_jams > 0
    assert effects["shakes_per_jam"] == pytest.approx(len(res.shake_start) / res.n_jams)
    assert 0.0 <= effects["cleared_by_one_shake"] <= 1.0
    assert effects["energy_added_J"][0] > 0.0


def test_paper_rows_are_the_published_tables():
    from bench.paper import rows_of

    table4 = rows_of(4)
    assert [r["published"] for r in table4] == [34.45, 30.44, 27.83, 25.25, 22.82, 17.27, 15.76,
                                                14.52]
    assert {r["overrides"]["wall_angle"] for r in table4} == {45.0}
    table2 = rows_of(2)
    assert len(table2) == 8 and {r["overrides"]["wall_friction"] for r in table2} == {0.5}
    with pytest.raises(ValueError, match="tables here are 2 and 4"):
        rows_of(3)


def test_paper_comparison_runs_and_refuses_bad_rows(tmp_path, capsys):
    import json

    from bench.paper import main

    with pytest.raises(SystemExit) as exc:
        main(["--table", "4", "--rows", "9"])
    assert exc.value.code == 2
    assert "rows 1..8" in capsys.readouterr().err
    code = main(["--table", "4", "--rows", "8", "--seeds", "1", "--jobs", "1",
                 "--set", "n_grains=60", "--set", "hopper_width=0.08",
                 "--cache", str(tmp_path), "--json", "--plot", str(tmp_path / "t4.png")])
    assert code == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    row = out["rows"][0]
    assert row["runs"][0]["status"] == "empty"
    # 60 grains empty a 8 cm hopper in a fraction of the published 14.5 s
    assert 0.0 < row["empty_time_mean"] < 3.0 and row["difference"] < -0.5
    assert (tmp_path / "t4.png").stat().st_size > 10_000


def test_a_candidate_that_fails_is_a_row_not_the_end_of_the_study(monkeypatch, tmp_path):
    """A new wall whose packing will not settle once took the whole screen down with it."""
    def fake_measure(overrides, seed, t_start, t_end, cache, packing_file):
        if overrides.get("wall_particle_spacing") == 0.5 and seed == 2:
            return fidelity.failed_row("settling stopped: the packing jitters")
        return {"flux": 0.05 * (1.0 + 0.1 * seed), "exits": 100, "jams": 0,
                "stopped_time": 0.0, "packing_fraction": 0.82, "status": "time_limit",
                "wall_time": 1.0}

    def fake_packing(overrides, seed, cache):
        if seed == 2 and overrides.get("outlet_width") == 0.027:
            raise KernelError("settling", "the baseline's packing jitters")
        return str(tmp_path / f"p{seed}.h5")

    monkeypatch.setattr(fidelity, "measure_one", fake_measure)
    monkeypatch.setattr(fidelity, "baseline_packing", fake_packing)
    logged = []
    rows = fidelity.run(["base", "small_walls"], [0.027, 0.045], 45.0, 500, [1, 2], 1.0, 2.0,
                        tmp_path, {}, log=logged.append)
    assert len(rows) == 8
    failed = [r for r in rows if r["status"] == "failed"]
    assert {(r["candidate"], r["outlet_width"], r["seed"]) for r in failed} == {
        ("base", 0.027, 2), ("small_walls", 0.027, 2), ("small_walls", 0.045, 2)}
    assert sum("FAILED" in line for line in logged) == 3
    table = {e["candidate"]: e for e in summary(rows)}
    # the failed seeds drop out of the means instead of turning them into NaN
    assert table["base"]["flux_2.7cm"] == pytest.approx(0.055)
    assert table["base"]["flux_4.5cm"] == pytest.approx(0.0575)
    assert table["small_walls"]["change_4.5cm"] == pytest.approx(0.055 / 0.0575 - 1.0)


def test_fidelity_jam_rate_pools_the_seeds_per_second_of_flow():
    """bench.fidelity's clogging side: jams over seconds of flow, pooled over the seeds, with
    the exact Poisson interval (29 jams in 76 s: 0.382 /s, 95 % 0.256-0.548)."""
    rows = [{"jams_in_window": n, "shakes_in_window": 2 * n, "flowing_time": 19.0}
            for n in (6, 2, 10, 11)]
    out = fidelity.jam_rate(rows, "2.7cm")
    assert out["jams_2.7cm"] == 29 and out["flowing_time_2.7cm"] == 76.0
    assert out["jam_rate_2.7cm"] == pytest.approx(29 / 76)
    assert out["jam_rate_low_2.7cm"] == pytest.approx(0.2556, abs=2e-3)
    assert out["jam_rate_high_2.7cm"] == pytest.approx(0.5480, abs=2e-3)
    assert out["shakes_per_jam_2.7cm"] == 2.0
    none = fidelity.jam_rate([{"jams_in_window": 0, "flowing_time": 0.0}], "x")
    assert math.isnan(none["jam_rate_x"]) and math.isnan(none["shakes_per_jam_x"])


def test_paper_jam_statistics_compare_with_table_3_and_split_at_the_first_jam():
    from bench.paper import jam_statistics

    def run(survival, final):
        return {"n_jams": len(survival), "shakes": len(survival), "survival_time": survival,
                "shake_interval": survival, "final_flow_time": final,
                "flowing_time": sum(survival) + final}

    runs = [run([2.0, 1.0, 3.0], 4.0), run([5.0], 2.0), run([], 9.0)]
    out = jam_statistics(runs, 0.027)
    assert out["jams"] == 4 and out["realizations"] == 3
    # 4 jams in 3 realizations against 261 in 40: the ratio of rates per realization.
    assert out["jams_rate_ratio"] == pytest.approx((4 / 3) / (261 / 40))
    assert out["jams_rate_ratio_low"] < out["jams_rate_ratio"] < out["jams_rate_ratio_high"]
    assert out["jams_rate_pvalue"] < 0.05
    # Before the first jam: 2 + 5 + 9 s and 2 jams; after: the other 10 s of flow and 2 jams.
    assert out["flowing_before_first"] == pytest.approx(16.0)
    assert out["flowing_after_shakes"] == pytest.approx(10.0)
    assert (out["jams_before_first"], out["jams_after_shakes"]) == (2, 2)
    assert out["after_shakes_rate_ratio"] == pytest.approx((2 / 10) / (2 / 16))


def test_paper_comparison_reads_a_finished_campaign(tmp_path, capsys):
    from analysis import synthetic
    from bench.paper import main, runs_from_campaign

    ds = synthetic.make_campaign(outlet_widths=(0.027, 0.029, 0.05), wall_angles=(45.0, 60.0),
                                 n_realizations=3, n_grains=8750, seed=5)
    ds.to_netcdf(tmp_path / "campaign.nc")
    found = runs_from_campaign(tmp_path)
    assert sorted(found) == [0.027, 0.029, 0.05]
    assert all(len(runs) == 3 for runs in found.values())  # the 60° ones are not Table 4's
    jams = sum(r["n_jams"] for runs in found.values() for r in runs)
    at_45 = (ds["wall_angle"].values == 45.0)
    assert jams == int(ds["n_jams"].values[at_45].sum())
    assert main(["--campaign", str(tmp_path), "--json"]) == 0
    out = capsys.readouterr().out
    assert "D = 2.7 cm" in out and "D = 2.9 cm" in out and "D = 5.0 cm" not in out
    assert "after shakes" in out
    with pytest.raises(SystemExit):
        main(["--campaign", str(tmp_path / "nowhere")])
    # Two campaigns are pooled per D; a recirculating one, or another fill, adds nothing.
    import json

    other = synthetic.make_campaign(outlet_widths=(0.027,), wall_angles=(45.0,),
                                    n_realizations=2, n_grains=8750, seed=6)
    (tmp_path / "more").mkdir()
    other.to_netcdf(tmp_path / "more" / "campaign.nc")
    for name, changes in (("recirculating", {"recirculate": True}), ("short", {"n_grains": 1000})):
        odd = synthetic.make_campaign(outlet_widths=(0.027,), wall_angles=(45.0,),
                                      n_realizations=2, n_grains=8750, seed=7)
        odd.attrs["scene_defaults"] = json.dumps({**json.loads(odd.attrs["scene_defaults"]),
                                                  **changes})
        (tmp_path / name).mkdir()
        odd.to_netcdf(tmp_path / name / "campaign.nc")
        assert runs_from_campaign(tmp_path / name) == {}
    assert main(["--campaign", str(tmp_path), str(tmp_path / "more"),
                 str(tmp_path / "recirculating"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]
    assert len(rows[0]["runs"]) == 3 + 2  # 2.7 cm: three and two; the recirculating ones left out


def test_recirculation_comparison_matches_points_and_computes_the_ratios(tmp_path, capsys):
    import json

    from analysis import synthetic
    from bench.recirculation import main

    discharges = synthetic.make_campaign(outlet_widths=(0.027, 0.029), wall_angles=(45.0,),
                                         n_realizations=4, n_grains=8750, seed=5)
    recirc = synthetic.make_campaign(outlet_widths=(0.027, 0.031), wall_angles=(45.0,),
                                     n_realizations=3, n_grains=8750, seed=6)
    scene = json.loads(recirc.attrs["scene_defaults"])
    recirc.attrs["scene_defaults"] = json.dumps({**scene, "recirculate": True})
    (tmp_path / "d").mkdir()
    (tmp_path / "r").mkdir()
    discharges.to_netcdf(tmp_path / "d" / "campaign.nc")
    recirc.to_netcdf(tmp_path / "r" / "campaign.nc")
    assert main([str(tmp_path / "r"), "--against", str(tmp_path / "d"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [round(r["recirculating"]["outlet_width"], 4) for r in rows] == [0.027, 0.031]
    first, second = rows
    assert second["discharge"] is None  # no discharge at 3.1 cm
    r, d = first["recirculating"], first["discharge"]
    at = lambda ds: ds["outlet_width"].values == 0.027  # noqa: E731
    assert r["n_jams"] == int(recirc["n_jams"].values[at(recirc)].sum())
    assert d["n_jams"] == int(discharges["n_jams"].values[at(discharges)].sum())
    expected = (r["n_jams"] / r["grains_discharged"]) / (d["n_jams"] / d["grains_discharged"])
    assert first["jam_ratio"]["ratio"] == pytest.approx(expected)
    assert first["jam_ratio"]["low"] < expected < first["jam_ratio"]["high"]
    assert first["flux_ratio"]["ratio"] == pytest.approx(r["mass_flux"] / d["mass_flux"])
    # The discharges' jams by the grains left: every jam in one band, every grain discharged in
    # one; a recirculating point has no bands.
    bands = d["bands"]
    assert bands["edges"] == [8750, 6000, 4000, 2000, 1000, 0] and r["bands"] is None
    assert sum(bands["jams"]) == d["n_jams"]
    assert sum(bands["grains"]) == pytest.approx(d["grains_discharged"])
    # A discharge campaign given as the recirculating one is refused.
    with pytest.raises(SystemExit):
        main([str(tmp_path / "d"), "--against", str(tmp_path / "d")])
    assert main([str(tmp_path / "r"), "--against", str(tmp_path / "d")]) == 0
    assert "2.70" in capsys.readouterr().out
    # A second discharge campaign gives 3.1 cm its match; the cost per grain is priced there.
    wide = synthetic.make_campaign(outlet_widths=(0.031,), wall_angles=(45.0,),
                                   n_realizations=2, n_grains=8750, seed=7)
    (tmp_path / "w").mkdir()
    wide.to_netcdf(tmp_path / "w" / "campaign.nc")
    assert main([str(tmp_path / "r"), "--against", str(tmp_path / "d"), str(tmp_path / "w"),
                 "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    r, d = rows[1]["recirculating"], rows[1]["discharge"]
    assert d["realizations"] == 2
    per_grain = lambda x: x["grain_steps"] / x["grains_discharged"]  # noqa: E731
    assert rows[1]["steps_per_grain_ratio"] == pytest.approx(per_grain(d) / per_grain(r))
    at_31 = wide["outlet_width"].values == 0.031
    assert d["grain_steps"] == pytest.approx(float(wide["grain_steps"].values[at_31].sum()
                                                   + wide["settle_grain_steps"].values[at_31].sum()))
    assert rows[0]["discharge"]["n_jams"] == int(discharges["n_jams"].values[at(discharges)].sum())
    # Two discharge campaigns at one D: refused, not silently the first; pooled if asked.
    with pytest.raises(SystemExit):
        main([str(tmp_path / "r"), "--against", str(tmp_path / "d"), str(tmp_path / "d")])
    more = synthetic.make_campaign(outlet_widths=(0.027,), wall_angles=(45.0,),
                                   n_realizations=2, n_grains=8750, seed=8)
    (tmp_path / "m").mkdir()
    more.to_netcdf(tmp_path / "m" / "campaign.nc")
    assert main([str(tmp_path / "r"), "--against", str(tmp_path / "d"), str(tmp_path / "m"),
                 "--pool", "--json"]) == 0
    pooled = json.loads(capsys.readouterr().out)[0]["discharge"]
    at_27 = more["outlet_width"].values == 0.027
    assert pooled["pooled"] == 2 and pooled["realizations"] == 4 + 2
    assert pooled["n_jams"] == int(discharges["n_jams"].values[at(discharges)].sum()
                                   + more["n_jams"].values[at_27].sum())
    assert math.isnan(pooled["exponential_p"])  # the survival tests are not pooled
    # The pooled flux is over every realization of the pool, with its standard error.
    fluxes = np.concatenate([discharges["mass_flux"].values[at(discharges)],
                             more["mass_flux"].values[at_27]])
    fluxes = fluxes[np.isfinite(fluxes)]
    assert pooled["mass_flux"] == pytest.approx(fluxes.mean())
    assert pooled["mass_flux_se"] == pytest.approx(fluxes.std(ddof=1) / np.sqrt(fluxes.size))
    # A campaign with no point of the kind its side wants is refused.
    with pytest.raises(SystemExit):
        main([str(tmp_path / "r"), "--against", str(tmp_path / "r")])
    # --split: every jam and every grain on one side of the time, each side's rate tested.
    split = float(np.nanmedian(recirc["jam_time"].values))
    assert main([str(tmp_path / "r"), "--against", str(tmp_path / "d"), "--split", str(split),
                 "--json"]) == 0
    row = json.loads(capsys.readouterr().out)[0]
    r, counts = row["recirculating"], row["recirculating"]["split"]
    mine = np.isin(recirc["jam_task"].values, np.flatnonzero(at(recirc)))
    assert counts["jams"] == [int((recirc["jam_time"].values[mine] < split).sum()),
                              int((recirc["jam_time"].values[mine] >= split).sum())]
    assert sum(counts["grains"]) == pytest.approx(r["grains_discharged"])
    late = row["split"]["late_over_early"]
    assert late["ratio"] == pytest.approx((counts["jams"][1] / counts["grains"][1])
                                          / (counts["jams"][0] / counts["grains"][0]))
    assert set(row["split"]) == {"late_over_early", "early_over_discharges",
                                 "late_over_discharges"}
    with pytest.raises(SystemExit):
        main([str(tmp_path / "r"), "--against", str(tmp_path / "d"), "--split", "0"])
    assert "--split" in capsys.readouterr().err


def test_settle_study_reports_each_packing_and_refused_steps(capsys):
    from bench.settle import main, settle_one

    row = settle_one(300, "gear4", 30.0, 1)
    assert row["outcome"] == "settled" and 0.1 < row["settle_time"] < 3.0
    assert settle_one(300, "gear4", 10.0, 1)["outcome"] == "refused (steps_per_collision)"
    assert main(["--sizes", "300", "--deltas", "30", "--seeds", "1"]) == 0
    assert "1/1 settled" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["--sizes", "many"])


def test_screen_compares_every_point_with_the_reference(tmp_path, capsys):
    import json

    import numpy as np

    from analysis import synthetic
    from analysis.glm import rate_ratio
    from bench.screen import main

    ds = synthetic.make_campaign(outlet_widths=(0.027,), wall_angles=(45.0,), n_realizations=3,
                                 n_grains=8750, extra_axes={"shake_amplitude": [0.005, 0.0075]},
                                 seed=8)
    ds.to_netcdf(tmp_path / "campaign.nc")
    assert main([str(tmp_path), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["point"] for r in rows] == [0, 1]
    ref, other = rows
    assert "rate_ratio" not in ref
    for r in rows:
        tasks = ds["point"].values == r["point"]
        assert r["n_jams"] == int(ds["n_jams"].values[tasks].sum())
        assert r["exposure"] == pytest.approx(float(ds["grains_exited"].values[tasks].sum()))
        assert r["rate_low"] < r["rate"] < r["rate_high"]
        shakes = ds["shakes"].values[np.isin(ds["jam_task"].values, np.flatnonzero(tasks))]
        assert r["shakes_mean"] == pytest.approx(shakes[shakes > 0].mean())
    expected = rate_ratio(other["n_jams"], other["exposure"], ref["n_jams"], ref["exposure"])
    assert other["rate_ratio"]["ratio"] == pytest.approx(expected[0])
    assert other["rate_ratio"]["pvalue"] == pytest.approx(expected[3])
    assert other["flux_ratio"] == pytest.approx(other["mass_flux"] / ref["mass_flux"])
    assert other["changed"] == {"shake_amplitude": 0.0075}
    # Seconds of flow as the exposure; the readable table names the reference.
    assert main([str(tmp_path), "--exposure", "flow", "--reference", "1"]) == 0
    out = capsys.readouterr().out
    assert "per s of flow" in out and "reference" in out and "shake_amplitude = 0.005" in out
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--reference", "5"])
    assert "--reference 5: no such point" in capsys.readouterr().err
