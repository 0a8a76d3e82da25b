"""Image sources: OpenCV VideoCapture (device, file, URL) and folders of images."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}
FOLDER_RATE_HZ = 10.0  # [Hz] a folder has no rate of its own

log = logging.getLogger("padland.camera")


class SourceError(RuntimeError):
    """The image source cannot be opened or stopped delivering; the message says which."""


class FrameSource(Protocol):
    """Something that yields BGR images until exhausted."""

    rate_hz: float | None

    def frames(self) -> Iterator[np.ndarray]:
        """Yield images (HxWx3 uint8 BGR); ends at the end of a finite source."""
        ...

    def close(self) -> None:
        """Release the device or file."""
        ...


class VideoSource:
    """cv2.VideoCapture on a device index, a video file, an RTSP or GStreamer URL."""

    def __init__(self, spec: str, loop: bool, max_failures: int) -> None:
        self._spec = spec
        self._loop = loop
        self._max_failures = max_failures
        self._is_file = Path(spec).is_file()
        target: int | str = int(spec) if spec.isdigit() else spec
        self._cap = cv2.VideoCapture(target)
        if not self._cap.isOpened():
            raise SourceError(f"cannot open video source {spec!r} (device index, video file, "
                              "RTSP or GStreamer URL expected; check it exists and is readable)")
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.rate_hz = float(fps) if fps and 0 < fps < 1000 else None

    def frames(self) -> Iterator[np.ndarray]:
        """Yield frames; a file ends (or loops); a live source tolerates a few failed reads."""
        failures = 0
        delivered = 0
        while True:
            ok, image = self._cap.read()
            if ok:
                failures = 0
                delivered += 1
                yield image
                continue
            if self._is_file:
                if delivered == 0:
                    raise SourceError(f"video file {self._spec!r} opened but no frame could be "
                                      "read from it (corrupt, empty or an unsupported codec)")
                if not self._loop:
                    return
                delivered = 0
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                continue
            failures += 1
            log.warning("read from %r failed (%d/%d)", self._spec, failures, self._max_failures)
            if failures >= self._max_failures:
                raise SourceError(f"{self._spec!r} failed {failures} reads in a row; "
                                  "is the camera still connected?")

    def close(self) -> None:
        """Release the capture."""
        self._cap.release()


class FolderSource:
    """The images of a folder in name order."""

    def __init__(self, folder: Path, loop: bool) -> None:
        self._paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._paths:
            raise SourceError(f"folder {str(folder)!r} has no images "
                              f"({', '.join(sorted(IMAGE_SUFFIXES))})")
        self._loop = loop
        self.rate_hz: float | None = FOLDER_RATE_HZ

    def frames(self) -> Iterator[np.ndarray]:
        """Yield each image once (or forever with loop)."""
        while True:
            for path in self._paths:
                image = cv2.imread(str(path), cv2.IMREAD_COLOR)
                if image is None:
                    raise SourceError(f"cannot read image {str(path)!r}")
                yield image
            if not self._loop:
                return

    def close(self) -> None:
        """Nothing to release."""


def open_source(spec: str, loop: bool = False, max_failures: int = 10) -> FrameSource:
    """Open the source a spec names: an existing folder, else a VideoCapture target.

    Raises:
        SourceError: if it cannot be opened.
    """
    path = Path(spec)
    if path.is_dir():
        return FolderSource(path, loop)
    if not spec.isdigit() and "://" not in spec and "!" not in spec and not path.exists():
        raise SourceError(f"video source {spec!r} does not exist (not a device index, file, "
                          "folder or URL)")
    return VideoSource(spec, loop, max_failures)
