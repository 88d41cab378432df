"""Grid files: validation messages (key, line, what is allowed), products, unions and seeds."""

from __future__ import annotations

import textwrap

import pytest

from campaign.grid import GridError, parse_grid, realization_seed

GOOD = """\
[campaign]
name = "table3"
output = "runs/table3"
realizations = 3
seed = 20131205
[scene]
n_grains = 8750
restitution = 0.5
friction = 0.8
[grid]
outlet_width = [0.027, 0.029, 0.031]
wall_angle = [45.0]
"""


def parse(text: str):
    return parse_grid(textwrap.dedent(text), "g.toml")


def error_of(text: str) -> GridError:
    with pytest.raises(GridError) as info:
        parse(text)
    return info.value


def test_product_of_axes_gives_points_in_order():
    grid = parse(GOOD)
    assert [p.params_dict["outlet_width"] for p in grid.points] == [0.027, 0.029, 0.031]
    assert all(p.scene_dict["n_grains"] == 8750 for p in grid.points)
    assert grid.varying() == ("outlet_width",)
    tasks = grid.tasks()
    assert len(tasks) == 9
    assert len({t.task_id for t in tasks}) == 9
    assert len({t.seed for t in tasks}) == 9
    assert grid.settings.realizations == 3 and grid.settings.seed == 20131205


def test_union_of_grid_tables():
    grid = parse("""\
        [campaign]
        realizations = 1
        seed = 1
        [[grid]]
        outlet_width = [0.027, 0.029]
        wall_angle = [15.0, 30.0]
        [[grid]]
        outlet_width = [0.041]
        wall_angle = [60.0]
        """)
    assert len(grid.points) == 5
    assert grid.points[-1].source == "[[grid]] #2"
    assert set(grid.varying()) == {"outlet_width", "wall_angle"}


def test_seeds_do_not_depend_on_other_points_or_order():
    one = parse(GOOD)
    text = GOOD.replace("[0.027, 0.029, 0.031]", "[0.031, 0.025, 0.027]")
    other = parse(text)
    seeds_one = {(t.params_dict["outlet_width"], t.realization): (t.seed, t.task_id)
                 for t in one.tasks()}
    seeds_other = {(t.params_dict["outlet_width"], t.realization): (t.seed, t.task_id)
                   for t in other.tasks()}
    for key in seeds_one.keys() & seeds_other.keys():
        assert seeds_one[key] == seeds_other[key]
    assert (0.027, 0) in seeds_other and (0.031, 2) in seeds_other


def test_seed_depends_on_root_params_and_index():
    params = {"outlet_width": 0.03, "wall_angle": 45.0}
    base = realization_seed(1, params, 0)
    assert realization_seed(1, params, 0) == base
    assert realization_seed(2, params, 0) != base
    assert realization_seed(1, params, 1) != base
    assert realization_seed(1, {**params, "outlet_width": 0.031}, 0) != base
    assert 0 <= base < 2**63
    # An integer written as such or as a float is the same parameter value once validated.
    a = parse(GOOD.replace("wall_angle = [45.0]", "wall_angle = [45]"))
    b = parse(GOOD)
    assert [t.seed for t in a.tasks()] == [t.seed for t in b.tasks()]


def test_no_grid_is_one_point():
    grid = parse("""\
        [campaign]
        realizations = 2
        seed = 3
        [scene]
        outlet_width = 0.03
        """)
    assert len(grid.points) == 1 and len(grid.tasks()) == 2
    assert grid.settings.name == "g" and str(grid.settings.output) == "runs/g"


# Each malformed file: (text, key named, line, words the message must contain)
BAD = {
    "toml syntax": ("[campaign]\nrealizations = 3\nseed = \n", None, 3, "not valid TOML"),
    "unknown top-level table": ("[campaign]\nrealizations = 1\nseed = 1\n[sceen]\nn_grains = 1\n",
                                "sceen", 4, "did you mean 'scene'"),
    "missing campaign": ("[scene]\nn_grains = 100\n", "campaign", None, "missing [campaign]"),
    "missing seed": ("[campaign]\nrealizations = 1\n", "campaign.seed", 1, "seed: missing"),
    "unknown campaign key": ("[campaign]\nrealizations = 1\nseed = 1\nrealisations = 2\n",
                             "campaign.realisations", 4, "allowed: name"),
    "realizations not int": ("[campaign]\nrealizations = 2.5\nseed = 1\n",
                             "campaign.realizations", 2, "whole number"),
    "realizations zero": ("[campaign]\nrealizations = 0\nseed = 1\n", "campaign.realizations",
                          2, "at least 1"),
    "negative seed": ("[campaign]\nrealizations = 1\nseed = -4\n", "campaign.seed", 3,
                      "[0, 2**63)"),
    "bad checkpoint interval": ("[campaign]\nrealizations = 1\nseed = 1\n"
                                "checkpoint_interval = 0\n", "campaign.checkpoint_interval",
                                4, "> 0"),
    "bad name": ("[campaign]\nname = \"a b/c\"\nrealizations = 1\nseed = 1\n", "campaign.name",
                 2, "letters, digits"),
    "unknown scene key": ("[campaign]\nrealizations = 1\nseed = 1\n[scene]\noutlet = 0.03\n",
                          "scene.outlet", 5, "did you mean 'outlet_width'"),
    "scene wrong type": ("[campaign]\nrealizations = 1\nseed = 1\n[scene]\nn_grains = \"many\"\n",
                         "scene.n_grains", 5, "whole number"),
    "scene out of range": ("[campaign]\nrealizations = 1\nseed = 1\n[scene]\nrestitution = 1.5\n",
                           "scene.restitution", 5, "(0, 1]"),
    "unknown axis": ("[campaign]\nrealizations = 1\nseed = 1\n[grid]\noutlet = [0.03]\n",
                     "grid.outlet", 5, "unknown scene parameter"),
    "empty axis": ("[campaign]\nrealizations = 1\nseed = 1\n[grid]\noutlet_width = []\n",
                   "grid.outlet_width", 5, "empty axis"),
    "axis not a list": ("[campaign]\nrealizations = 1\nseed = 1\n[grid]\noutlet_width = 0.03\n",
                        "grid.outlet_width", 5, "must be a list"),
    "axis value out of range": ("[campaign]\nrealizations = 1\nseed = 1\n[grid]\n"
                                "wall_angle = [45.0, 95.0]\n", "grid.wall_angle", 5,
                                "[0, 90)"),
    "axis value wrong type": ("[campaign]\nrealizations = 1\nseed = 1\n[grid]\n"
                              "outlet_width = [0.03, \"wide\"]\n", "grid.outlet_width", 5,
                              "must be a number"),
    "axis also in scene": ("[campaign]\nrealizations = 1\nseed = 1\n[scene]\nfriction = 0.5\n"
                           "[grid]\nfriction = [0.5, 0.8]\n", "grid.friction", 7, "not both"),
    "duplicate in axis": ("[campaign]\nrealizations = 1\nseed = 1\n[grid]\n"
                          "outlet_width = [0.03, 0.03]\n", "grid.outlet_width", 5, "duplicate"),
    "duplicate across tables": ("[campaign]\nrealizations = 1\nseed = 1\n[[grid]]\n"
                                "outlet_width = [0.03]\n[[grid]]\nwall_angle = [60.0]\n"
                                "outlet_width = [0.03]\n", "grid.wall_angle", 7, "duplicate"),
    "grid not a table": ("grid = 3\n[campaign]\nrealizations = 1\nseed = 1\n", "grid", 1,
                         "must be a [grid] table"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_malformed_grid_names_key_and_line(case):
    text, key, line, words = BAD[case]
    error = error_of(text)
    message = str(error)
    assert words in message, message
    if key is not None:
        assert error.key == key, message
        assert key.split(".")[-1] in message, message
    assert error.line == line, message
    if line is not None:
        assert message.startswith(f"g.toml:{line}: "), message


def test_plan_prints_tasks_and_core_hours(tmp_path, capsys):
    from campaign.cli import main

    path = tmp_path / "table3.toml"
    path.write_text(GOOD)
    assert main(["plan", str(path), "--ranks", "4", "--tasks"]) == 0
    out = capsys.readouterr().out
    assert "3 grid points, 9 tasks" in out
    assert "core-hours" in out and "on 4 ranks" in out
    assert "outlet_width=0.027 wall_angle=45" in out
    grid = parse(GOOD)
    for task in grid.tasks():
        assert task.task_id in out and str(task.seed) in out
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.replace("seed = 20131205", "seed = \"x\""))
    assert main(["plan", str(bad)]) == 2
    assert "seed" in capsys.readouterr().err


@pytest.mark.parametrize("case", list(BAD))
def test_malformed_grid_exits_2_before_creating_anything(tmp_path, capsys, case):
    from campaign.cli import main

    text, key, _, _ = BAD[case]
    path = tmp_path / "g.toml"
    path.write_text(text)
    output = tmp_path / "out"
    assert main([str(path), "--output", str(output)]) == 2
    err = capsys.readouterr().err
    assert "error" in err and (key is None or key.split(".")[-1] in err), err
    assert not output.exists()
