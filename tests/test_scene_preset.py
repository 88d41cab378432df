"""The numerical presets (kernel.scene.PRESETS): what they set, and their validation at the edge."""

from __future__ import annotations

import textwrap

import pytest

from campaign.grid import GridError, parse_grid
from kernel.scene import PRESETS, Scene, SceneError

GRID = """\
[campaign]
realizations = 1
seed = 1
[scene]
n_grains = 300
hopper_width = 0.08
{scene}
[grid]
outlet_width = [0.03]
{axes}
"""


def grid_text(scene: str = "", axes: str = "") -> str:
    return textwrap.dedent(GRID).format(scene=scene, axes=axes)


def test_fast_preset_sets_verlet_at_delta_20():
    scene = Scene(preset="fast")
    assert scene.integrator == "verlet"
    assert scene.steps_per_collision == 20.0
    # Δt = τ_c/20: 2.5 times the default's.
    assert scene.time_step == pytest.approx(8.0e-4 / 20)
    assert scene.time_step == pytest.approx(2.5 * Scene().time_step)
    assert Scene.from_dict({"preset": "fast"}) == scene


def test_no_preset_leaves_the_numerics_to_their_keys():
    assert PRESETS["none"] == {}
    scene = Scene.from_dict({"integrator": "verlet", "steps_per_collision": 35.0})
    assert (scene.preset, scene.integrator, scene.steps_per_collision) == ("none", "verlet", 35.0)
    assert Scene().preset == "none" and Scene().integrator == "gear4"


def test_preset_scene_round_trips_through_its_dict():
    scene = Scene(preset="fast", n_grains=300, hopper_width=0.08, outlet_width=0.03)
    values = scene.to_dict()
    assert values["preset"] == "fast" and values["integrator"] == "verlet"
    assert Scene.from_dict(values) == scene


def test_preset_keys_given_with_the_presets_values_are_accepted():
    scene = Scene.from_dict({"preset": "fast", "integrator": "verlet",
                             "steps_per_collision": 20})
    assert scene == Scene(preset="fast")


@pytest.mark.parametrize("bad", ["Fast", "quick", ""])
def test_unknown_preset_is_refused_naming_the_key_and_the_choices(bad):
    with pytest.raises(SceneError) as info:
        Scene.from_dict({"preset": bad})
    assert info.value.key == "preset"
    message = str(info.value)
    assert "'none'" in message and "'fast'" in message and repr(bad) in message
    with pytest.raises(SceneError) as info:
        Scene(preset=bad)
    assert info.value.key == "preset"


def test_a_preset_that_is_not_a_string_is_refused():
    with pytest.raises(SceneError) as info:
        Scene.from_dict({"preset": 3})
    assert info.value.key == "preset" and "string" in str(info.value)
    with pytest.raises(SceneError) as info:
        Scene(preset=3)
    assert info.value.key == "preset" and "'fast'" in str(info.value)


@pytest.mark.parametrize("key, value", [("steps_per_collision", 30.0),
                                        ("integrator", "gear4"),
                                        ("steps_per_collision", 50.0)])
def test_a_preset_key_with_another_value_is_a_conflict(key, value):
    # From a mapping every given key is known, so even the default value (gear4, 50)
    # contradicts the preset.
    with pytest.raises(SceneError) as info:
        Scene.from_dict({"preset": "fast", key: value})
    assert info.value.key == key
    assert "preset = 'fast'" in str(info.value) and "none" in str(info.value)


def test_a_preset_key_off_its_default_conflicts_in_direct_construction_too():
    with pytest.raises(SceneError) as info:
        Scene(preset="fast", steps_per_collision=30.0)
    assert info.value.key == "steps_per_collision"
    with pytest.raises(SceneError):
        Scene(preset="fast").replace(steps_per_collision=40.0)


def test_grid_preset_in_scene_gives_every_point_the_fast_numerics():
    grid = parse_grid(grid_text(scene='preset = "fast"'), "g.toml")
    (point,) = grid.points
    assert point.scene_dict["integrator"] == "verlet"
    assert point.scene_dict["steps_per_collision"] == 20.0
    assert point.scene_dict["preset"] == "fast"


def test_grid_preset_as_an_axis_compares_it_with_the_default():
    grid = parse_grid(grid_text(axes='preset = ["none", "fast"]'), "g.toml")
    numerics = [(p.scene_dict["integrator"], p.scene_dict["steps_per_collision"])
                for p in grid.points]
    assert numerics == [("gear4", 50.0), ("verlet", 20.0)]


@pytest.mark.parametrize("scene, key", [('preset = "fats"', "preset"),
                                        ('preset = "fast"\nsteps_per_collision = 30.0',
                                         "steps_per_collision")])
def test_grid_with_a_bad_preset_names_the_key_and_its_line(scene, key):
    with pytest.raises(GridError) as info:
        parse_grid(grid_text(scene=scene), "g.toml")
    message = str(info.value)
    assert info.value.key == f"scene.{key}" and key in message, message
    assert info.value.line is not None, message


def test_campaign_exits_2_on_a_bad_preset_before_creating_anything(tmp_path, capsys):
    from campaign.cli import main

    path = tmp_path / "g.toml"
    path.write_text(grid_text(scene='preset = "fats"'))
    output = tmp_path / "out"
    assert main([str(path), "--output", str(output)]) == 2
    err = capsys.readouterr().err
    assert "preset" in err and "'fast'" in err, err
    assert not output.exists()
    assert main(["plan", str(path)]) == 2
    assert "preset" in capsys.readouterr().err


def test_task_identity_leaves_the_preset_out():
    # The preset is spelt out in integrator and steps_per_collision, which are in the identity;
    # leaving it out keeps the ids of tasks from campaigns begun before presets existed.
    import json

    from campaign.grid import identity_scene

    grid = parse_grid(grid_text(scene='preset = "fast"'), "g.toml")
    task = grid.tasks()[0]
    identity = json.loads(task.identity())
    assert "preset" not in identity["scene"]
    assert identity["scene"]["integrator"] == "verlet"
    assert identity["scene"]["steps_per_collision"] == 20.0
    plain = parse_grid(grid_text(), "g.toml").tasks()[0]
    # shake_stalls at False and jam_check_time at 0 are left out too (identity_scene: ids from
    # before the keys existed).
    before = {k: v for k, v in plain.scene_dict.items()
              if k not in ("preset", "shake_stalls", "jam_check_time")}
    assert json.loads(plain.identity())["scene"] == before == identity_scene(plain.scene_dict)


def test_replace_refuses_a_change_of_a_preset_key():
    fast = Scene(preset="fast")
    with pytest.raises(SceneError) as info:
        fast.replace(steps_per_collision=50.0)      # the default value, still a conflict
    assert info.value.key == "steps_per_collision" and "contradicts preset = 'fast'" in str(
        info.value)
    assert fast.replace(outlet_width=0.03).steps_per_collision == 20.0
    plain = fast.replace(preset="none", integrator="gear4", steps_per_collision=50.0)
    assert (plain.integrator, plain.steps_per_collision) == ("gear4", 50.0)
