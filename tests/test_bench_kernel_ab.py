"""The kernel A/B harness's arguments and arithmetic (no worker is started, nothing is timed)."""

from __future__ import annotations

import pytest

from bench import kernel_ab
from kernel import layout as L


def test_rounds_steps_and_revisions_are_checked_before_any_work(capsys):
    with pytest.raises(SystemExit):
        kernel_ab.parse_args(["--a", "HEAD", "--b", "HEAD", "--rounds", "3"])
    assert "--rounds must be >= 5" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        kernel_ab.parse_args(["--a", "HEAD", "--b", "HEAD", "--steps", "0"])
    assert "--steps must be >= 1, got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        kernel_ab.parse_args(["--a", "HEAD", "--b", "no-such-revision-xyz"])
    assert "'no-such-revision-xyz' is not a commit" in capsys.readouterr().err


def test_revisions_resolve_to_full_hashes_and_defaults():
    args = kernel_ab.parse_args(["--a", "HEAD", "--b", "HEAD"])
    assert len(args.sha_a) == 40 and args.sha_a == args.sha_b
    assert (args.rounds, args.steps) == (7, 5000)
    assert args.work == args.repo / "runs" / "kernel_ab"


def test_speedup_is_the_median_of_per_round_ratios_of_cpu_per_grain_step():
    # B is twice as fast in rounds 1 and 3; round 2 is a burst of load on A only (ratio 4),
    # one outlier among three. Rounds with different grain-steps are compared per grain-step.
    a = [{"cpu": 2.0, "grain_steps": 1000}, {"cpu": 8.0, "grain_steps": 1000},
         {"cpu": 4.0, "grain_steps": 2000}]
    b = [{"cpu": 1.0, "grain_steps": 1000}, {"cpu": 2.0, "grain_steps": 1000},
         {"cpu": 1.0, "grain_steps": 1000}]
    s = kernel_ab.speedup(a, b)
    assert s["ratios"] == pytest.approx([2.0, 4.0, 2.0])
    assert s["speedup"] == pytest.approx(2.0)
    assert (s["speedup_min"], s["speedup_max"]) == pytest.approx((2.0, 4.0))
    with pytest.raises(ValueError):
        kernel_ab.speedup(a, b[:2])


def test_variants_name_real_layout_slots():
    for change in kernel_ab.VARIANTS.values():
        for group in ("iprm", "prm"):
            for key, value in change.get(group, {}).items():
                assert key.startswith("I_" if group == "iprm" else "P_")
                assert isinstance(getattr(L, key), int)
                if isinstance(value, str):
                    getattr(L, value)


def test_compile_ratio_is_the_median_of_the_rounds_cpu_ratios():
    a = [{"cpu": 30.0, "wall": 31.0}, {"cpu": 40.0, "wall": 45.0}, {"cpu": 36.0, "wall": 36.5}]
    b = [{"cpu": 15.0, "wall": 16.0}, {"cpu": 30.0, "wall": 30.0}, {"cpu": 18.0, "wall": 19.0}]
    s = kernel_ab.compile_ratio(a, b)
    assert s["ratios"] == [0.5, 0.75, 0.5]
    assert (s["compile_ratio"], s["compile_ratio_min"], s["compile_ratio_max"]) == (0.5, 0.5, 0.75)
    assert (s["cpu_a"], s["cpu_b"], s["wall_b"]) == (36.0, 18.0, 19.0)
    with pytest.raises(ValueError):
        kernel_ab.compile_ratio(a, b[:1])
    assert kernel_ab.parse_args(["--a", "HEAD", "--b", "HEAD", "--compile"]).compile
