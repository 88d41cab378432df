"""The command's conventions, checked as a user meets them: the ``campaign`` command run in a
subprocess, its exit status and what it writes to stdout and stderr."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pytest

from analysis import synthetic

ROOT = Path(__file__).resolve().parents[1]


def campaign(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "campaign", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd or ROOT, timeout=300)


def test_version_is_the_package_metadata():
    result = campaign("--version")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"campaign (hopperflow) {version('hopperflow')}"


def test_misspelt_command_gets_a_suggestion(tmp_path):
    result = campaign("staus", tmp_path, cwd=tmp_path)
    assert result.returncode == 2
    assert "did you mean 'status'?" in result.stderr
    assert "unrecognized arguments" not in result.stderr
    assert result.stdout == ""


def test_an_unknown_word_is_not_mistaken_for_a_grid_file(tmp_path):
    result = campaign("frobnicate", cwd=tmp_path)
    assert result.returncode == 2
    assert "'frobnicate' is neither a command" in result.stderr
    assert "did you mean" not in result.stderr
    assert "plan, status" in result.stderr


def test_usage_on_error_goes_to_stderr(tmp_path):
    bare = campaign(cwd=tmp_path)
    assert bare.returncode == 2 and bare.stdout == ""
    assert bare.stderr.startswith("usage: campaign") and "required" in bare.stderr
    bad_option = campaign("status", tmp_path, "--no-such-option")
    assert bad_option.returncode == 2 and bad_option.stdout == ""
    assert "usage: campaign status" in bad_option.stderr
    # Help that was asked for is output, not an error.
    asked = campaign("--help")
    assert asked.returncode == 0 and asked.stdout.startswith("usage: campaign")


def test_binary_grid_file_is_refused(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_bytes(b"\x89HDF\r\n\x1a\n\x00\x00\xff\xfe" * 8)
    for args in ((grid,), ("plan", grid)):
        result = campaign(*args, cwd=tmp_path)
        assert result.returncode == 2, result.stderr
        assert "not a text file" in result.stderr and str(grid) in result.stderr
        assert "Traceback" not in result.stderr and "UnicodeDecodeError" not in result.stderr
    assert not (tmp_path / "runs").exists()


@pytest.fixture(scope="module")
def unmeasured_density(tmp_path_factory):
    """A campaign whose packings were too small to measure a packing fraction, as tiny scenes
    give: every bulk density is NaN, while the fluxes are finite."""
    output = tmp_path_factory.mktemp("unmeasured")
    ds = synthetic.make_campaign(outlet_widths=(0.03, 0.035, 0.04), wall_angles=(60.0,),
                                 n_realizations=3, seed=1)
    ds["bulk_density"][:] = np.nan
    ds.to_netcdf(output / "campaign.nc")
    return output


def _fits(output: Path) -> dict:
    return json.loads((output / "report" / "fits.json").read_text(encoding="utf-8"))


def _gof_pvalues(output: Path) -> list:
    return [p["gof_pvalue"] for p in _fits(output)["survival"]]


def _flux_bounds(output: Path) -> list:
    return [p["mass_flux_low"] for p in _fits(output)["mass_flux"]["points"]]


def test_report_options_and_no_numpy_warnings(unmeasured_density):
    common = ("report", unmeasured_density, "--confidence", "0.9", "--resamples", "19",
              "--field-maps", "0")
    first = campaign(*common, "--seed", "3")
    assert first.returncode == 0, first.stderr
    # The packing-fraction-less campaign printed "flux.py:71: RuntimeWarning: Mean of empty
    # slice" here; nothing but the command's own lines may reach the console.
    assert "Warning" not in first.stderr, first.stderr
    assert _fits(unmeasured_density)["confidence"] == 0.9
    gof_3, flux_3 = _gof_pvalues(unmeasured_density), _flux_bounds(unmeasured_density)
    again = campaign(*common, "--seed", "4")
    assert again.returncode == 0, again.stderr
    assert _gof_pvalues(unmeasured_density) != gof_3     # the seed reaches the bootstrap
    assert _flux_bounds(unmeasured_density) == flux_3    # the flux's t interval has no seed


@pytest.mark.parametrize("option, value, message", [
    ("--confidence", "1.5", "between 0 and 1"),
    ("--seed", "-1", ">= 0"),
    ("--field-maps", "two", "must be an integer, got 'two'"),
    ("--confidence", "high", "must be a number"),
])
def test_report_option_out_of_range(unmeasured_density, option, value, message):
    result = campaign("report", unmeasured_density, option, value)
    assert result.returncode == 2 and message in result.stderr and option in result.stderr


def test_report_failure_is_a_message_with_exit_1(tmp_path):
    (tmp_path / "campaign.nc").write_bytes(b"not a netCDF file")
    result = campaign("report", tmp_path)
    assert result.returncode == 1
    assert "campaign: error: the report failed" in result.stderr and "intact" in result.stderr
    assert "Traceback" not in result.stderr
    assert (tmp_path / "campaign.nc").read_bytes() == b"not a netCDF file"
    detailed = campaign("report", tmp_path, "--traceback")
    assert detailed.returncode == 1 and "Traceback" in detailed.stderr


def test_report_without_a_dataset_exits_2(tmp_path):
    result = campaign("report", tmp_path)
    assert result.returncode == 2 and "campaign gather" in result.stderr


GRID = """
[campaign]
name = "costly"
realizations = 2
seed = 7
[scene]
n_grains = 30
hopper_width = 0.06
[grid]
outlet_width = [0.02, 0.025]
"""


def test_a_failing_cost_estimate_stops_plan_and_run(tmp_path, monkeypatch, capsys):
    """A bug in the cost model used to become a cost of 0, a wrong plan and a reordered
    schedule; now plan and run refuse with a message naming the point, before any work."""
    import kernel
    from campaign.cli import main

    def broken(scene, **_):
        raise ZeroDivisionError("no rate")

    monkeypatch.setattr(kernel, "estimate_cost", broken)
    grid = tmp_path / "costly.toml"
    grid.write_text(GRID)
    assert main(["plan", str(grid)]) == 2
    err = capsys.readouterr().err
    assert "estimate_cost failed for point 0" in err and "no rate" in err
    output = tmp_path / "out"
    output.mkdir()
    (output / "tasks").mkdir()
    assert main([str(grid), "--output", str(output), "--fresh"]) == 2
    err = capsys.readouterr().err
    assert "estimate_cost failed for point 0" in err
    assert (output / "tasks").is_dir()       # --fresh deleted nothing
