"""The dataset schema (campaign/schema.py): one header for the gathered and the synthetic
campaigns, and the CF / xarray conventions, checked on a real tiny campaign.

The real campaign is run as a user runs it (``python -m campaign``, no mpiexec): 2 points x 1
realization of 40 grains with fields, then one task file is removed and the dataset gathered
again, so the same file also has a pending task with missing values.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from analysis import data, synthetic
from campaign import schema
from test_campaign_e2e import environment, run, write_grid

ROOT = Path(__file__).resolve().parent.parent

GRID = """\
[campaign]
name = "schema"
realizations = 1
seed = 11
[scene]
n_grains = 40
hopper_width = 0.06
max_time = 1.5
fields = true
[grid]
outlet_width = [0.019, 0.024]
"""


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    """Output directory of a finished real campaign of 2 tasks (``campaign.nc`` complete)."""
    directory = tmp_path_factory.mktemp("schema")
    grid = write_grid(directory, text=GRID)
    output = directory / "out"
    result = run(grid, output, None)
    assert result.returncode == 0, result.stderr
    return output


@pytest.fixture(scope="module")
def complete(campaign) -> xr.Dataset:
    return xr.load_dataset(campaign / "campaign.nc")


@pytest.fixture(scope="module")
def with_pending(campaign, tmp_path_factory) -> Path:
    """The same campaign gathered again after its second task's file was removed."""
    copy = tmp_path_factory.mktemp("pending") / "out"
    subprocess.run(["cp", "-r", str(campaign), str(copy)], check=True)
    ds = xr.load_dataset(copy / "campaign.nc")
    (copy / "tasks" / f"{ds['task_id'].values[1]}.h5").unlink()
    (copy / "campaign.nc").unlink()
    gathered = subprocess.run([sys.executable, "-m", "campaign", "gather", str(copy)],
                              env=environment(copy), capture_output=True, text=True,
                              timeout=120)
    assert gathered.returncode == 0, gathered.stderr
    return copy / "campaign.nc"


def header(ds: xr.Dataset) -> dict:
    """Everything about a dataset but its values: dimension names, each variable's dims,
    dtype in memory and in the file, whether it is a coordinate, its attributes, its
    _FillValue; the names of the global attributes."""
    def kind(dtype) -> str:
        dtype = np.dtype(dtype)
        return "str" if dtype.kind in "OUS" else dtype.str.lstrip("<>|=")

    def fill(encoding):
        value = encoding.get("_FillValue")
        if value is None:
            return None
        return "nan" if isinstance(value, float) and math.isnan(value) else int(value)

    def attrs(variable):
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                for k, v in variable.attrs.items()}

    return {
        "dims": sorted(ds.dims),
        "coords": sorted(ds.coords),
        "variables": {
            name: {"dims": v.dims, "dtype": kind(v.dtype),
                   "file_dtype": kind(v.encoding.get("dtype", v.dtype)),
                   "attrs": attrs(v), "_FillValue": fill(v.encoding)}
            for name, v in ds.variables.items()},
        "global_attributes": sorted(ds.attrs),
    }


def test_synthetic_header_equals_a_real_campaign(complete, campaign, tmp_path):
    """Dims, dtypes, attributes and fill values of every variable, as built in memory and as
    read back from a file, are the same for a synthetic campaign and a real one."""
    fake = synthetic.make_campaign(outlet_widths=(0.03, 0.04), wall_angles=(60.0,),
                                   n_realizations=1, fields=True)
    real = header(complete)
    real["global_attributes"].append("synthetic_truth")
    real["global_attributes"].sort()
    built = header(fake)
    assert built == real
    # The synthetic one written and read back as the gather writes campaign.nc.
    path = tmp_path / "synthetic.nc"
    fake.to_netcdf(path, format="NETCDF4", engine="netcdf4")
    assert header(xr.load_dataset(path)) == real
    # Both declare exactly the schema's variables (with fields) and nothing else.
    scene = {"outlet_width", "wall_angle"}
    assert set(complete.variables) - scene == set(schema.VARIABLES)


def test_status_is_an_integer_flag_variable_that_decodes(complete, with_pending):
    status = complete["status"]
    assert status.dtype == np.int8 and "units" not in status.attrs
    assert list(status.attrs["flag_values"]) == list(range(len(schema.STATUSES)))
    assert status.attrs["flag_meanings"].split() == list(schema.STATUSES)
    assert set(schema.status_names(status)) <= set(schema.FINISHED_STATUSES)
    ds = xr.load_dataset(with_pending)
    names = schema.status_names(ds["status"])
    assert names[1] == "pending" and names[0] in schema.FINISHED_STATUSES
    assert data.status_counts(ds) == {names[0]: 1, "pending": 1}
    assert list(data.finished_mask(ds).values) == [True, False]


def test_finished_statuses_are_the_kernels():
    from kernel.layout import FINISHED

    # Two declarations that cannot be one (campaign must not import the kernel, the kernel no
    # campaign module): the kernel's status codes and the dataset's flag order, kept equal here.
    assert schema.FINISHED_STATUSES == tuple(FINISHED.values())
    from campaign.worker import KERNEL_STATUSES

    assert KERNEL_STATUSES is schema.FINISHED_STATUSES
    assert data.FINISHED_STATUSES is schema.FINISHED_STATUSES


def test_missing_integers_are_masked_so_sums_are_right(complete, with_pending):
    ds = xr.load_dataset(with_pending)
    for name in ("n_jams", "grains_exited", "n_steps", "grain_steps", "final_flow_censored",
                 "rank"):
        assert ds[name].encoding["_FillValue"] == -1, name
        assert np.isnan(ds[name].values[1]), name
        assert ds[name].values[0] == complete[name].values[0], name
    assert int(ds["n_jams"].sum()) == int(complete["n_jams"].values[0])
    assert int(ds["n_jams"].count()) == 1
    assert np.isnan(ds["grains_remaining"].values[1]).all()
    # On disk the missing value is the fill value, which netCDF4 masks itself.
    with netCDF4.Dataset(with_pending) as nc:
        n_jams = nc["n_jams"][:]
        assert nc["n_jams"]._FillValue == -1
        assert np.ma.is_masked(n_jams) and n_jams.mask.tolist() == [False, True]
    # The analysis reads it: the pending point has no jams and no discharged grains.
    from analysis import jamprob

    pts = jamprob.per_point(ds)
    np.testing.assert_array_equal(pts["n_jams"].values, [complete["n_jams"].values[0], 0])
    assert float(pts["grains_discharged"].values[1]) == 0
    assert float(pts["grains_discharged"].values[0]) == complete["grains_exited"].values[0]


def test_every_float_has_a_nan_fill_value(with_pending):
    """docs/dataset.md: a missing float is NaN, declared as _FillValue = NaN on every float
    variable (field cell centres and bounds included), so that readers other than xarray
    mask it too; the coordinates that are never missing (scene parameters, sample_time) have
    none."""
    never_missing = set(schema.SCENE_PARAMETERS) | {"sample_time"}
    with netCDF4.Dataset(with_pending) as nc:
        floats = [name for name, v in nc.variables.items() if np.dtype(v.dtype).kind == "f"]
        assert {"mass_flux", "jam_time", "speed_mean", "field_x", "field_x_bounds"} <= set(floats)
        for name in floats:
            if name in never_missing:
                assert "_FillValue" not in nc[name].ncattrs(), name
            else:
                assert math.isnan(nc[name]._FillValue), name


def test_no_units_on_strings_and_units_on_every_number(complete):
    for name, variable in complete.variables.items():
        if name.endswith("_bounds"):  # CF 7.1: inherit from their coordinate
            assert not variable.attrs, name
            continue
        assert variable.attrs.get("long_name"), name
        is_string = variable.dtype.kind in "OUS"
        is_flag = "flag_meanings" in variable.attrs  # status, stop_reason: CF flags, no units
        assert ("units" in variable.attrs) == (not is_string and not is_flag), name


def test_sample_time_is_the_dimension_of_n_of_t(complete):
    n_t = complete["grains_remaining"]
    assert n_t.dims == ("task", "sample_time")
    assert "sample_time" in complete.indexes
    np.testing.assert_array_equal(n_t.sel(sample_time=0.0).values, [40, 40])
    at = n_t.sel(sample_time=0.25)  # a decimal time finds its sample
    assert at.shape == (2,) and (at.values <= 40).all()
    np.testing.assert_array_equal(at.values, n_t.values[:, 25])


def test_field_axes_are_coordinates_with_bounds(complete):
    for axis, dim in (("x", "fx"), ("y", "fy")):
        centre = complete[f"field_{axis}"]
        assert f"field_{axis}" in complete.coords and centre.dims == (dim,)
        bounds = complete[centre.attrs["bounds"]]
        assert bounds.dims == (dim, schema.BOUNDS_DIM)
        lower, upper = bounds.values[:, 0], bounds.values[:, 1]
        assert (lower < centre.values).all() and (centre.values < upper).all()
        np.testing.assert_allclose(lower[1:], upper[:-1])  # cells tile the grid
        np.testing.assert_allclose(centre.values, 0.5 * (lower + upper))


def test_global_attributes(complete):
    attrs = complete.attrs
    assert attrs["Conventions"] == "CF-1.10"
    assert "featureType" not in attrs
    assert "10.1007/s10035-013-0473-z" in attrs["references"]
    assert "Kondic" in attrs["references"] and "Granular Matter 16, 235" in attrs["references"]
    assert attrs["source"].startswith(f"hopperflow {attrs['hopperflow_version']}")
    lines = attrs["history"].splitlines()
    assert len(lines) == 2 and "--output" in lines[0] and "campaign gather" in lines[1]
    for name in schema.PROVENANCE_ATTRIBUTES:
        assert name in attrs, name


def _documented_rows() -> dict[str, tuple[str, str]]:
    text = (ROOT / "docs" / "dataset.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `([a-z_]+)` \| (\w+) \|([^|]*)\|", text, flags=re.M)
    return {name: (dtype, units.strip()) for name, dtype, units in rows}


def test_docs_match_the_schema():
    rows = _documented_rows()
    for name, variable in schema.VARIABLES.items():
        assert name in rows, f"{name} has no row in docs/dataset.md"
        assert rows[name] == (variable.dtype, variable.units or ""), name
    text = (ROOT / "docs" / "dataset.md").read_text(encoding="utf-8")
    for needle in ("_FillValue = -1", "_FillValue = NaN", "featureType", "flag_meanings",
                   "sample_time", "bounds", "references", "history", "source"):
        assert needle in text, needle


def test_every_scene_parameter_has_units_and_a_name():
    import dataclasses

    from kernel.scene import Scene

    fields = {f.name for f in dataclasses.fields(Scene)}
    assert fields == set(schema.SCENE_PARAMETERS)
    strings = {f.name for f in dataclasses.fields(Scene) if f.type in ("str", str)}
    assert strings == {n for n, (units, _) in schema.SCENE_PARAMETERS.items() if units is None}


def _one_task_inputs() -> dict:
    """The smallest valid arguments of schema.assemble: one finished task, no jams."""
    task = {name: [1.0] for name in schema.TASK_INPUTS}
    task.update(status=["empty"], stop_reason=["fixed_design"], error=[""], task_id=["t0"],
                point=[0], realization=[0], seed=[7], n_grains=[40])
    return dict(task=task, jam={name: [] for name in schema.JAM_INPUTS},
                shake={name: [] for name in schema.SHAKE_INPUTS}, sample_time=[0.0],
                grains_remaining=[[40]], scene={"outlet_width": [0.03], "wall_angle": [60.0]},
                attrs={name: "" for name in schema.PROVENANCE_ATTRIBUTES})


def test_assemble_refuses_what_the_schema_does_not_have():
    ds = schema.assemble(**_one_task_inputs())
    assert schema.status_names(ds["status"]).tolist() == ["empty"]
    assert ds["n_jams"].encoding == {"dtype": np.dtype("int64"), "_FillValue": -1}
    cases = [
        (lambda a: a["task"].update(status=["finished"]), "unknown task status 'finished'"),
        (lambda a: a["task"].update(stop_reason=["done"]), "unknown stop reason 'done'"),
        (lambda a: a["task"].update(n_jams=[1.5]), "n_jams must hold non-negative integers"),
        (lambda a: a["task"].pop("mass_flux"), r"missing \['mass_flux'\]"),
        (lambda a: a["task"].update(mas_flux=[1.0]), r"unknown \['mas_flux'\]"),
        (lambda a: a["scene"].update(restitutoin=[0.5]), r"unknown \['restitutoin'\]"),
        (lambda a: a["attrs"].pop("history"), "global attributes missing: history"),
        (lambda a: a["jam"].update(jam_task=[0], jam_time=[1.0]), "jam variable"),
        (lambda a: a["task"].update(n_grains=[math.nan]), "n_grains has missing values"),
    ]
    for change, message in cases:
        arguments = _one_task_inputs()
        change(arguments)
        with pytest.raises(ValueError, match=message):
            schema.assemble(**arguments)


def test_the_report_reads_the_gathered_file(campaign, tmp_path):
    """The whole analysis runs on the new file: every section of the report, no errors."""
    from analysis import report

    copy = tmp_path / "out"
    subprocess.run(["cp", "-r", str(campaign), str(copy)], check=True)
    out = report.write_report(copy, n_resamples=19)
    assert (out / "index.html").exists() and (out / "fits.json").exists()
    errors = out / "errors.txt"
    assert not errors.exists(), errors.read_text() if errors.exists() else ""
