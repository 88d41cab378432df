"""The report on a small real campaign (kernel + campaign), marked slow.

Runs a 6-point, 12-realization campaign of 150 grains on one rank, then the report. Deselected
unless ``--runslow`` (when the suite's conftest offers it) or ``-m slow`` is given.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

GRID = """
[campaign]
name = "tiny"
output = "{output}"
realizations = 2
seed = 7

[scene]
n_grains = 150
hopper_width = 0.10
max_time = 8.0
fields = true

[grid]
outlet_width = [0.02, 0.025, 0.03]
wall_angle = [45.0, 60.0]
"""


def _slow_enabled(config) -> bool:
    return bool(config.getoption("--runslow", default=False)) or "slow" in (
        config.getoption("markexpr", default="") or "")


@pytest.mark.slow
def test_report_on_a_tiny_real_campaign(tmp_path, request):
    if not _slow_enabled(request.config):
        pytest.skip("slow: run with --runslow or -m slow")
    pytest.importorskip("campaign.cli")
    output = tmp_path / "out"
    grid = tmp_path / "tiny.toml"
    grid.write_text(GRID.format(output=output), encoding="utf-8")
    subprocess.run([sys.executable, "-m", "campaign", str(grid), "--no-report"], cwd=ROOT,
                   check=True, timeout=1200)
    from analysis import report

    out = report.write_report(output, n_resamples=49)
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "What the data do and do not support" in page
    fits = json.loads((out / "fits.json").read_text(encoding="utf-8"))
    assert len(fits["survival"]) == 6
    assert (out / "figures" / "mass_flux.png").exists()
