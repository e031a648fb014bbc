"""6D pose from a flat face and the catalogue: which object, where, how turned.

The face's points are expressed in its plane and OpenCV's ``minAreaRect`` gives the face
rectangle (the puzzle system's face-centre algorithm). The rectangle's sides and the face color
are matched against every face of every catalogued model (a box has three face sizes, a
cylinder's flat faces are its two discs); the match fixes which object axis is the face normal
and which is the long side, and the object centre lies half the remaining extent behind the face.
Open3d point-to-plane ICP then refines the pose against the model's surface, and the fit's
fitness and inlier RMSE are reported; poor fits are rejected.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import cv2
import numpy as np
import open3d

from cell_core.description import ObjectModel
from perception_node.segmentation import Face, plane_basis


@dataclass(frozen=True)
class FitSettings:
    size_tolerance_m: float = 0.012  # face sides within this of the model's
    chroma_tolerance: float = 0.07  # distance of normalized rgb from the catalogue color
    icp_max_distance_m: float = 0.006
    min_fitness: float = 0.6
    max_icp_rmse_m: float = 0.004
    min_visible_area: float = 0.3  # of the model face, when a side is hidden
    max_candidates: int = 4
    min_support: float = 0.4
    max_violation: float = 0.1
    max_disc_fill: float = 0.9
    min_box_fill: float = 0.88
    boundary_px: float = 1.0  # face pixels lost at each side to edges and filtering
    floor_z_m: float = 0.01  # nothing rests below the bin floor's top
    floor_tolerance_m: float = 0.006


DEFAULT_SETTINGS = FitSettings()
ICP_BOX_MARGIN_M = 0.005  # scene points this far outside the posed box still take part
ICP_MODEL_SPACING_M = 0.006  # the model surface ICP registers to (a KD-tree per call)
GOOD_ENOUGH = (0.85, 0.02)  # support, violation: stop trying further candidates
MIN_VIEW_COSINE = 0.3  # surface seen at more than ~73 deg from its normal is not judged
PIN_SLACK_M = 0.002  # ICP may move a measured face centre this far, no farther
# Of a side with a hidden end, at least this much must be seen: a box's side; a disc's (a
# strip of a lying can's side passes for a disc 40 % seen; cut discs have disc_centre).
MIN_SEEN_SHARE = {"box": 0.4, "cylinder": 0.5}
DISC_TOLERANCE_M = 0.003  # hull points this close to a disc's rim lie on it
DISC_MIN_ARC_DEG = 150.0  # of the rim the outline must follow to place a cut disc
DISC_MAX_TILT_DEG = 60.0  # cut discs are placed on faces turned up at least this much
AMBIGUITY_MARGIN = 0.1  # a runner-up this close in score, placed elsewhere: ambiguous
SLIDE_MIN_GAIN = 0.03  # support - 3 violation a slide must gain to move the pose


@dataclass(frozen=True, eq=False)
class CameraView:
    """What the camera saw, for checking a pose against it."""

    camera_matrix: np.ndarray  # (3, 3)
    pose_world: np.ndarray  # (4, 4) T_world_optical
    depth_m: np.ndarray  # (H, W) median filtered, 0 = invalid
    raw_depth_m: np.ndarray | None = None  # (H, W) as measured (thin parts the filter erased)

    def _layers(self):
        layers = [self.depth_m]
        if self.raw_depth_m is not None:
            layers.append(np.where(np.isfinite(self.raw_depth_m), self.raw_depth_m, 0.0))
        return layers

    @functools.cached_property
    def depth_near_m(self) -> np.ndarray:
        """Closest valid depth within 2 px, filtered or raw (0: none valid): a sample is seen
        through only if even its neighbourhood is behind it, so a few mm of pose error at a
        silhouette is not a violation."""
        near = np.full(self.depth_m.shape, np.inf, dtype=np.float32)
        for layer in self._layers():
            masked = np.where(layer > 0, layer, np.inf).astype(np.float32)
            near = np.minimum(near, cv2.erode(masked, np.ones((5, 5), np.uint8)))
        return np.where(np.isfinite(near), near, 0.0)

    @functools.cached_property
    def depth_far_m(self) -> np.ndarray:
        """Farthest depth in each 3x3 neighbourhood, filtered or raw (0: none valid)."""
        far = np.zeros(self.depth_m.shape, dtype=np.float32)
        for layer in self._layers():
            far = np.maximum(far, cv2.dilate(layer.astype(np.float32), np.ones((3, 3), np.uint8)))
        return far


@dataclass(frozen=True)
class FaceRectangle:
    centre_world: np.ndarray  # (3,)
    long_axis_world: np.ndarray  # (3,) unit, in the face plane
    short_axis_world: np.ndarray
    normal_world: np.ndarray
    long_m: float
    short_m: float
    fill: float = 1.0  # convex hull area / rectangle area: ~0.785 for a disc, ~1 for a box face


@dataclass(frozen=True)
class ObjectFit:
    model: ObjectModel
    pose_world: np.ndarray  # (4, 4) T_world_object (object frame: centre of mass, size axes)
    face: Face
    rectangle: FaceRectangle
    face_axis: int  # object axis along the face normal
    fitness: float
    rmse_m: float
    size_error_m: float
    support: float = 1.0  # share of the visible model surface the depth image confirms
    violation: float = 0.0  # share the camera sees through
    ambiguous: bool = False  # another way round fits about as well, somewhere else
    lying_cylinder: bool = False  # fitted to a cylinder's side, not to a flat face

    @property
    def confident(self) -> bool:
        """Good enough to pick: well confirmed, nothing seen through it, not ambiguous."""
        return self.support >= 0.7 and self.violation <= 0.05 and not self.ambiguous


def face_rectangle(face: Face) -> FaceRectangle:
    n = face.normal_world
    e1, e2 = plane_basis(n)
    relative = face.points_world - face.centroid_world
    flat = np.stack([relative @ e1, relative @ e2], axis=1).astype(np.float32)
    (cx, cy), (w, h), angle_deg = cv2.minAreaRect(flat)
    angle = np.radians(angle_deg)
    u2 = np.array([np.cos(angle), np.sin(angle)])
    if w < h:
        w, h = h, w
        u2 = np.array([-u2[1], u2[0]])
    long_axis = u2[0] * e1 + u2[1] * e2
    centre = face.centroid_world + cx * e1 + cy * e2
    hull_area = cv2.contourArea(cv2.convexHull(flat))
    fill = float(hull_area / max(w * h, 1e-12))
    return FaceRectangle(centre, long_axis, np.cross(n, long_axis), n, float(w), float(h), fill)


def chroma(rgb) -> np.ndarray:
    rgb = np.asarray(rgb, dtype=float)
    return rgb / max(float(rgb.sum()), 1e-9)


def _candidate_faces(model: ObjectModel):
    """(long side, short side, face axis, long axis, short axis) of each flat face."""
    sx, sy, sz = model.size_m
    if model.shape == "cylinder":
        return [(sx, sx, 2, 0, 1)]
    faces = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        if model.size_m[i] < model.size_m[j]:
            i, j = j, i
        faces.append((model.size_m[i], model.size_m[j], k, i, j))
    return faces


@functools.lru_cache(maxsize=64)
def surface_samples(model: ObjectModel, spacing_m: float = 0.004):
    """(points, outward normals) on the model's surface in its own frame."""
    half = np.array(model.size_m) / 2
    points, normals = [], []
    if model.shape == "box":
        for k in range(3):
            i, j = [a for a in range(3) if a != k]
            a = np.arange(-half[i], half[i] + 1e-9, spacing_m)
            b = np.arange(-half[j], half[j] + 1e-9, spacing_m)
            ga, gb = np.meshgrid(a, b)
            for sign in (-1, 1):
                p = np.zeros((ga.size, 3))
                p[:, i], p[:, j], p[:, k] = ga.ravel(), gb.ravel(), sign * half[k]
                n = np.zeros_like(p)
                n[:, k] = sign
                points.append(p)
                normals.append(n)
    else:
        r = model.radius_m
        for sign in (-1, 1):
            rr, tt = np.meshgrid(np.arange(0, r + 1e-9, spacing_m),
                                 np.linspace(0, 2 * np.pi, 64, endpoint=False))
            p = np.stack([rr.ravel() * np.cos(tt.ravel()), rr.ravel() * np.sin(tt.ravel()),
                          np.full(rr.size, sign * half[2])], axis=1)
            n = np.zeros_like(p)
            n[:, 2] = sign
            points.append(p)
            normals.append(n)
        zz, tt = np.meshgrid(np.arange(-half[2], half[2] + 1e-9, spacing_m),
                             np.linspace(0, 2 * np.pi, int(2 * np.pi * r / spacing_m)))
        radial = np.stack([np.cos(tt.ravel()), np.sin(tt.ravel()), np.zeros(tt.size)], axis=1)
        p = radial * r
        p[:, 2] = zz.ravel()
        points.append(p)
        normals.append(radial)
    return np.concatenate(points), np.concatenate(normals)


def occluded_sides(rect: FaceRectangle, view: CameraView, beyond_m: float = 0.006,
                   in_front_m: float = 0.008, share: float = 0.3) -> dict[str, bool]:
    """Which sides of the visible rectangle may hide more of the face: just beyond that side,
    in the face's plane, the camera sees something in front of where the plane would be (an
    object lying on it, a taller neighbour or a bin wall between it and the camera). Where it
    sees the plane drop away or another surface at the same depth, the face really ends."""
    k = view.camera_matrix
    camera = view.pose_world
    height, width = view.depth_m.shape
    result = {}
    for name, axis, other, half, other_half in (
            ("+u", rect.long_axis_world, rect.short_axis_world, rect.long_m / 2,
             rect.short_m / 2),
            ("-u", -rect.long_axis_world, rect.short_axis_world, rect.long_m / 2,
             rect.short_m / 2),
            ("+v", rect.short_axis_world, rect.long_axis_world, rect.short_m / 2,
             rect.long_m / 2),
            ("-v", -rect.short_axis_world, rect.long_axis_world, rect.short_m / 2,
             rect.long_m / 2)):
        along = np.linspace(-0.8 * other_half, 0.8 * other_half, 9)
        samples = (rect.centre_world + axis * (half + beyond_m))[None] + np.outer(along, other)
        optical = (samples - camera[:3, 3]) @ camera[:3, :3]
        u = np.round(k[0, 0] * optical[:, 0] / optical[:, 2] + k[0, 2]).astype(int)
        v = np.round(k[1, 1] * optical[:, 1] / optical[:, 2] + k[1, 2]).astype(int)
        inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        seen = np.zeros(len(u))
        seen[inside] = view.depth_m[v[inside], u[inside]]
        judged = seen > 0
        in_front = judged & (seen < optical[:, 2] - in_front_m)
        result[name] = bool(judged.sum() >= 3 and in_front.sum() >= share * judged.sum())
    return result


def _axis_match(observed_m: float, model_m: float, plus: bool, minus: bool, tolerance_m: float,
                min_seen_share: float = MIN_SEEN_SHARE["box"]):
    """(error, centre shift along the axis, pinned) when the model side fits what is seen,
    else None. An occluded side may hide part of the face, so the face may be longer there.
    ``pinned``: the whole side is seen, so the centre of what is seen is the face's centre
    along this axis (a measurement, which ICP must not move)."""
    error = abs(observed_m - model_m)
    if not plus and not minus or error <= tolerance_m / 2:
        return (error, 0.0, True) if error <= tolerance_m else None
    if observed_m > model_m + tolerance_m or observed_m < min_seen_share * model_m:
        return None
    # A hidden part: plausible, but the less has to be hidden, the better.
    hidden_error = max(observed_m - model_m, 0.0) + 0.25 * max(model_m - observed_m, 0.0)
    if plus and minus:
        return hidden_error, 0.0, False  # both ends hidden: centred on what is seen
    shift = (model_m - observed_m) / 2
    return hidden_error, (shift if plus else -shift), False


def match_face(rect: FaceRectangle, occluded: dict[str, bool], model: ObjectModel,
               settings: FitSettings) -> list[tuple]:
    """Every (error, face axis, axis along u, axis along v, shift_u, shift_v, pinned_u,
    pinned_v) of the model's faces that fits what is seen (``_axis_match``)."""
    matches = []
    whole = not any(occluded.values())
    if whole and model.shape == "cylinder" and rect.fill > settings.max_disc_fill:
        return matches  # a whole disc's hull fills pi/4 of its square
    if whole and model.shape == "box" and rect.fill < settings.min_box_fill:
        return matches
    for long_m, short_m, k, i, j in _candidate_faces(model):
        for (along_u, size_u), (along_v, size_v) in (((i, long_m), (j, short_m)),
                                                     ((j, short_m), (i, long_m))):
            share = MIN_SEEN_SHARE[model.shape]
            mu = _axis_match(rect.long_m, size_u, occluded["+u"], occluded["-u"],
                             settings.size_tolerance_m, share)
            mv = _axis_match(rect.short_m, size_v, occluded["+v"], occluded["-v"],
                             settings.size_tolerance_m, share)
            if mu is None or mv is None:
                continue
            if rect.long_m * rect.short_m < settings.min_visible_area * size_u * size_v:
                continue
            matches.append((mu[0] + mv[0], k, along_u, along_v, mu[1], mv[1], mu[2], mv[2]))
    return matches


def disc_centre(face: Face, radius_m: float, tolerance_m: float = DISC_TOLERANCE_M,
                min_arc_deg: float = DISC_MIN_ARC_DEG) -> tuple[np.ndarray, float] | None:
    """(world centre, mean residual [m]) of a cylinder's end disc of known radius of which the
    face shows only a part: where a tilted can's top meets its side without a color edge, the
    rim strip goes to neither, so a chord of the disc is cut off and the face rectangle is too
    short for the disc. The outline (the face's convex hull in its plane) still runs along the
    rest of the rim: every pair of hull points gives the two circles of that radius through
    them, and the circle most hull points lie on, that holds every face point and whose points
    on it span at least ``min_arc_deg`` of the rim (a chord cut 2/3 of the way across leaves
    about 150 deg), is the disc. None when no circle does."""
    e1, e2 = plane_basis(face.normal_world)
    relative = face.points_world - face.centroid_world
    flat = np.stack([relative @ e1, relative @ e2], axis=1)
    hull = cv2.convexHull(flat.astype(np.float32)).reshape(-1, 2).astype(float)
    # What is left of a disc covers at least half of it (checked first: it is cheap).
    if len(hull) < 6 or cv2.contourArea(hull.astype(np.float32)) < 0.5 * np.pi * radius_m**2:
        return None
    i, j = np.triu_indices(len(hull), k=1)
    chord = hull[j] - hull[i]
    length = np.linalg.norm(chord, axis=1)
    usable = (length > 0.5 * radius_m) & (length < 2 * radius_m)
    if not usable.any():
        return None
    middle = 0.5 * (hull[i] + hull[j])[usable]
    chord, length = chord[usable], length[usable]
    across = np.stack([-chord[:, 1], chord[:, 0]], axis=1) / length[:, None]
    offset = np.sqrt(np.maximum(radius_m**2 - (length / 2) ** 2, 0.0))[:, None]
    centres = np.concatenate([middle + offset * across, middle - offset * across])
    residual = np.abs(np.linalg.norm(hull[None] - centres[:, None], axis=2) - radius_m)
    on_rim = residual < tolerance_m
    holds = np.max(np.linalg.norm(flat[None, ::7] - centres[:, None], axis=2), axis=1) \
        < radius_m + tolerance_m
    votes = np.where(holds, on_rim.sum(axis=1), 0)
    best = int(np.argmax(votes))
    if votes[best] < 5:
        return None
    centre, rim, cut = centres[best], hull[on_rim[best]], hull[~on_rim[best]]
    # Bounded off the rim by one straight cut (a side strip of a lying cylinder, whose
    # corners can lie on such a circle, is not).
    if len(cut) >= 3:
        spread = cut - cut.mean(axis=0)
        if np.linalg.svd(spread, compute_uv=False)[-1] / np.sqrt(len(cut)) > tolerance_m:
            return None
    angles = np.sort(np.arctan2(rim[:, 1] - centre[1], rim[:, 0] - centre[0]))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
    if 360.0 - np.degrees(gaps.max()) < min_arc_deg:
        return None
    world = face.centroid_world + centre[0] * e1 + centre[1] * e2
    return world, float(residual[best, on_rim[best]].mean())


def _initial_pose(rect: FaceRectangle, model: ObjectModel, face_axis, axis_u, axis_v,
                  shift_u, shift_v):
    rotation = np.zeros((3, 3))
    rotation[:, face_axis] = rect.normal_world
    rotation[:, axis_u] = rect.long_axis_world
    rotation[:, axis_v] = rect.short_axis_world
    if np.linalg.det(rotation) < 0:
        rotation[:, axis_v] *= -1
    centre = rect.centre_world + shift_u * rect.long_axis_world + shift_v * rect.short_axis_world
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = centre - rect.normal_world * model.size_m[face_axis] / 2
    return pose, centre


def fit_face(face: Face, models, scene_points_world: np.ndarray, view: CameraView,
             settings: FitSettings = DEFAULT_SETTINGS) -> ObjectFit | None:
    """The catalogue object this face most plausibly belongs to, posed and refined; None when
    no model fits. Candidates (model, which face, which way round, where a hidden side may
    extend) are tried best size match first; each is refined by ICP and then verified against
    the depth image: the model's camera-facing surface must be seen where it would be
    (support), and the camera must not see through it (violation)."""
    seen = face_rectangle(face)
    occluded = occluded_sides(seen, view)
    # Edges and the depth filter take about a pixel off every side of a face.
    distance_m = float(np.linalg.norm(seen.centre_world - view.pose_world[:3, 3]))
    grow = 2.0 * settings.boundary_px * distance_m / view.camera_matrix[0, 0]
    rect = dataclasses.replace(seen, long_m=seen.long_m + grow, short_m=seen.short_m + grow)
    observed = chroma(face.mean_rgb)
    candidates = []
    for model in models:
        if np.linalg.norm(observed - chroma(model.color_rgb)) > settings.chroma_tolerance:
            continue
        matches = match_face(rect, occluded, model, settings)
        if not matches and model.shape == "cylinder":
            matches = _cut_disc_match(face, rect, model, grow, settings)
        candidates += [(match, model) for match in matches]
    candidates.sort(key=lambda c: c[0][0])
    scored = []
    for (error, k, axis_u, axis_v, shift_u, shift_v, pinned_u, pinned_v), model in \
            candidates[:settings.max_candidates]:
        pose, measured_centre = _initial_pose(rect, model, k, axis_u, axis_v, shift_u, shift_v)
        pose = _slide_to_fit(pose, rect, model, axis_u, axis_v, view)
        pose, fitness, rmse = _refine(pose, model, scene_points_world, view.pose_world[:3, 3],
                                      settings)
        # Along a side seen whole, the face's centre is measured: ICP, pulled by neighbours'
        # points near the object, does not move it there.
        pinned_axes = [axis for axis, pinned in ((rect.long_axis_world, pinned_u),
                                                 (rect.short_axis_world, pinned_v)) if pinned]
        pose = pin_to_measured(pose, model, k, rect, measured_centre, pinned_axes)
        if fitness < settings.min_fitness or rmse > settings.max_icp_rmse_m:
            continue
        if lowest_z_m(model, pose) < settings.floor_z_m - settings.floor_tolerance_m:
            continue  # it would be in the floor: not this object, or not this way round
        support, violation = depth_consistency(model, pose, view)
        if support < settings.min_support or violation > settings.max_violation:
            continue
        score = support - 3.0 * violation - error / settings.size_tolerance_m * 0.1
        scored.append((score, model, pose, k, axis_u, axis_v, fitness, rmse, error, support,
                       violation))
        if support >= GOOD_ENOUGH[0] and violation <= GOOD_ENOUGH[1]:
            break
    if not scored:
        return None
    scored.sort(key=lambda c: -c[0])
    best = scored[0]
    _, model, pose, k, axis_u, axis_v, fitness, rmse, error, support, violation = best
    ambiguous = any(other[0] > best[0] - AMBIGUITY_MARGIN
                    and np.linalg.norm(other[2][:3, 3] - pose[:3, 3]) > 0.01
                    for other in scored[1:])
    # The face as the model has it, where the refined pose puts it.
    normal = pose[:3, k] * np.sign(pose[:3, k] @ rect.normal_world)
    face_centre = pose[:3, 3] + normal * model.size_m[k] / 2
    refined_rect = FaceRectangle(face_centre, pose[:3, axis_u], np.cross(normal, pose[:3, axis_u]),
                                 normal, model.size_m[axis_u], model.size_m[axis_v])
    return ObjectFit(model, pose, face, refined_rect, k, fitness, rmse, error, support,
                     violation, ambiguous)


def _cut_disc_match(face: Face, rect: FaceRectangle, model: ObjectModel, grow_m: float,
                    settings: FitSettings) -> list[tuple]:
    """match_face's tuple for a cylinder's end disc the face shows only part of (disc_centre),
    ranked after every whole match; [] when the outline is not such a disc."""
    if rect.long_m > 2 * model.radius_m + settings.size_tolerance_m:
        return []
    if rect.normal_world[2] < np.cos(np.radians(DISC_MAX_TILT_DEG)):
        return []  # seen this steeply, a few pixels across: the circle is not determined
    # The outline runs a pixel or so inside the rim, more on a tilted face (its pixels are
    # longer in its plane): the nominal loss first, then more.
    for lost_m in (grow_m / 2, grow_m, 1.5 * grow_m):
        found = disc_centre(face, model.radius_m - lost_m)
        if found is not None:
            break
    else:
        return []
    centre, residual_m = found
    shift = centre - rect.centre_world
    error = settings.size_tolerance_m + residual_m
    return [(error, 2, 0, 1, float(shift @ rect.long_axis_world),
             float(shift @ rect.short_axis_world), True, True)]


def pin_to_measured(pose: np.ndarray, model: ObjectModel, face_axis: int,
                    rect: FaceRectangle, measured_centre_world: np.ndarray,
                    axes_world: list) -> np.ndarray:
    """``pose`` moved in the face's plane so that its face centre lies within PIN_SLACK_M of
    the measured centre along each of ``axes_world`` (ICP's finer correction is kept within
    what the rectangle's pixels can tell; beyond, it was pulled away)."""
    if not axes_world:
        return pose
    normal = pose[:3, face_axis] * np.sign(pose[:3, face_axis] @ rect.normal_world)
    face_centre = pose[:3, 3] + normal * model.size_m[face_axis] / 2
    moved = pose.copy()
    for axis in axes_world:
        off = float((measured_centre_world - face_centre) @ axis)
        moved[:3, 3] += np.sign(off) * max(abs(off) - PIN_SLACK_M, 0.0) * axis
    return moved


def _slide_to_fit(pose: np.ndarray, rect: FaceRectangle, model: ObjectModel, axis_u: int,
                  axis_v: int, view: CameraView, steps: int = 5) -> np.ndarray:
    """Where the model face is longer than what is seen, the object may sit anywhere that
    still covers the seen part: slide it along that axis (one axis, then the other) to where
    the depth image agrees with it best. ICP cannot do this: a face alone does not pin it."""
    def score(candidate):
        support, violation = depth_consistency(model, candidate, view)
        return support - 3.0 * violation

    best, best_score = pose, score(pose)
    for axis, direction, seen_m in ((axis_u, rect.long_axis_world, rect.long_m),
                                    (axis_v, rect.short_axis_world, rect.short_m)):
        slack = (model.size_m[axis] - seen_m) / 2
        if slack < 0.004:
            continue
        # Offsets of the face centre from the seen centre that keep the seen part covered.
        seen_centre = rect.centre_world
        current = float((best[:3, 3] - seen_centre) @ direction)
        start = best.copy()
        for offset in np.linspace(-slack, slack, steps):
            candidate = start.copy()
            candidate[:3, 3] = start[:3, 3] + (offset - current) * direction
            value = score(candidate)
            if value > best_score + SLIDE_MIN_GAIN:  # clear evidence, not noise
                best, best_score = candidate, value
    return best


def lowest_z_m(model: ObjectModel, pose: np.ndarray) -> float:
    """World z of the posed model's lowest point."""
    half = np.array(model.size_m) / 2
    rotation = pose[:3, :3]
    if model.shape == "cylinder":
        axis_z = abs(rotation[2, 2])
        reach = axis_z * half[2] + np.sqrt(max(1.0 - axis_z**2, 0.0)) * model.radius_m
    else:
        reach = float(np.abs(rotation[2, :]) @ half)
    return float(pose[2, 3] - reach)


def depth_consistency(model: ObjectModel, pose: np.ndarray, view: CameraView):
    """(support, violation): of the model's camera-facing surface samples not hidden behind
    something else, the shares whose pixel shows a depth within 8 mm of theirs, or more than
    15 mm behind them (the camera sees through where the object would be)."""
    points, normals = surface_samples(model)
    points_world = points @ pose[:3, :3].T + pose[:3, 3]
    normals_world = normals @ pose[:3, :3].T
    camera = view.pose_world[:3, 3]
    to_camera = camera - points_world
    cosine = np.einsum("ij,ij->i", to_camera, normals_world) / np.linalg.norm(to_camera, axis=1)
    facing = cosine > MIN_VIEW_COSINE  # grazing faces cover too few pixels to judge
    optical = (points_world[facing] - camera) @ view.pose_world[:3, :3]
    if len(optical) == 0:
        return 0.0, 1.0
    k = view.camera_matrix
    u = np.round(k[0, 0] * optical[:, 0] / optical[:, 2] + k[0, 2]).astype(int)
    v = np.round(k[1, 1] * optical[:, 1] / optical[:, 2] + k[1, 2]).astype(int)
    height, width = view.depth_m.shape
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    near = np.zeros(len(u))
    far = np.zeros(len(u))
    near[inside] = view.depth_near_m[v[inside], u[inside]]
    far[inside] = view.depth_far_m[v[inside], u[inside]]
    seen = far > 0
    if not seen.any():
        return 0.0, 1.0
    expected = optical[seen, 2]
    # Within one pixel of where a sample projects (silhouettes, rounding): the closest and
    # farthest depth there bracket what the camera could have seen of it. Samples with
    # something in front of them (occluded by another object) say nothing either way.
    support = (near[seen] - 0.008 <= expected) & (expected <= far[seen] + 0.008)
    hidden = far[seen] < expected - 0.008
    violation = near[seen] > expected + 0.015
    judged = max(int(np.sum(~hidden)), 1)
    return float(np.sum(support & ~hidden) / judged), float(np.sum(violation) / judged)


def _refine(pose: np.ndarray, model: ObjectModel, scene_points_world: np.ndarray,
            camera_position_world: np.ndarray, settings: FitSettings):
    """Point-to-plane ICP of the scene points inside the object's box (at the initial pose,
    a little larger) onto the part of the model's surface that faces the camera (the scene cannot
    contain the far side, and neighbours' points at the level of a hidden face would pull the
    pose); fitness is the share of those points that found the surface within
    ``icp_max_distance_m``."""
    local = (scene_points_world - pose[:3, 3]) @ pose[:3, :3]
    inside = np.all(np.abs(local) < np.array(model.size_m) / 2 + ICP_BOX_MARGIN_M, axis=1)
    if inside.sum() < 30:
        return pose, 0.0, float("inf")
    points, normals = surface_samples(model, ICP_MODEL_SPACING_M)
    camera_local = (camera_position_world - pose[:3, 3]) @ pose[:3, :3]
    facing = np.einsum("ij,ij->i", camera_local - points, normals) > 0
    target = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(points[facing]))
    target.normals = open3d.utility.Vector3dVector(normals[facing])
    source = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(local[inside]))
    result = open3d.pipelines.registration.registration_icp(
        source, target, settings.icp_max_distance_m, np.eye(4),
        open3d.pipelines.registration.TransformationEstimationPointToPlane(),
        open3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=15))
    # result maps scene (in the initial object frame) to the model: T_object_initial.
    refined = pose @ np.linalg.inv(result.transformation)
    return refined, float(result.fitness), float(result.inlier_rmse)
