"""Injected camera faults (sim_bridge_node/camera_faults.py): drops at the asked rate, frames
held back by the delay and released in stamp order with their own stamps, and square holes
with no return (0 mm) in depth; none of it when the faults are off."""

from __future__ import annotations

import numpy as np

from sim_bridge_node.bridge import CameraFrame
from sim_bridge_node.camera_faults import CameraFaults, CameraFaultSettings


def frame(stamp_s: float) -> CameraFrame:
    return CameraFrame("source_camera", stamp_s, np.zeros((60, 80, 3), np.uint8),
                       np.full((60, 80), 900, np.uint16), np.zeros((60, 80), np.uint16))


def test_no_faults_pass_every_frame_through_at_once_untouched():
    faults = CameraFaults(CameraFaultSettings(), np.random.default_rng(0))
    assert not faults.settings.active
    sent = frame(1.0)
    faults.push(sent)
    (out,) = faults.due(1.0)
    assert out is sent


def test_drops_delay_and_holes():
    settings = CameraFaultSettings(drop_rate=0.2, delay_s=0.2, depth_hole_rate=0.5,
                                   depth_hole_size_px=20)
    faults = CameraFaults(settings, np.random.default_rng(1))
    published = []
    for k in range(1000):
        now_s = k / 30.0
        faults.push(frame(now_s))
        for out in faults.due(now_s):
            assert now_s - out.stamp_s >= settings.delay_s - 1e-9  # late, own stamp kept
            published.append(out)
    published += faults.due(1e9)
    stamps = [f.stamp_s for f in published]
    assert stamps == sorted(stamps)
    assert 0.15 < faults.dropped / 1000 < 0.25 and len(published) == 1000 - faults.dropped
    holed = [f for f in published if (f.depth_mm == 0).any()]
    assert len(holed) == faults.holed and 0.4 < len(holed) / len(published) < 0.6
    for f in holed:
        assert (f.depth_mm == 0).sum() == 20 * 20
        assert set(np.unique(f.depth_mm)) == {0, 900}
