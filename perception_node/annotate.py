"""The annotated image: what perception saw and chose, drawn on the color image."""

from __future__ import annotations

import cv2
import numpy as np

from cell_core.camera_geometry import project
from cell_core.poses import invert, transform_points
from perception_node.detector import Detection

PICK_RGB = (255, 255, 255)
OBJECT_TINT = 0.45


def annotate(rgb: np.ndarray, detection: Detection, camera_matrix: np.ndarray,
             camera_pose_world: np.ndarray) -> np.ndarray:
    """Tinted masks of fitted faces (labelled with model and fitness), pick points numbered
    best first, and the detected bin outline."""
    image = rgb.copy()
    world_to_optical = invert(camera_pose_world)
    for fit in detection.objects:
        color = np.array(fit.model.color_rgb) * 255
        mask = np.zeros(image.shape[:2], dtype=bool)
        mask[fit.face.pixels[:, 0], fit.face.pixels[:, 1]] = True
        image[mask] = (1 - OBJECT_TINT) * image[mask] + OBJECT_TINT * color
        row, col = fit.face.pixels.mean(axis=0).astype(int)
        cv2.putText(image, f"{fit.model.name} {fit.fitness:.2f}", (int(col) - 20, int(row)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.3, (0, 0, 0), 1, cv2.LINE_AA)
    for rank, pick in enumerate(detection.picks, start=1):
        optical = transform_points(world_to_optical, pick.tool_pose_world[None, :3, 3])
        u, v = project(optical, camera_matrix)[0]
        cv2.circle(image, (int(u), int(v)), 4, PICK_RGB, 1, cv2.LINE_AA)
        cv2.putText(image, str(rank), (int(u) + 5, int(v) - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    PICK_RGB, 1, cv2.LINE_AA)
    for estimate in detection.bins.values():
        length, width, height = estimate.pose.inner_size_m
        corners = np.array([[sx * length / 2, sy * width / 2, 0.0]
                            for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
        corners[:, 2] = height + 0.01
        optical = transform_points(world_to_optical,
                                   transform_points(estimate.pose.matrix, corners))
        pixels = project(optical, camera_matrix).astype(np.int32)
        cv2.polylines(image, [pixels], True, (255, 255, 0), 1, cv2.LINE_AA)
    return image
