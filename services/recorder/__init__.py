"""Recording, replay, plots and the live view of the bus: ``padland record|replay|plot|view``.

Not a pipeline service: tools that join the bus like any peer.

- ``record`` (also ``padland up --record FILE``) subscribes to ``padland/<vehicle>/**`` and writes
  every key's messages to one MCAP file (:mod:`mcap`): a channel per key, named by the key.
  Frames (``camera/frame``) are ``foxglove.RawImage`` (lossless, default), or
  ``foxglove.CompressedImage`` (``png`` lossless, ``jpeg`` small); every other message is JSON
  with its pydantic JSON schema (``padland.<Type>``), so Foxglove plots any field as a time
  series. Derived channels for Foxglove's panels (protobuf, the Foxglove SDK's schemas):
  ``<frame key>/calibration`` (``foxglove.CameraCalibration``), ``<observation key>/annotations``
  and ``<ground truth key>/annotations`` and ``<track key>/annotations``
  (``foxglove.ImageAnnotations``: the pad's quad and centroid over the frame), ``<ground truth
  key>/vehicle_pose`` and ``/pad_pose`` (``foxglove.PoseInFrame``), ``<telemetry key>/pose``, and
  ``/tf`` (``foxglove.FrameTransform`` world→vehicle, world→pad). 3-D frames are ENU (``world``:
  x east, y north, z up), converted from PX4's NED.
- ``replay`` publishes recorded frames (optionally telemetry) on the bus in place of the camera or
  the sim, at the recorded rate or as fast as the detector answers; also a video file or a
  folder of images.
- ``plot`` (also ``padland up --out DIR``) writes the PNGs of a run from its recording.
- ``view`` serves the live bus to Foxglove over the Foxglove SDK's WebSocket server, with the
  same channels as a recording.
"""
