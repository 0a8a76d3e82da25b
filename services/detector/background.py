"""Acquisition on a worker thread, so that no frame waits for one (real time only).

A tracked frame costs ``auto`` 2-11 ms; an acquisition 35-170 ms (a global search of the frame,
several camera periods). Done in line, every acquisition delays its frame's observation, and
the frames queued behind it, by that much: the pipeline's p99 latency was the acquisition time.
Here the frame that needs an acquisition hands it to one worker thread and is answered at once
(invalid: the pad is not known on it); later frames are answered at once too until the worker
is done. A successful acquisition on frame k is then tracked from on the next frame, by ECC
from frame k's homography: the first valid observation is a tracked one, at tracking latency.
OpenCV releases the GIL, so on 2 cores the search runs beside the other work.

The result depends on when the worker finishes in wall time, so a lockstep run, which must
repeat, acquires in line (``DetectorSettings.background_acquisition``, false in lockstep).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from services.detector.backends import AutoBackend, Prior, Sides
from services.detector.detector import Detection, to_gray


class BackgroundAcquisition:
    """:class:`AutoBackend` with its acquisitions on a worker thread.

    Per frame: adopt a finished acquisition (if the track is still lost); track; on a miss,
    start an acquisition on this frame unless one runs or the lost-search throttle
    (``lost_search_after`` / ``search_period``, counted in frames since the last search
    started) says wait; answer invalid. While an acquisition runs nothing tracks, so the
    worker and this thread never share the backend's state.

    Args:
        backend: the ``auto`` backend; owned from now on.
    """

    def __init__(self, backend: AutoBackend) -> None:
        self.backend = backend
        self.name = backend.name
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="acquire")
        self._pending: Future[Detection] | None = None
        self._since_search = 0  # frames since the last search started (while lost)
        self.searches = 0  # acquisitions started
        self.adopted = 0  # acquisitions that found the pad and were tracked from

    def detect(self, image: np.ndarray, prior: Prior | None = None,
               sides_px: Sides | None = None,
               full_image: Callable[[], np.ndarray] | None = None) -> Detection:
        """This frame's detection, never waiting for an acquisition.

        ``full_image`` as in :meth:`AutoBackend.detect`.
        """
        gray = to_gray(image)
        if self._pending is not None and self._pending.done():
            found, self._pending = self._pending.result(), None
            if found.valid and self.backend.last_homography is None:
                self.backend.settle(found)
                self.adopted += 1
        last = self.backend.last_homography
        det = self.backend.track(gray, prior, sides_px)
        if det is not None and det.valid:
            self.backend.settle(det)
            self._since_search = 0
            return det
        self._since_search += 1
        if self._pending is None and self._search_due():
            whole = image if full_image is None else full_image()  # colour, if it is
            self._pending = self._pool.submit(
                self.backend.acquire, gray if full_image is None else to_gray(whole), prior,
                last, sides_px, whole if whole.ndim == 3 else None)
            self._since_search = 0
            self.searches += 1
            reason = "acquiring in the background"
        elif self._pending is not None:
            reason = "acquisition running"
        else:
            reason = f"lost: searching every {self.backend.search_period}th frame"
        if det is not None:  # the track was lost on this frame: say how
            reason = f"{det.reason}; {reason}"
        miss = Detection(False, reason, backend=self.name,
                         score=None if det is None else det.score)
        self.backend.settle(miss)
        return miss

    def _search_due(self) -> bool:
        if not self.backend.throttled:
            return True
        return self._since_search >= self.backend.search_period

    def track_bounds(self, prior: Prior | None, image_w: int, image_h: int
                     ) -> tuple[int, int, int, int] | None:
        """:meth:`AutoBackend.track_bounds`, or None when an acquisition has finished.

        It may be adopted on this frame, and the track then starts from its pose.
        """
        if self._pending is not None and self._pending.done():
            return None  # it may be adopted on this frame: then the track starts elsewhere
        return self.backend.track_bounds(prior, image_w, image_h)

    def wait_idle(self, timeout_s: float | None = None) -> None:
        """Block until the running acquisition, if any, has ended (its result is kept)."""
        if self._pending is not None:
            self._pending.exception(timeout=timeout_s)

    def close(self) -> None:
        """Stop the worker (waits for a running acquisition, at most one search)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
