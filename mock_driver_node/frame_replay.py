"""Camera frames from a recording, for a driver without cameras of its own to replay.

A frame is one camera's colour image, aligned depth and camera_info with the same stamp, as the
contract publishes them. They are read raw (CDR, as recorded) from an MCAP file written by
``./cell demo --record`` or ``ros2 bag record -s mcap``; the stamp is read from the CDR header
(little-endian encapsulation, then builtin_interfaces/Time), so nothing here needs rclpy.
Recordings thin images per topic, so only stamps present on all three topics make a frame.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass

from mcap.exceptions import McapError
from mcap.reader import make_reader

PARTS = ("color/image_raw", "aligned_depth_to_color/image_raw", "color/camera_info")
CDR_LITTLE_ENDIAN = (0x00, 0x01)


class FrameReplayError(ValueError):
    """The recording is missing, unreadable or holds no complete frame of a camera."""


@dataclass(frozen=True)
class RecordedFrame:
    camera: str
    stamp_ns: int
    cdr: dict  # part (one of PARTS) -> CDR bytes


def cdr_header_stamp_ns(cdr: bytes) -> int:
    """header.stamp of a CDR-encoded message whose first field is a std_msgs/Header."""
    if len(cdr) < 12 or tuple(cdr[:2]) != CDR_LITTLE_ENDIAN:
        raise FrameReplayError(f"not a little-endian CDR message ({len(cdr)} bytes)")
    sec, nanosec = struct.unpack_from("<iI", cdr, 4)
    return sec * 1_000_000_000 + nanosec


def read_frames(path: str, camera_names) -> dict[str, list[RecordedFrame]]:
    """Every complete frame of each camera in ``path``, in stamp order."""
    if not os.path.isfile(path):
        raise FrameReplayError(f"frames_mcap: no file {path}")
    topics = {f"/{camera}/{part}": (camera, part) for camera in camera_names for part in PARTS}
    parts: dict[tuple[str, int], dict] = {}
    try:
        with open(path, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages(topics=list(topics)):
                camera, part = topics[channel.topic]
                key = (camera, cdr_header_stamp_ns(message.data))
                parts.setdefault(key, {})[part] = bytes(message.data)
    except (OSError, ValueError, McapError) as error:
        raise FrameReplayError(f"frames_mcap {path}: {error}") from error
    frames: dict[str, list[RecordedFrame]] = {camera: [] for camera in camera_names}
    for (camera, stamp_ns), cdr in sorted(parts.items(), key=lambda item: item[0][1]):
        if len(cdr) == len(PARTS):
            frames[camera].append(RecordedFrame(camera, stamp_ns, cdr))
    empty = [camera for camera, found in frames.items() if not found]
    if empty:
        raise FrameReplayError(f"frames_mcap {path}: no complete frame (colour, depth and "
                               f"camera_info with one stamp) of {empty}")
    return frames
