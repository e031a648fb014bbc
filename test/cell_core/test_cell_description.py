"""The cell description loader: the default file is valid, and bad files are refused with one
message naming the file, the key, the value and what is allowed."""

from __future__ import annotations

import copy

import pytest
import yaml

from cell_core.description import default_cell_description_path, load_cell_description
from cell_core.errors import CellDescriptionError


@pytest.fixture(scope="module")
def raw():
    with open(default_cell_description_path(), encoding="utf-8") as stream:
        return yaml.safe_load(stream)


def test_default_description_loads(cell):
    assert set(cell.bins) == {"source", "target"}
    assert set(cell.cameras) == {"source_camera", "target_camera"}
    assert cell.arm.end_effector.kind == "suction"
    assert 0.03 <= min(min(o.size_m) for o in cell.objects.values())  # "about 4 cm"
    assert max(o.max_extent_m for o in cell.objects.values()) <= 0.25
    assert {o.shape for o in cell.objects.values()} == {"box", "cylinder"}


def _set(data, path, value):
    node = data
    keys = path.split(".")
    for key in keys[:-1]:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value


BAD = [
    ("arms.0.velocity_limits_deg_s", [85, 85, 100, 75, 130, 135], "velocity_limits_deg_s"),
    ("arms.0.velocity_limits_deg_s", [85, 85, 100, 75, 130, 135, -1], "velocity_limits_deg_s"),
    ("arms.0.acceleration_limits_rad_s2", "fast", "acceleration_limits_rad_s2"),
    ("arms.0.urdf", "models/none.urdf", "urdf"),
    ("arms.0.end_effector", "gripper", "end_effector"),
    ("end_effectors.suction_cup.type", "spade", "type"),
    ("end_effectors.suction_cup.cup_diameter_m", 0.0, "cup_diameter_m"),
    ("end_effectors.suction_cup.cup_diamter_m", 0.03, "cup_diamter_m"),
    ("bins.source.center_xy_m", [1.5, 0.0], "center_xy_m"),
    ("bins.source.inner_size_m", [0.4, 0.3], "inner_size_m"),
    ("bins.target", KeyError, "bins.target"),
    ("objects.catalogue.can.shape", "sphere", "shape"),
    ("objects.default_mix.teapot", 2, "teapot"),
    ("cameras.source_camera.looks_at_bin", "middle", "looks_at_bin"),
    ("cameras.source_camera.depth_range_m", [2.0, 1.0], "depth_range_m"),
    ("cameras.source_camera.depth_noise.enabled", "yes", "enabled"),
    ("schema_version", 2, "schema_version"),
    ("table.size_m", [1.0, 1.0, float("nan")], "size_m"),
]


@pytest.mark.parametrize("path, value, key", BAD, ids=[f"{b[0]}={b[1]!r}" for b in BAD])
def test_bad_value_is_refused_naming_file_key_value(tmp_path, raw, path, value, key):
    data = copy.deepcopy(raw)
    _set(data, path, value)
    bad = tmp_path / "bad_cell.yaml"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(CellDescriptionError) as caught:
        load_cell_description(str(bad))
    message = str(caught.value)
    assert str(bad) in message and key in message and "allowed" in message


def test_missing_file_and_broken_yaml_are_refused(tmp_path):
    with pytest.raises(CellDescriptionError, match="missing"):
        load_cell_description(str(tmp_path / "absent.yaml"))
    broken = tmp_path / "broken.yaml"
    broken.write_text("arms: [\n")
    with pytest.raises(CellDescriptionError, match="valid YAML"):
        load_cell_description(str(broken))
