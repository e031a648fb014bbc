"""The cell description: one YAML file that describes the cell for every node.

``load_cell_description(path)`` returns an immutable ``CellDescription`` or raises
``CellDescriptionError`` naming the file, the key, the value and what is allowed. The schema is
documented in docs/cell_description.md; config/cells/bin_transfer.yaml is the default cell.

Arms are a list and end effectors are a named mapping, so a later cell can have two arms and
other tools without changing this shape.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
import yaml

from cell_core.description_reader import MappingReader
from cell_core.end_effectors import EndEffectorDescription, parse_end_effector
from cell_core.errors import CellDescriptionError
from cell_core.poses import FixedTransform, yaw_matrix

SCHEMA_VERSION = 1
MAX_JOINT_SPEED_RAD_S = 10.0


@dataclass(frozen=True)
class ArmDescription:
    name: str
    urdf_path: str  # absolute
    base_link: str
    flange_link: str
    base_pose: FixedTransform  # T_world_base
    joint_names: tuple[str, ...]
    velocity_limits_rad_s: tuple[float, ...]
    acceleration_limits_rad_s2: tuple[float, ...]
    home_positions_rad: tuple[float, ...]
    end_effector: EndEffectorDescription
    tool_mount: FixedTransform  # T_flange_mount; the tool's extrusion starts here along +z

    @property
    def tool_frame(self) -> str:
        return f"{self.name}_tool"

    @property
    def dof(self) -> int:
        return len(self.joint_names)


@dataclass(frozen=True)
class TableDescription:
    size_m: tuple[float, float, float]
    center_xy_m: tuple[float, float]


@dataclass(frozen=True)
class BinPose:
    """A bin placed in the world: floor centre on the table, yaw of its length axis."""

    center_xy_m: tuple[float, float]
    yaw_rad: float
    inner_size_m: tuple[float, float, float]

    @property
    def matrix(self) -> np.ndarray:
        """T_world_bin: origin at the inner floor centre's projection on the table."""
        return yaw_matrix((*self.center_xy_m, 0.0), self.yaw_rad)

    def in_bin(self, point_world: np.ndarray) -> np.ndarray:
        """(3,): the world point in the bin's frame [m]."""
        matrix = self.matrix
        return matrix[:3, :3].T @ (np.asarray(point_world, dtype=float) - matrix[:3, 3])

    def wall_clearances_m(self, point_world: np.ndarray) -> np.ndarray:
        """(2,): how far the point lies inside the length and the width walls [m] (negative:
        beyond them)."""
        half = np.asarray(self.inner_size_m[:2], dtype=float) / 2
        return half - np.abs(self.in_bin(point_world)[:2])


def bin_box_shapes(bin_pose: BinPose, wall_thickness_m: float, floor_thickness_m: float):
    """Floor and four walls of a bin as (half_extents, centre_in_bin) pairs (bin frame)."""
    length, width, height = bin_pose.inner_size_m
    t, f = wall_thickness_m, floor_thickness_m
    return [
        ((length / 2 + t, width / 2 + t, f / 2), (0.0, 0.0, f / 2)),
        ((t / 2, width / 2 + t, height / 2), (length / 2 + t / 2, 0.0, f + height / 2)),
        ((t / 2, width / 2 + t, height / 2), (-length / 2 - t / 2, 0.0, f + height / 2)),
        ((length / 2, t / 2, height / 2), (0.0, width / 2 + t / 2, f + height / 2)),
        ((length / 2, t / 2, height / 2), (0.0, -width / 2 - t / 2, f + height / 2)),
    ]


@dataclass(frozen=True)
class BinDescription:
    name: str
    nominal: BinPose
    wall_thickness_m: float
    floor_thickness_m: float
    randomize_center_xy_m: tuple[float, float]
    randomize_yaw_rad: float
    randomize_inner_size_m: tuple[float, float, float]


@dataclass(frozen=True)
class ObjectModel:
    """A catalogued object. ``size_m`` is the full extent (x, y, z) in the object frame, whose
    origin is the centre of mass; a cylinder's axis is its z axis."""

    name: str
    shape: str  # "box" or "cylinder"
    size_m: tuple[float, float, float]
    mass_kg: float
    color_rgb: tuple[float, float, float]

    @property
    def radius_m(self) -> float:
        return self.size_m[0] / 2.0

    @property
    def max_extent_m(self) -> float:
        return float(max(self.size_m))


@dataclass(frozen=True)
class DepthNoise:
    enabled: bool
    subpixel_px: float
    stereo_focal_px: float
    baseline_m: float
    edge_dropout_probability: float
    edge_threshold_m: float
    random_dropout_probability: float


@dataclass(frozen=True)
class CameraDescription:
    name: str
    looks_at_bin: str
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    depth_min_m: float
    depth_max_m: float
    rate_hz: float
    extrinsics: FixedTransform  # T_world_optical
    depth_noise: DepthNoise

    @property
    def optical_frame(self) -> str:
        return self.extrinsics.child_frame

    @property
    def camera_matrix(self) -> np.ndarray:
        """(3, 3) intrinsic matrix K [px]."""
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )


@dataclass(frozen=True)
class CellDescription:
    file_path: str
    name: str
    world_frame: str
    arms: tuple[ArmDescription, ...]
    table: TableDescription
    reach_annulus_m: tuple[float, float]
    bins: dict  # name -> BinDescription (insertion ordered)
    objects: dict  # name -> ObjectModel
    default_mix: dict  # name -> count
    cameras: dict  # name -> CameraDescription

    @property
    def arm(self) -> ArmDescription:
        """The single arm of a one-arm cell."""
        if len(self.arms) != 1:
            raise CellDescriptionError(
                self.file_path, "arms", [a.name for a in self.arms], "exactly one arm here"
            )
        return self.arms[0]

    @property
    def largest_object(self) -> ObjectModel:
        return max(self.objects.values(), key=lambda o: o.max_extent_m)


def package_share_dir() -> str:
    """Root of installed data (config/, models/): the source tree or the colcon share dir."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if os.path.isdir(os.path.join(here, "config")):
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return get_package_share_directory("pick_place_cell")
    except (ImportError, LookupError):
        return here


def default_cell_description_path() -> str:
    return os.path.join(package_share_dir(), "config", "cells", "bin_transfer.yaml")


def load_cell_description(path: str | None = None) -> CellDescription:
    path = os.path.abspath(path or default_cell_description_path())
    if not os.path.isfile(path):
        raise CellDescriptionError(path, "<file>", "<missing>", "an existing YAML file")
    try:
        with open(path, encoding="utf-8") as stream:
            data = yaml.safe_load(stream)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "<unknown line>"
        raise CellDescriptionError(path, f"<yaml {where}>", str(error).splitlines()[0],
                                   "valid YAML") from error
    return parse_cell_description(path, data)


def _transform(reader: MappingReader, key: str, child_frame: str) -> FixedTransform:
    sub = reader.mapping(key)
    transform = FixedTransform(
        parent_frame=sub.string("parent_frame"),
        child_frame=child_frame,
        translation_m=sub.numbers("translation_m", 3, -100.0, 100.0),
        rotation_rpy_rad=sub.numbers("rotation_rpy_rad", 3, -2 * math.pi, 2 * math.pi),
    )
    sub.finish()
    return transform


def _arm(reader: MappingReader, end_effectors: dict, base_dir: str) -> ArmDescription:
    name = reader.string("name")
    urdf_rel = reader.string("urdf")
    urdf_path = urdf_rel if os.path.isabs(urdf_rel) else os.path.join(base_dir, urdf_rel)
    if not os.path.isfile(urdf_path):
        raise reader.error("urdf", urdf_rel, f"a URDF file (looked for {urdf_path})")
    joint_names = reader.strings("joint_names")
    dof = len(joint_names)
    velocity_deg_s = reader.numbers("velocity_limits_deg_s", dof, 1e-3,
                                    math.degrees(MAX_JOINT_SPEED_RAD_S))
    tool_name = reader.string("end_effector", choices=tuple(end_effectors))
    arm = ArmDescription(
        name=name,
        urdf_path=urdf_path,
        base_link=reader.string("base_link"),
        flange_link=reader.string("flange_link"),
        base_pose=_transform(reader, "base_pose", f"{name}_base"),
        joint_names=joint_names,
        velocity_limits_rad_s=tuple(math.radians(v) for v in velocity_deg_s),
        acceleration_limits_rad_s2=reader.numbers("acceleration_limits_rad_s2", dof, 1e-3, 100.0),
        home_positions_rad=reader.numbers("home_positions_rad", dof, -2 * math.pi, 2 * math.pi),
        end_effector=end_effectors[tool_name],
        tool_mount=_transform(reader, "tool_mount", f"{name}_tool_mount"),
    )
    reader.finish()
    return arm


def _bin(name: str, reader: MappingReader) -> BinDescription:
    randomize = reader.mapping("randomize")
    description = BinDescription(
        name=name,
        nominal=BinPose(
            center_xy_m=reader.numbers("center_xy_m", 2, -5.0, 5.0),
            yaw_rad=math.radians(reader.number("yaw_deg", -360.0, 360.0)),
            inner_size_m=reader.numbers("inner_size_m", 3, 0.05, 2.0),
        ),
        wall_thickness_m=reader.number("wall_thickness_m", 0.002, 0.1),
        floor_thickness_m=reader.number("floor_thickness_m", 0.002, 0.1),
        randomize_center_xy_m=randomize.numbers("center_xy_m", 2, 0.0, 0.5),
        randomize_yaw_rad=math.radians(randomize.number("yaw_deg", 0.0, 180.0)),
        randomize_inner_size_m=randomize.numbers("inner_size_m", 3, 0.0, 0.5),
    )
    randomize.finish()
    reader.finish()
    for axis in range(3):
        nominal, spread = description.nominal.inner_size_m, description.randomize_inner_size_m
        smallest = nominal[axis] - spread[axis]
        if smallest < 0.05:
            raise reader.error(f"randomize.inner_size_m[{axis}]",
                               description.randomize_inner_size_m[axis],
                               "a range that keeps the inner size at least 0.05 m")
    return description


def _object(name: str, reader: MappingReader) -> ObjectModel:
    shape = reader.string("shape", choices=("box", "cylinder"))
    if shape == "box":
        size = reader.numbers("size_m", 3, 0.01, 1.0)
    else:
        radius = reader.number("radius_m", 0.005, 0.5)
        size = (2 * radius, 2 * radius, reader.number("height_m", 0.01, 1.0))
    model = ObjectModel(
        name=name,
        shape=shape,
        size_m=size,
        mass_kg=reader.number("mass_kg", 0.001, 50.0),
        color_rgb=reader.numbers("color_rgb", 3, 0.0, 1.0),
    )
    reader.finish()
    return model


def _camera(name: str, reader: MappingReader, bins: dict) -> CameraDescription:
    width, height = (int(v) for v in reader.numbers("resolution_px", 2, 16, 4096))
    intrinsics = reader.mapping("intrinsics")
    depth_min, depth_max = reader.numbers("depth_range_m", 2, 0.01, 20.0)
    if depth_min >= depth_max:
        raise reader.error("depth_range_m", [depth_min, depth_max], "[min, max] with min < max")
    noise = reader.mapping("depth_noise")
    camera = CameraDescription(
        name=name,
        looks_at_bin=reader.string("looks_at_bin", choices=tuple(bins)),
        width_px=width,
        height_px=height,
        fx_px=intrinsics.number("fx_px", 1.0, 20000.0),
        fy_px=intrinsics.number("fy_px", 1.0, 20000.0),
        cx_px=intrinsics.number("cx_px", 0.0, float(width)),
        cy_px=intrinsics.number("cy_px", 0.0, float(height)),
        depth_min_m=depth_min,
        depth_max_m=depth_max,
        rate_hz=reader.number("rate_hz", 0.1, 90.0),
        extrinsics=_transform(reader, "extrinsics", f"{name}_color_optical_frame"),
        depth_noise=DepthNoise(
            enabled=noise.boolean("enabled"),
            subpixel_px=noise.number("subpixel_px", 0.0, 1.0),
            stereo_focal_px=noise.number("stereo_focal_px", 1.0, 20000.0),
            baseline_m=noise.number("baseline_m", 0.001, 1.0),
            edge_dropout_probability=noise.number("edge_dropout_probability", 0.0, 1.0),
            edge_threshold_m=noise.number("edge_threshold_m", 0.0, 1.0),
            random_dropout_probability=noise.number("random_dropout_probability", 0.0, 1.0),
        ),
    )
    intrinsics.finish()
    noise.finish()
    reader.finish()
    return camera


def parse_cell_description(path: str, data: object) -> CellDescription:
    root = MappingReader(path, "", data)
    root.integer("schema_version", SCHEMA_VERSION, SCHEMA_VERSION)
    base_dir = package_share_dir()

    effectors_reader = root.mapping("end_effectors")
    end_effectors = {
        key: parse_end_effector(key, effectors_reader.mapping(key))
        for key in effectors_reader.keys()
    }
    effectors_reader.finish()

    arms_raw = root.raw("arms")
    if not isinstance(arms_raw, list) or not arms_raw:
        raise root.error("arms", arms_raw, "a non-empty list of arm mappings")
    arms = tuple(
        _arm(MappingReader(path, f"arms[{i}]", item), end_effectors, base_dir)
        for i, item in enumerate(arms_raw)
    )
    if len({a.name for a in arms}) != len(arms):
        raise root.error("arms", [a.name for a in arms], "arms with unique names")

    table_reader = root.mapping("table")
    table = TableDescription(
        size_m=table_reader.numbers("size_m", 3, 0.01, 20.0),
        center_xy_m=table_reader.numbers("center_xy_m", 2, -10.0, 10.0),
    )
    table_reader.finish()

    annulus = root.numbers("reach_annulus_m", 2, 0.0, 5.0)
    if annulus[0] >= annulus[1]:
        raise root.error("reach_annulus_m", list(annulus), "[inner, outer] with inner < outer")

    bins_reader = root.mapping("bins")
    bins = {key: _bin(key, bins_reader.mapping(key)) for key in bins_reader.keys()}
    bins_reader.finish()
    for role in ("source", "target"):
        if role not in bins:
            raise root.error(f"bins.{role}", "<missing>", "a 'source' and a 'target' bin")
    base_xy = np.array(arms[0].base_pose.translation_m[:2])
    for key, description in bins.items():
        for corner in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
            xy = np.array(description.nominal.center_xy_m) + np.multiply(
                corner, description.randomize_center_xy_m)
            radius = float(np.linalg.norm(xy - base_xy))
            if not annulus[0] <= radius <= annulus[1]:
                raise bins_reader.error(
                    f"{key}.center_xy_m", list(description.nominal.center_xy_m),
                    f"a centre whose randomized range stays {annulus[0]}..{annulus[1]} m from "
                    f"the arm base (reach_annulus_m); one extreme is {radius:.3f} m away")

    objects_reader = root.mapping("objects")
    catalogue_reader = objects_reader.mapping("catalogue")
    objects = {key: _object(key, catalogue_reader.mapping(key)) for key in catalogue_reader.keys()}
    catalogue_reader.finish()
    if not objects:
        raise objects_reader.error("catalogue", {}, "at least one object model")
    mix_reader = objects_reader.mapping("default_mix")
    default_mix = {}
    for key in mix_reader.keys():
        if key not in objects:
            raise mix_reader.error(key, mix_reader.raw(key), "names from objects.catalogue: "
                                   + ", ".join(objects))
        default_mix[key] = mix_reader.integer(key, 0, 200)
    mix_reader.finish()
    if sum(default_mix.values()) == 0:
        raise objects_reader.error("default_mix", default_mix, "at least one object")
    objects_reader.finish()

    cameras_reader = root.mapping("cameras")
    cameras = {key: _camera(key, cameras_reader.mapping(key), bins)
               for key in cameras_reader.keys()}
    cameras_reader.finish()

    description = CellDescription(
        file_path=path,
        name=root.string("name"),
        world_frame=root.string("world_frame"),
        arms=arms,
        table=table,
        reach_annulus_m=annulus,
        bins=bins,
        objects=objects,
        default_mix=default_mix,
        cameras=cameras,
    )
    root.finish()
    frames = {description.world_frame}
    for arm in arms:
        if arm.base_pose.parent_frame not in frames:
            raise CellDescriptionError(path, f"arms.{arm.name}.base_pose.parent_frame",
                                       arm.base_pose.parent_frame, f"one of {sorted(frames)}")
    for camera in cameras.values():
        if camera.extrinsics.parent_frame not in frames:
            raise CellDescriptionError(path, f"cameras.{camera.name}.extrinsics.parent_frame",
                                       camera.extrinsics.parent_frame, f"one of {sorted(frames)}")
    return description
