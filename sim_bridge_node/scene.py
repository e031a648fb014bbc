"""Scene sampling: from a seed, the bin poses and the objects to drop. Pure numpy, no simulator.

The same (description, seed, object_count) always gives the same ``SceneSpec``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cell_core.description import BinPose, CellDescription


@dataclass(frozen=True)
class ObjectDrop:
    """One object to drop: catalogue model and its initial pose in the world."""

    object_id: int  # index in /sim/objects and in ground-truth masks (mask value object_id + 1)
    model_name: str
    position_world_m: tuple[float, float, float]
    orientation_world_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True)
class SceneSpec:
    seed: int
    bins: dict  # name -> BinPose
    drops: tuple[ObjectDrop, ...]


def object_counts(mix: dict, total: int) -> dict:
    """Scale the default mix to ``total`` objects (largest remainder), keeping proportions."""
    mix_total = sum(mix.values())
    if total == mix_total:
        return dict(mix)
    exact = {name: count * total / mix_total for name, count in mix.items()}
    counts = {name: int(np.floor(value)) for name, value in exact.items()}
    by_remainder = sorted(mix, key=lambda n: (-(exact[n] - counts[n]), n))
    for name in by_remainder[: total - sum(counts.values())]:
        counts[name] += 1
    return counts


def sample_bin_pose(rng: np.random.Generator, description, randomize: bool) -> BinPose:
    nominal = description.nominal
    if not randomize:
        return nominal
    d = description
    center = np.array(nominal.center_xy_m) + rng.uniform(-1, 1, 2) * d.randomize_center_xy_m
    yaw = nominal.yaw_rad + rng.uniform(-1, 1) * d.randomize_yaw_rad
    size = np.array(nominal.inner_size_m) + rng.uniform(-1, 1, 3) * d.randomize_inner_size_m
    return BinPose(center_xy_m=tuple(center), yaw_rad=float(yaw), inner_size_m=tuple(size))


def sample_scene(cell: CellDescription, seed: int, object_count: int,
                 randomize_bins: bool = True) -> SceneSpec:
    """Bin poses within their ranges and ``object_count`` objects to drop into the source bin."""
    rng = np.random.default_rng(seed)
    bins = {name: sample_bin_pose(rng, description, randomize_bins)
            for name, description in cell.bins.items()}
    counts = object_counts(cell.default_mix, object_count)
    names = [name for name, count in counts.items() for _ in range(count)]
    rng.shuffle(names)

    source = bins["source"]
    world_from_bin = source.matrix
    half_inner = np.array(source.inner_size_m[:2]) / 2.0
    drops = []
    for object_id, name in enumerate(names):
        model = cell.objects[name]
        # Mostly on the largest face (catalogue z is the smallest extent), sometimes on another,
        # a small tilt and a random yaw: products poured into a tote settle into clutter.
        face = Rotation.identity()
        if rng.random() < 0.25:
            face = Rotation.from_euler("xy", rng.choice([np.pi / 2, -np.pi / 2], 2).tolist())
        face = Rotation.from_euler("xy", rng.normal(0.0, 0.08, 2)) * face
        orientation = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)) * face
        extent = np.abs(orientation.as_matrix()) @ np.array(model.size_m)
        margin = np.minimum(extent[:2] / 2.0 + 0.005, half_inner)
        # Centre the object within the inner area (in bin axes, conservatively for yaw).
        xy_bin = rng.uniform(-1, 1, 2) * np.maximum(half_inner - margin, 0.0)
        position = world_from_bin[:3, :3] @ np.array([*xy_bin, 0.0]) + world_from_bin[:3, 3]
        # Spawned just above the rim; the world drops them one at a time so they settle.
        position[2] = source.inner_size_m[2] + extent[2] / 2.0 + 0.03
        drops.append(ObjectDrop(
            object_id=object_id,
            model_name=name,
            position_world_m=tuple(float(v) for v in position),
            orientation_world_xyzw=tuple(float(v) for v in orientation.as_quat()),
        ))
    return SceneSpec(seed=seed, bins=bins, drops=tuple(drops))
