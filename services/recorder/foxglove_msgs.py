"""padland messages as Foxglove's well-known messages (images, annotations, poses). Pure.

One place that decides how a padland message looks in Foxglove, for the recording and the live
view alike. 3-D output is ENU (``world``: x east, y north, z up) from PX4's local NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import foxglove.messages as fm
import numpy as np

from schemas import Encoding, Frame, GroundTruth, Observation, TrackState, keys

WORLD_FRAME = "world"
CAMERA_FRAME = "camera"
IMAGE_FORMATS = ("raw", "png", "jpeg")
JPEG_QUALITY = 90
OBSERVED = fm.Color(r=0.1, g=0.9, b=0.2, a=1.0)  # detector: green
TRUTH = fm.Color(r=1.0, g=0.2, b=0.8, a=1.0)  # ground truth: magenta
TRACKED = fm.Color(r=0.2, g=0.6, b=1.0, a=1.0)  # tracker: blue
CENTROID_DIAMETER_PX = 10.0


@dataclass(frozen=True)
class FoxgloveMessage:
    """One message for a Foxglove channel: topic, the SDK message (has encode/get_schema)."""

    topic: str
    message: Any


def timestamp(stamp_ns: int) -> fm.Timestamp:
    """A Foxglove timestamp from nanoseconds."""
    return fm.Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


def image_message(frame: Frame, image_format: str = "raw") -> Any:
    """The frame as ``foxglove.RawImage`` (``raw``) or ``foxglove.CompressedImage``.

    Raises:
        ValueError: for an unknown ``image_format``.
    """
    ts = timestamp(frame.header.stamp_ns)
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image format {image_format!r}: expected one of {IMAGE_FORMATS}")
    if frame.encoding is Encoding.JPEG and image_format == "jpeg":
        # Already compressed on the bus: recorded as it came, not encoded again.
        return fm.CompressedImage(timestamp=ts, frame_id=CAMERA_FRAME, data=frame.data,
                                  format="jpeg")
    if image_format == "raw":
        image = frame.image()  # decoded, for a jpeg frame
        encoding = Encoding.BGR8 if image.ndim == 3 else Encoding.MONO8
        return fm.RawImage(timestamp=ts, frame_id=CAMERA_FRAME, width=frame.width_px,
                           height=frame.height_px, encoding=encoding.value,
                           step=frame.width_px * encoding.channels,
                           data=image.tobytes() if frame.encoding is Encoding.JPEG else frame.data)
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if image_format == "jpeg" else [
        cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, data = cv2.imencode(f".{image_format}", frame.image(), params)
    if not ok:
        raise ValueError(f"cannot encode the frame as {image_format}")
    return fm.CompressedImage(timestamp=ts, frame_id=CAMERA_FRAME, data=data.tobytes(),
                              format=image_format)


def calibration_message(frame: Frame) -> fm.CameraCalibration:
    """The frame's intrinsics as ``foxglove.CameraCalibration``, its lens distortion in ``D``.

    OpenCV's order is ROS's: ``plumb_bob`` (k1, k2, p1, p2, k3) for up to 5 coefficients,
    ``rational_polynomial`` for 8. (Recorded as zeros until 2026-12-21: a replay then had no
    lens, and the detector's answers differed from the recorded ones.)
    """
    k = frame.intrinsics
    dist = [float(v) for v in k.distortion]
    model = "rational_polynomial" if len(dist) > 5 else "plumb_bob"
    dist += [0.0] * ((8 if len(dist) > 5 else 5) - len(dist))
    return fm.CameraCalibration(
        timestamp=timestamp(frame.header.stamp_ns), frame_id=CAMERA_FRAME,
        width=frame.width_px, height=frame.height_px, distortion_model=model,
        D=dist, K=[k.fx_px, 0.0, k.cx_px, 0.0, k.fy_px, k.cy_px, 0.0, 0.0, 1.0],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[k.fx_px, 0.0, k.cx_px, 0.0, 0.0, k.fy_px, k.cy_px, 0.0, 0.0, 0.0, 1.0, 0.0])


def _quad(stamp_ns: int, corners: Any, centroid: Any, color: fm.Color
          ) -> fm.ImageAnnotations:
    ts = timestamp(stamp_ns)
    points = [fm.PointsAnnotation(
        timestamp=ts, type=fm.PointsAnnotationType.LineLoop, thickness=2.0, outline_color=color,
        points=[fm.Point2(x=float(x), y=float(y)) for x, y in corners])] if corners else []
    circles = [fm.CircleAnnotation(
        timestamp=ts, position=fm.Point2(x=float(centroid[0]), y=float(centroid[1])),
        diameter=CENTROID_DIAMETER_PX, thickness=2.0, outline_color=color)] if centroid else []
    return fm.ImageAnnotations(timestamp=ts, points=points, circles=circles)


def observation_annotations(obs: Observation) -> fm.ImageAnnotations:
    """The detected quad and centroid (empty annotations for an invalid observation)."""
    return _quad(obs.header.stamp_ns, obs.corners_px, obs.centroid_px, OBSERVED)


def truth_annotations(gt: GroundTruth) -> fm.ImageAnnotations:
    """The pad's true quad and centroid, projected by the sim."""
    return _quad(gt.header.stamp_ns, gt.pad_corners_px, gt.pad_centroid_px, TRUTH)


def track_annotations(state: TrackState) -> fm.ImageAnnotations:
    """The tracker's estimated centroid and the box O_w x O_h rotated by theta around it."""
    xc, yc, w, h, theta = state.x[:5]
    c, s = math.cos(theta), math.sin(theta)
    corners = [(xc + c * dx - s * dy, yc + s * dx + c * dy)
               for dx, dy in ((-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2))]
    return _quad(state.header.stamp_ns, corners, (xc, yc), TRACKED)


def enu(position_ned_m: tuple[float, float, float], yaw_ned_rad: float
        ) -> tuple[fm.Vector3, fm.Quaternion]:
    """A NED position and heading in ENU: (x east, y north, z up), yaw about +z from east."""
    n, e, d = position_ned_m
    yaw_enu = math.pi / 2 - yaw_ned_rad
    return (fm.Vector3(x=e, y=n, z=-d),
            fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw_enu / 2), w=math.cos(yaw_enu / 2)))


def _pose(stamp_ns: int, position_ned_m: tuple[float, float, float], yaw_ned_rad: float
          ) -> fm.PoseInFrame:
    position, orientation = enu(position_ned_m, yaw_ned_rad)
    return fm.PoseInFrame(timestamp=timestamp(stamp_ns), frame_id=WORLD_FRAME,
                          pose=fm.Pose(position=position, orientation=orientation))


def _transform(stamp_ns: int, child: str, position_ned_m: tuple[float, float, float],
               yaw_ned_rad: float) -> fm.FrameTransform:
    translation, rotation = enu(position_ned_m, yaw_ned_rad)
    return fm.FrameTransform(timestamp=timestamp(stamp_ns), parent_frame_id=WORLD_FRAME,
                             child_frame_id=child, translation=translation, rotation=rotation)


def derived(key: str, msg: Any, vehicle: str, image_format: str = "raw") -> list[FoxgloveMessage]:
    """The Foxglove messages one padland message on ``key`` adds (may be none)."""
    stream = tuple(key.split("/")[2:4])
    out: list[FoxgloveMessage] = []
    if stream == keys.FRAME:
        out += [FoxgloveMessage(key, image_message(msg, image_format)),
                FoxgloveMessage(f"{key}/calibration", calibration_message(msg))]
    elif stream == keys.OBSERVATION:
        out.append(FoxgloveMessage(f"{key}/annotations", observation_annotations(msg)))
    elif stream == keys.TRACK_STATE:
        out.append(FoxgloveMessage(f"{key}/annotations", track_annotations(msg)))
    elif stream == keys.GROUND_TRUTH:
        stamp = msg.header.stamp_ns
        vehicle_ned = (msg.vehicle_position_ned_m, msg.vehicle_yaw_rad)
        pad_ned = (msg.pad_position_ned_m, msg.pad_yaw_rad)
        out += [FoxgloveMessage(f"{key}/annotations", truth_annotations(msg)),
                FoxgloveMessage(f"{key}/vehicle_pose", _pose(stamp, *vehicle_ned)),
                FoxgloveMessage(f"{key}/pad_pose", _pose(stamp, *pad_ned)),
                FoxgloveMessage("/tf", _transform(stamp, f"{vehicle}/truth", *vehicle_ned)),
                FoxgloveMessage("/tf", _transform(stamp, "pad", *pad_ned))]
    elif stream == keys.TELEMETRY:
        stamp = msg.header.stamp_ns
        out += [FoxgloveMessage(f"{key}/pose", _pose(stamp, msg.position_ned_m, msg.yaw_rad)),
                FoxgloveMessage("/tf", _transform(stamp, vehicle, msg.position_ned_m,
                                                  msg.yaw_rad))]
    return out


def frame_from_image(raw: Any, header: Any, intrinsics: Any) -> Frame:
    """Rebuild a padland Frame from a decoded RawImage/CompressedImage protobuf message.

    Raises:
        ValueError: for an encoding padland frames do not use, or undecodable image data.
    """
    if hasattr(raw, "encoding"):  # RawImage
        encoding = Encoding(raw.encoding)
        shape = (raw.height, raw.width, 3) if encoding is Encoding.BGR8 else (raw.height,
                                                                              raw.width)
        image = np.frombuffer(raw.data, dtype=np.uint8).reshape(shape)
    else:
        image = cv2.imdecode(np.frombuffer(raw.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError(f"cannot decode a {raw.format} image")
    return Frame.from_image(header, image, intrinsics)


