"""The camera service over Zenoh: frames from a real source, stamped at capture."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from schemas import Frame, keys
from tests.conftest import REPO


def _folder(tmp_path: Path, n: int) -> Path:
    folder = tmp_path / "images"
    folder.mkdir()
    for i in range(n):
        img = np.full((48, 64, 3), 40 * i, np.uint8)
        cv2.putText(img, str(i), (20, 35), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
        assert cv2.imwrite(str(folder / f"{i:03d}.png"), img)
    return folder


def _publish_until(router, frames, n: int, **env: str) -> tuple[list[Frame], str]:
    """Run the camera service until ``n`` frames were recorded; returns them and its output."""
    proc = subprocess.Popen([sys.executable, "-m", "services.camera"], cwd=REPO, text=True,
                            env=router.env(**env), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        got = frames.wait_for(lambda m: m if len(m) >= n else None)
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0, out  # SIGTERM is a clean stop
    return got, out


def test_folder_source_publishes_every_image_in_order(tmp_path, router, recorders) -> None:
    frames = recorders.record(keys.FRAME, Frame)
    folder = _folder(tmp_path, 3)
    # loop=true so the service keeps publishing until the recorder (subscribed before the
    # service's first put may propagate) has seen a full cycle; then it is stopped.
    got, _ = _publish_until(router, frames, 7, PADLAND_CAMERA_SOURCE=str(folder),
                            PADLAND_CAMERA_LOOP="true", PADLAND_CAMERA_RATE_HZ="50",
                            PADLAND_CAMERA_HFOV_RAD="1.5")
    first = got[0]
    assert (first.width_px, first.height_px, first.encoding.value) == (64, 48, "bgr8")
    assert first.intrinsics.cx_px == 32.0
    # The images come round in name order: brightness 0, 40, 80, 0, ...
    levels = [int(f.image()[0, 0, 0]) for f in got]
    start = levels.index(0)
    assert levels[start:start + 4] == [0, 40, 80, 0]
    stamps = [f.header.stamp_ns for f in got]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    assert all(f.header.source_wall_ns >= f.header.stamp_ns for f in got)  # wall clock


def test_jpeg_quality_publishes_compressed_frames(tmp_path, router, recorders) -> None:
    """PADLAND_CAMERA_JPEG_QUALITY: JPEG on the bus, decoded on receipt close to the image."""
    frames = recorders.record(keys.FRAME, Frame)
    folder = _folder(tmp_path, 3)
    got, _ = _publish_until(router, frames, 4, PADLAND_CAMERA_SOURCE=str(folder),
                            PADLAND_CAMERA_LOOP="true", PADLAND_CAMERA_RATE_HZ="50",
                            PADLAND_CAMERA_JPEG_QUALITY="90")
    assert {f.encoding.value for f in got} == {"jpeg"}
    source = {int(cv2.imread(str(p))[0, 0, 0]): cv2.imread(str(p))
              for p in sorted(folder.iterdir())}
    for f in got:
        image = f.image()
        level = min(source, key=lambda v: abs(v - int(np.median(image[..., 0]))))
        assert np.abs(image.astype(int) - source[level]).mean() < 3.0
        assert len(f.data) < image.nbytes / 4


def test_unopenable_source_exits_non_zero_with_a_clear_error(tmp_path, router) -> None:
    for source in (str(tmp_path / "missing.mp4"), str(tmp_path)):  # missing file, empty folder
        proc = subprocess.run([sys.executable, "-m", "services.camera"], cwd=REPO, text=True,
                              env=router.env(PADLAND_CAMERA_SOURCE=source),
                              capture_output=True, timeout=60)
        assert proc.returncode == 1
        assert source in proc.stderr


def test_bad_settings_exit_2_quoting_the_value(router) -> None:
    proc = subprocess.run([sys.executable, "-m", "services.camera"], cwd=REPO, text=True,
                          env=router.env(PADLAND_CAMERA_RATE_HZ="-5"), capture_output=True,
                          timeout=60)
    assert proc.returncode == 2
    assert "rate_hz" in proc.stderr and "-5" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "services.camera"], cwd=REPO, text=True,
                          env=router.env(PADLAND_CAMERA_DISTORTION="[-0.03]"),
                          capture_output=True, timeout=60)
    assert proc.returncode == 2
    assert "distortion needs 0, 4, 5 or 8 coefficients" in proc.stderr


def test_video_file_source_publishes_its_frames(tmp_path, router, recorders) -> None:
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    assert writer.isOpened()
    for i in range(5):
        writer.write(np.full((48, 64, 3), 50 * i, np.uint8))
    writer.release()
    frames = recorders.record(keys.FRAME, Frame)
    got, out = _publish_until(router, frames, 6, PADLAND_CAMERA_SOURCE=str(video),
                              PADLAND_CAMERA_LOOP="true", PADLAND_CAMERA_ENCODING="mono8")
    assert "25.00 Hz" in out  # the file's own rate
    assert all((f.width_px, f.height_px, f.encoding.value) == (64, 48, "mono8") for f in got)
    # MJPG is lossy: the grey levels come back within a few counts, in order, looping.
    levels = [int(round(float(f.image().mean()) / 50.0)) for f in got]
    start = levels.index(0)
    assert levels[start:start + 6] == [0, 1, 2, 3, 4, 0][:len(levels[start:start + 6])]
    assert len(levels[start:]) >= 2
