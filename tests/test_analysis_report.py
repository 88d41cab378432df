"""The report end to end, and the helpers under it (schema, fields, tables, convergence).

The campaign-engineer adds the test on a small real campaign; here the report runs on
synthetic campaigns with failed and pending tasks, with and without fields, with an extra grid
axis, and with a single realization per point.
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from analysis import convergence, data, fields, report, synthetic, tables

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory):
    """A partly finished synthetic campaign with fields, written as <output>/campaign.nc."""
    out = tmp_path_factory.mktemp("campaign")
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.036, 0.042), wall_angles=(30.0, 60.0),
                                 n_realizations=4, n_failed=2, n_pending=3, fields=True, seed=5)
    ds.to_netcdf(out / "campaign.nc")
    return out


@pytest.fixture(scope="module")
def report_dir(campaign_dir):
    return report.write_report(campaign_dir, n_resamples=99, max_field_maps=1, snapshots=False)


def test_report_writes_everything(campaign_dir, report_dir):
    assert report_dir == campaign_dir / "report"
    page = (report_dir / "index.html").read_text(encoding="utf-8")
    for name in ("mean_survival", "jam_probability", "mass_flux", "beverloo_k",
                 "jam_rate_time", "jam_rate_grains", "convergence", "grains_remaining",
                 "survival_curve0", "fields_speed_points0_1", "fields_pressure_points0_1"):
        assert (report_dir / "figures" / f"{name}.png").stat().st_size > 1000
        assert (report_dir / "figures" / f"{name}.pdf").exists()
        assert f"figures/{name}.png" in page
    for name in ("survival", "jam_probability", "jam_probability_fits", "mass_flux",
                 "beverloo", "empty_time", "convergence", "jam_rate_time",
                 "mean_survival_by_outlet_width_and_wall_angle", "realizations",
                 "empty_time_by_outlet_width_and_wall_angle"):
        assert (report_dir / "tables" / f"{name}.csv").exists()
        assert (report_dir / "tables" / f"{name}.md").read_text(encoding="utf-8").count("|") > 4
    assert (report_dir / "fields.nc").exists()
    # max_field_maps=1 (`campaign report --field-maps 1`): one pair of points side by side
    # (the fewest the comparison draws), one figure per field quantity.
    drawn = list((report_dir / "figures").glob("fields_*_points*.png"))
    assert len({p.stem.split("_points")[1] for p in drawn}) == 1
    assert len(drawn) == len(fields.QUANTITIES)
    assert not (report_dir / "errors.txt").exists()
    # Strict JSON (no NaN), with the headline fits.
    fits = json.loads((report_dir / "fits.json").read_text(encoding="utf-8"),
                      parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert {"survival", "jam_probability", "mass_flux", "jam_rate", "convergence"} <= set(fits)
    assert len(fits["mass_flux"]["beverloo"]) == 2
    assert fits["campaign"]["status_counts"]["failed"] == 2


def test_report_says_what_is_missing(report_dir):
    page = (report_dir / "index.html").read_text(encoding="utf-8")
    text = re.sub("<[^>]+>", " ", page)
    assert "2 failed" in text and "3 pending" in text
    assert "synthetic failure" in text            # failure messages are listed
    assert "too few jams to decide" in text or "No jams" in text


def test_report_without_fields_with_extra_axis_and_single_realizations(tmp_path):
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.036, 0.07), wall_angles=(60.0,),
                                 extra_axes={"restitution": [0.3, 0.5]}, n_realizations=1,
                                 n_pending=1, seed=1)
    ds.to_netcdf(tmp_path / "campaign.nc")
    out = report.write_report(tmp_path, n_resamples=19, snapshots=False)
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "recorded no coarse-grained fields" in page
    assert "single finished realization" in page
    # θ has one value: it is not an axis; D and restitution are.
    assert (out / "tables" / "mean_survival_by_outlet_width_and_restitution.md").exists()
    assert (out / "tables" / "empty_time_by_outlet_width_and_restitution.csv").exists()
    assert not list((out / "tables").glob("*by_wall_angle*"))
    # Restitution is a material parameter: a table of results by it.
    material = (out / "tables" / "by_material.csv").read_text(encoding="utf-8")
    assert material.splitlines()[0].startswith("restitution,D (cm)")


def test_report_with_nothing_finished(tmp_path):
    ds = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=2,
                                 n_pending=2)
    ds.to_netcdf(tmp_path / "campaign.nc")
    out = report.write_report(tmp_path, snapshots=False)
    assert "nothing to analyse" in (out / "index.html").read_text(encoding="utf-8")


def test_module_entry_point(tmp_path, capsys):
    assert report.main([str(tmp_path / "missing")]) == 2
    assert "no campaign dataset" in capsys.readouterr().err


def test_importing_analysis_compiles_nothing():
    code = ("import sys, analysis, analysis.report, analysis.survival, analysis.jamrate, "
            "analysis.jamprob, analysis.flux, analysis.tables, analysis.fields, "
            "analysis.convergence, analysis.synthetic; "
            "assert 'numba' not in sys.modules, 'numba imported'; "
            "assert 'kernel' not in sys.modules, 'kernel imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def _documented_names(section_title: str) -> list[str]:
    text = (ROOT / "docs" / "dataset.md").read_text(encoding="utf-8")
    section = text.split(f"## {section_title}")[1].split("\n## ")[0]
    return re.findall(r"^\| `([a-z_]+)` \|", section, flags=re.M)


def test_synthetic_campaign_follows_the_documented_schema():
    ds = synthetic.make_campaign(n_realizations=2, n_failed=1, n_pending=1, fields=True)
    for section in ("Variables on `task`", "Variables on `jam`"):
        names = _documented_names(section)
        assert names, f"no variables parsed from docs/dataset.md section {section}"
        for name in names:
            assert name in ds, f"{name} (docs/dataset.md) missing from the synthetic dataset"
    for name in ("outlet_width", "wall_angle", "realization", "seed", "point"):
        assert ds[name].dims == ("task",)
    for name in ("shake_task", "shake_start", "sample_time", "grains_remaining",
                 "grains_exited", "field_x", "field_y", "field_windows", "speed_mean",
                 "pressure_std"):
        assert name in ds
    # Contiguous ragged arrays: jam_count agrees with jam_task.
    np.testing.assert_array_equal(np.bincount(ds["jam_task"].values, minlength=ds.sizes["task"]),
                                  ds["jam_count"].values)
    status = data.status_names(ds["status"])
    assert set(status) >= {"failed", "pending"}
    assert np.isnan(ds["grains_remaining"].values[status == "pending"]).all()
    json.loads(ds.attrs["scene_defaults"])


def test_jammed_intervals_reconstruct_flowing_time():
    ds = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=3,
                                 seed=4)
    for k in range(3):
        jammed = data.jammed_intervals(ds, k)
        flowing = float(ds["end_time"][k]) - np.sum(jammed[:, 1] - jammed[:, 0])
        assert flowing == pytest.approx(float(ds["empty_time"][k]), rel=1e-9)


def test_fields_are_pooled_with_window_weights():
    ds = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=2,
                                 fields=True, seed=0)
    ds["speed_mean"][1] = ds["speed_mean"][1] * 2
    avg = fields.average(ds)
    w = ds["field_windows"].values.astype(float)
    m = ds["speed_mean"].values
    s = ds["speed_std"].values
    mean = (w * m).sum(0) / w.sum(0)
    var = (w * (s**2 + (m - mean) ** 2)).sum(0) / w.sum(0)
    inside = w.sum(0) > 0
    np.testing.assert_allclose(avg["speed_mean"].values[0][inside], mean[inside])
    np.testing.assert_allclose(avg["speed_std"].values[0][inside], np.sqrt(var[inside]))
    no_fields = synthetic.make_campaign(n_realizations=1)
    assert fields.average(no_fields) is None


def test_fields_of_a_point_without_finished_tasks_are_empty_not_an_error():
    """A point whose realizations are all pending (a campaign still running) has no fields;
    the others are pooled as usual."""
    from campaign.schema import status_codes

    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.04), wall_angles=(60.0,),
                                 n_realizations=2, fields=True, seed=3)
    waiting = ds["point"].values == 1
    status = ds["status"].values.copy()
    status[waiting] = status_codes(["pending"] * int(waiting.sum()))
    ds["status"].values = status
    avg = fields.average(ds)
    assert list(avg["n_field_realizations"].values) == [2, 0]
    assert np.isnan(avg["speed_mean"].values[1]).all()
    assert np.isfinite(avg["speed_mean"].values[0]).any()


def test_outline_is_the_kernels_and_a_bad_scene_fails_loudly():
    lines = fields.hopper_outline({"outlet_width": 0.04, "wall_angle": 45.0,
                                   "hopper_width": 0.4, "n_grains": 1000, "not_a_key": 1})
    right, left = lines
    assert right[-1].tolist() == [0.02, 0.0]                  # the outlet rim at x = D/2
    np.testing.assert_allclose(left[:, 0], -right[:, 0])
    assert right[0, 0] == 0.2 and right[0, 1] > right[1, 1]   # side wall at W/2 above
    slope = np.diff(right[1:3], axis=0)[0]
    assert np.degrees(np.arctan(slope[1] / slope[0])) == pytest.approx(45.0)   # the incline
    # There is no made-up outline to fall back on: an invalid scene is an error naming it.
    with pytest.raises(ValueError, match="wall_angle"):
        fields.hopper_outline({"outlet_width": 0.04, "wall_angle": 120.0})


def test_tables_by_axes_and_markdown():
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.04), wall_angles=(30.0, 60.0),
                                 n_realizations=3, seed=0)
    empty = tables.empty_time(ds)
    (suffix, frame, caption), = tables.by_axes(
        empty, [("empty_time", "empty_time_se", "mean empty time ± s.e. (s)")])
    assert suffix == "empty_time_by_outlet_width_and_wall_angle"
    assert list(frame.columns) == ["θ = 30°", "θ = 60°"]
    assert list(frame.index) == ["3", "4"]
    assert "±" in frame.iloc[0, 0]
    md = tables.markdown(frame, index=True)
    assert md.splitlines()[0] == "| D (cm) | θ = 30° | θ = 60° |"


def _two_wall_models(**kw):
    """Two wall models (one [[grid]] table each) at one D and θ."""
    return synthetic.make_campaign(
        outlet_widths=(0.03,), wall_angles=(60.0,),
        joint_axes={"wall_particle_spacing": [1.0, 0.5], "wall_friction": [0.8, 0.2]}, **kw)


def test_co_varying_parameters_are_one_axis_and_single_values_none():
    pts = data.points(_two_wall_models(n_realizations=2))
    axes, fixed = data.grid_axes(pts)
    assert [a.parameters for a in axes] == [("wall_particle_spacing", "wall_friction")]
    assert axes[0].values == [(1.0, 0.8), (0.5, 0.2)]           # grid order, not sorted
    assert not axes[0].numeric and axes[0].is_material
    assert fixed == {"outlet_width": 0.03, "wall_angle": 60.0}
    # A Cartesian product keeps its factors apart, even when one has two values.
    pts = data.points(synthetic.make_campaign(n_realizations=1,
                                              extra_axes={"wall_friction": [0.2, 0.8]}))
    assert [a.parameters for a in data.grid_axes(pts)[0]] == [
        ("outlet_width",), ("wall_angle",), ("wall_friction",)]


def test_two_wall_models_give_categories_and_one_table_per_axis(tmp_path):
    ds = _two_wall_models(n_realizations=4, seed=2)
    ds.to_netcdf(tmp_path / "campaign.nc")
    out = report.write_report(tmp_path, n_resamples=19, snapshots=False)
    assert not (out / "errors.txt").exists()
    names = sorted(p.stem for p in (out / "tables").glob("*.csv"))
    by_axis = [n for n in names if "_by_" in n]
    assert by_axis == ["empty_time_by_wall_particle_spacing+wall_friction",
                       "survival_by_wall_particle_spacing+wall_friction"]
    survival_table = (out / "tables" / f"{by_axis[1]}.csv").read_text(encoding="utf-8")
    assert len(survival_table.splitlines()) == 3               # header and the two models
    assert "by_material" in names and "realizations" in names
    from analysis import figures, survival

    surv = survival.fit(ds, n_resamples=19)
    fig = figures.mean_survival(surv)
    ax = fig.axes[0]
    assert ax.get_xlim() == (-0.6, 1.6)                       # two categories, not a D axis
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks == ["wall_particle_spacing = 1\nwall_friction = 0.8",
                     "wall_particle_spacing = 0.5\nwall_friction = 0.2"]
    assert "D = 3 cm" in ax.get_title()                        # the fixed values are named


def test_a_series_alone_at_its_category_sits_on_the_tick_and_shared_ones_are_dodged():
    from analysis import figures, survival

    # Each wall model runs for its own time: the run length makes the series, one per model.
    ds = synthetic.make_campaign(
        outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=3, seed=4,
        joint_axes={"wall_particle_spacing": [1.0, 0.5], "wall_friction": [0.8, 0.2],
                    "max_time": [30.0, 60.0]})
    layout = figures.PointLayout(survival.fit(ds, n_resamples=19))
    assert layout.categorical and len(layout.series) == 2
    assert [list(layout.positions(m, c)) for c, m in enumerate(layout.series)] == [[0.0], [1.0]]
    # Two series at both categories: each tick holds both, one either side of it.
    ds = _two_wall_models(n_realizations=3, seed=4, extra_axes={"max_time": [30.0, 60.0]})
    layout = figures.PointLayout(survival.fit(ds, n_resamples=19))
    assert layout.categorical and len(layout.series) == 2
    shown = [layout.positions(m, c) for c, m in enumerate(layout.series)]
    assert np.allclose(shown[0], [-0.075, 0.925]) and np.allclose(shown[1], [0.075, 1.075])


def test_a_single_jam_rate_panel_is_as_wide_as_its_title():
    from analysis import figures, jamrate

    ds = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=4,
                                 seed=3)
    fig = figures.jam_rate(jamrate.fit(ds, axis="grains"))
    fig.canvas.draw()
    title = fig._suptitle.get_window_extent()
    assert title.x0 >= 0 and title.x1 <= fig.bbox.x1     # nothing cut at the edges
    assert fig.get_figwidth() >= 6.0


def test_log_axes_within_a_decade_label_one_two_three_five_as_plain_numbers():
    from analysis import figures

    labels = [figures._plain_125(v) for v in (0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 0.9, 1.0, 3e-5)]
    assert labels == ["0.1", "0.2", "0.3", "", "0.5", "", "", "1", "3e-05"]


def test_a_long_legend_wraps_to_the_width_of_a_single_panel():
    from analysis import figures

    # One outlet (one panel) and two long series labels: the legend must not be wider than
    # the figure, or the saved image is widened around a narrow panel.
    ds = synthetic.make_campaign(
        outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=2, seed=1,
        joint_axes={"wall_particle_spacing": [1.0, 0.5], "wall_friction": [0.8, 0.2],
                    "max_time": [30.0, 60.0]})
    fig = figures.grains_remaining(ds)
    fig.canvas.draw()
    legend = fig.legends[0].get_window_extent()
    assert legend.x0 >= 0 and legend.x1 <= fig.bbox.x1


def test_discharge_curves_leave_out_recirculating_hoppers_and_say_so():
    from analysis import figures

    ds = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=2,
                                 seed=1, joint_axes={"recirculate": [False, True],
                                                     "max_time": [30.0, 60.0]})
    fig = figures.grains_remaining(ds)
    assert "recirculating hoppers (N held at their fill) not drawn" in fig._suptitle.get_text()
    assert len(fig.axes[0].get_lines()) == 2                  # the discharge's two realizations
    # Only recirculating hoppers: the panel says why it is empty.
    scene = json.loads(ds.attrs["scene_defaults"])
    only = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=2,
                                   seed=1)
    only.attrs["scene_defaults"] = json.dumps({**scene, "recirculate": True})
    fig = figures.grains_remaining(only)
    assert not fig.axes[0].get_lines()
    assert "recirculating hoppers only" in fig.axes[0].texts[0].get_text()


def test_per_realization_table_lists_every_finished_realization():
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.04), wall_angles=(60.0,),
                                 n_realizations=3, n_pending=1, seed=4)
    frame = tables.per_realization(ds)
    finished = data.finished_mask(ds).values
    assert len(frame) == finished.sum()
    assert list(frame["jams"]) == list(ds["n_jams"].values[finished].astype(int))
    k = int(np.flatnonzero(finished & (ds["n_jams"].values > 0))[0])
    row = frame[(frame["point"] == int(ds["point"].values[k]))
                & (frame["realization"] == int(ds["realization"].values[k]))].iloc[0]
    jams = data.jams_of_tasks(ds, np.array([k]))
    np.testing.assert_allclose(row["mean survival (s)"], ds["survival_time"].values[jams].mean())


def test_legends_list_only_what_is_drawn():
    from analysis import figures, jamprob

    # No jams anywhere: the jam-probability plot has upper bounds only, and says so.
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.04), wall_angles=(30.0, 60.0),
                                 n_realizations=2, jam_intercept=-30.0, seed=1)
    points = jamprob.per_point(ds, 0.95)
    fig = figures.jam_probability(points, jamprob.fit(ds, 0.95))
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels and all("no jams" in label for label in labels)
    fig = figures.grains_remaining(ds)
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["θ = 30°", "θ = 60°"]
    assert [ax.get_title() for ax in fig.axes if ax.get_visible()] == ["D = 3 cm", "D = 4 cm"]


def test_fields_of_two_wall_angles_share_a_colour_scale():
    from analysis import figures

    ds = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(30.0, 60.0),
                                 n_realizations=2, fields=True, seed=0)
    avg = fields.average(ds)
    pts = data.points(ds)
    outlines = [fields.hopper_outline(data.scene_of_point(ds, pts, i)) for i in (0, 1)]
    fig = figures.field_comparison(avg, (0, 1), outlines, "speed")
    from matplotlib.collections import QuadMesh

    # The four panels come first; the colour bars (which draw meshes too) after them.
    meshes = [c for ax in fig.axes[:4] for c in ax.collections if isinstance(c, QuadMesh)]
    assert len(meshes) == 4
    assert meshes[0].get_clim() == meshes[1].get_clim()      # the mean row
    assert meshes[2].get_clim() == meshes[3].get_clim()      # the fluctuation row
    both = np.concatenate([avg["speed_mean"].values[i].ravel() for i in (0, 1)])
    assert meshes[0].get_clim()[1] == pytest.approx(np.nanmax(both))


def test_report_text_names_the_paper_not_an_internal_word():
    for path in list((ROOT / "analysis").glob("*.py")) + list((ROOT / "docs").glob("*.md")) \
            + [ROOT / "README.md"]:
        text = path.read_text(encoding="utf-8").lower()
        assert "seed paper" not in text and "seed-paper" not in text, path


def test_convergence_plan_follows_inverse_square_root():
    ds = synthetic.make_campaign(outlet_widths=(0.03,), wall_angles=(60.0,), n_realizations=6,
                                 seed=0)
    plan = convergence.plan(ds, target=0.05)
    rel = float(plan["relative_error"].sel(statistic="mean_survival")[0])
    assert rel == pytest.approx(1 / np.sqrt(ds["n_jams"].sum()))
    needed = float(plan["realizations_needed"].sel(statistic="mean_survival")[0])
    assert needed == np.ceil(6 * (rel / 0.05) ** 2)
    hist = convergence.history(ds)
    assert np.all(np.diff(hist["core_hours"].values[0]) > 0)


def test_a_failing_section_is_reported_and_the_rest_written(tmp_path, monkeypatch):
    from analysis import jamprob

    def broken(*args, **kwargs):
        raise RuntimeError("deliberately broken for the test")

    monkeypatch.setattr(jamprob, "fit", broken)
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.036, 0.042), wall_angles=(60.0,),
                                 n_realizations=2, seed=2)
    out = report.build_report(ds, tmp_path / "report", n_resamples=19)
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "jam probability section could not be computed" in page
    assert "deliberately broken" in (out / "errors.txt").read_text(encoding="utf-8")
    assert (out / "figures" / "mass_flux.png").exists()         # later sections still ran
    assert (out / "figures" / "convergence.png").exists()


def test_figures_state_the_confidence_their_bars_were_computed_at():
    from analysis import figures, flux, synthetic

    ds = synthetic.make_campaign(outlet_widths=(0.028, 0.034, 0.04, 0.046), wall_angles=(60.0,),
                                 n_realizations=4, seed=1)
    points = flux.per_point(ds, confidence=0.9)
    fig = figures.flux_beverloo(points, flux.fit(ds, points, confidence=0.9))
    title = fig.axes[0].get_title()
    assert "90 %" in title and "95 %" not in title
    # The bars are the Student t interval computed at that level.
    bars = fig.axes[0].containers[0][2][0].get_segments()
    low_high = np.array([[seg[0][1], seg[1][1]] for seg in bars]) / 1e3
    np.testing.assert_allclose(np.sort(low_high, axis=1),
                               np.column_stack([points["mass_flux_low"].values,
                                                points["mass_flux_high"].values]), rtol=1e-12)
