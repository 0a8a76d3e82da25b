"""The project's landing pad images, drawn procedurally (no downloaded art).

Three kinds: ``default`` (:func:`make_pad`, rich in keypoints), ``paper`` (:func:`make_paper_pad`,
the low-texture style of the paper's pad: a bold white "H" in a white ring on a plain
background only slightly darker than the sim's ground) and ``fiducial``
(:func:`make_fiducial_pad`: one big AprilTag 36h11 and four small ones).

The pad is square: a thick dark border (for a future border-based detector) around a
deterministic, non-symmetric pattern at several scales, so that feature detectors (SIFT, ORB)
find many distinctive keypoints whether the pad spans ~60 px or its full resolution, and so that
the homography's orientation is unique (one marked corner, text, no rotational symmetry).

Run ``python -m services.sim.padgen OUT.png [SIZE_PX] [SEED] [--kind KIND]`` to write one; the
committed ``services/assets/pad.png``, ``pad_paper.png`` and ``pad_fiducial.png`` are the three
kinds with the defaults.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

DEFAULT_SIZE_PX = 512  # [px] side of the default pad image
BORDER_FRAC = 0.08  # thickness of the dark border, fraction of the side

_DARK_BGR = (20, 20, 20)
_PAPER_BGR = (235, 235, 235)


def _palette(rng: np.random.Generator) -> tuple[int, int, int]:
    """A random BGR colour whose grey level is far from the paper's (good contrast)."""
    grey = int(rng.choice([30, 60, 95, 130, 165]))
    tint = rng.integers(-25, 26, size=3)
    return tuple(int(np.clip(grey + t, 0, 255)) for t in tint)  # type: ignore[return-value]


def make_pad(size_px: int = DEFAULT_SIZE_PX, seed: int = 0) -> np.ndarray:
    """Draw the landing pad.

    The drawing is done on a 512 px canvas scaled by ``size_px / 512`` so that every size shows
    the same pattern, and is fully determined by ``seed``.

    Args:
        size_px: side of the square image [px], at least 64.
        seed: seed of the pattern's random layout.

    Returns:
        The pad, BGR uint8, shape (size_px, size_px, 3).

    Raises:
        ValueError: if ``size_px`` < 64.
    """
    if size_px < 64:
        raise ValueError(f"size_px must be at least 64, got {size_px}")
    rng = np.random.default_rng(seed)
    s = size_px / 512.0  # drawing scale: all coordinates below are on a 512 canvas

    def p(v: float) -> int:
        return int(round(v * s))

    img = np.full((size_px, size_px, 3), _PAPER_BGR, dtype=np.uint8)
    b = BORDER_FRAC * 512
    lo, hi = b, 512 - b  # inner area on the 512 canvas
    line = cv2.LINE_AA

    # Coarse scale: big overlapping blobs and blocks, visible when the pad spans ~60 px.
    for _ in range(11):
        cx, cy = rng.uniform(lo + 40, hi - 40, size=2)
        kind = rng.integers(0, 3)
        colour = _palette(rng)
        if kind == 0:
            cv2.circle(img, (p(cx), p(cy)), p(rng.uniform(30, 60)), colour, -1, line)
        elif kind == 1:
            w, h = rng.uniform(50, 110, size=2)
            cv2.rectangle(img, (p(cx - w / 2), p(cy - h / 2)), (p(cx + w / 2), p(cy + h / 2)),
                          colour, -1, line)
        else:
            n = int(rng.integers(3, 6))
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            r = rng.uniform(35, 75, n)
            pts = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], axis=1) * s
            cv2.fillPoly(img, [np.round(pts).astype(np.int32)], colour, line)

    # Medium scale: polygons, rings and blocks.
    for _ in range(50):
        cx, cy = rng.uniform(lo + 12, hi - 12, size=2)
        kind = rng.integers(0, 4)
        colour = _palette(rng) if rng.random() < 0.7 else _PAPER_BGR
        if kind == 0:
            cv2.circle(img, (p(cx), p(cy)), p(rng.uniform(8, 20)), colour, -1, line)
        elif kind == 1:
            cv2.circle(img, (p(cx), p(cy)), p(rng.uniform(10, 22)), colour, max(1, p(4)), line)
        elif kind == 2:
            w, h = rng.uniform(12, 36, size=2)
            cv2.rectangle(img, (p(cx - w / 2), p(cy - h / 2)), (p(cx + w / 2), p(cy + h / 2)),
                          colour, -1, line)
        else:
            n = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            r = rng.uniform(10, 28, n)
            pts = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], axis=1) * s
            cv2.fillPoly(img, [np.round(pts).astype(np.int32)], colour, line)

    # Fine scale: small dots and ticks for the full-resolution keypoints.
    for _ in range(70):
        cx, cy = rng.uniform(lo + 4, hi - 4, size=2)
        colour = _DARK_BGR if rng.random() < 0.6 else _PAPER_BGR
        cv2.circle(img, (p(cx), p(cy)), max(1, p(rng.uniform(2.5, 5))), colour, -1, line)

    # Thick text: distinctive and orientation-revealing at medium and fine scales.
    font = cv2.FONT_HERSHEY_DUPLEX
    cv2.putText(img, "PADLAND", (p(lo + 30), p(hi - 28)), font, 1.9 * s, _PAPER_BGR,
                max(1, p(11)), line)
    cv2.putText(img, "PADLAND", (p(lo + 30), p(hi - 28)), font, 1.9 * s, _DARK_BGR,
                max(1, p(5)), line)
    cv2.putText(img, "7R", (p(hi - 95), p(lo + 70)), cv2.FONT_HERSHEY_SIMPLEX, 1.8 * s,
                (40, 40, 170), max(1, p(7)), line)

    # The dark border, and a marked corner: a big triangle inside the top-left corner and a
    # white notch cut into the border there, so no rotation or mirror of the pad looks the same.
    cv2.rectangle(img, (0, 0), (size_px - 1, size_px - 1), _DARK_BGR, max(1, p(b)) * 2)
    tri = np.array([[lo, lo], [lo + 95, lo], [lo, lo + 95]]) * s
    cv2.fillPoly(img, [np.round(tri).astype(np.int32)], _DARK_BGR, line)
    cv2.rectangle(img, (p(b * 0.3), p(b * 0.3)), (p(b * 0.7), p(b * 0.7)), _PAPER_BGR, -1)
    return img


# Paper-style pad: plain background a little darker than the sim's ground (grey ~102, BGR
# 70/105/110), a white ring and a bold white H; no other texture.
PAPER_BACKGROUND_BGR = (62, 92, 98)  # grey level ~90: "barely darker than the grass"
PAPER_FIGURE_BGR = (245, 245, 245)


def make_paper_pad(size_px: int = DEFAULT_SIZE_PX) -> np.ndarray:
    """Draw the paper-style, low-texture pad: a bold white H in a white ring, plain background.

    The figure is symmetric under a half turn (as helipads are), so its orientation is only
    defined up to 180 deg; the observation (theta folded by 90 deg) does not need more.

    Args:
        size_px: side of the square image [px], at least 64.

    Returns:
        The pad, BGR uint8, shape (size_px, size_px, 3).

    Raises:
        ValueError: if ``size_px`` < 64.
    """
    if size_px < 64:
        raise ValueError(f"size_px must be at least 64, got {size_px}")
    s = size_px / 512.0

    def p(v: float) -> int:
        return int(round(v * s))

    img = np.full((size_px, size_px, 3), PAPER_BACKGROUND_BGR, dtype=np.uint8)
    line = cv2.LINE_AA
    centre = (p(255.5), p(255.5))
    cv2.circle(img, centre, p(200), PAPER_FIGURE_BGR, max(1, p(30)), line)
    # The H: two bars and a cross bar, on the 512 canvas.
    for x0, y0, x1, y1 in ((160, 140, 210, 372), (302, 140, 352, 372), (210, 231, 302, 281)):
        cv2.rectangle(img, (p(x0), p(y0)), (p(x1), p(y1)), PAPER_FIGURE_BGR, -1, line)
    return img


FIDUCIAL_DICTIONARY = "DICT_APRILTAG_36h11"
# (id, top-left x, top-left y, side) on the 512 canvas: one big tag for height, four small ones
# in the corners for the last metre (when the big one overflows the frame).
# White gaps of 20 canvas px keep the small tags' contours apart from the big one's when the
# pad is seen small.
FIDUCIAL_LAYOUT = ((0, 96, 96, 320), (1, 12, 12, 64), (2, 436, 12, 64), (3, 436, 436, 64),
                   (4, 12, 436, 64))


def make_fiducial_pad(size_px: int = DEFAULT_SIZE_PX) -> np.ndarray:
    """Draw the fiducial pad: AprilTag 36h11 id 0 (big, centred) and ids 1-4 (small, corners).

    Args:
        size_px: side of the square image [px], at least 256.

    Returns:
        The pad, BGR uint8, shape (size_px, size_px, 3).

    Raises:
        ValueError: if ``size_px`` < 256.
    """
    if size_px < 256:
        raise ValueError(f"size_px must be at least 256, got {size_px}")
    s = size_px / 512.0
    img = np.full((size_px, size_px), 240, dtype=np.uint8)
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, FIDUCIAL_DICTIONARY))
    for marker_id, x, y, side in FIDUCIAL_LAYOUT:
        x0, y0, n = int(round(x * s)), int(round(y * s)), int(round(side * s))
        img[y0:y0 + n, x0:x0 + n] = cv2.aruco.generateImageMarker(dictionary, marker_id, n)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


KINDS = ("default", "paper", "fiducial")


def make_kind(kind: str, size_px: int = DEFAULT_SIZE_PX, seed: int = 0) -> np.ndarray:
    """The pad of this kind (see the module docstring); ``seed`` only affects ``default``.

    Raises:
        ValueError: on an unknown kind or a too small size.
    """
    if kind == "default":
        return make_pad(size_px, seed)
    if kind == "paper":
        return make_paper_pad(size_px)
    if kind == "fiducial":
        return make_fiducial_pad(size_px)
    raise ValueError(f"unknown pad kind {kind!r}; expected one of {KINDS}")


def main(argv: list[str]) -> int:
    """Write a pad: ``OUT.png [SIZE_PX] [SEED] [--kind KIND]``; returns the exit status."""
    kind = "default"
    if "--kind" in argv:
        i = argv.index("--kind")
        kind = argv[i + 1] if i + 1 < len(argv) else ""
        argv = argv[:i] + argv[i + 2:]
    if not 1 <= len(argv) <= 3 or kind not in KINDS:
        print("usage: python -m services.sim.padgen OUT.png [SIZE_PX] [SEED] "
              f"[--kind {'|'.join(KINDS)}]", file=sys.stderr)
        return 2
    size_px = int(argv[1]) if len(argv) > 1 else DEFAULT_SIZE_PX
    seed = int(argv[2]) if len(argv) > 2 else 0
    out = Path(argv[0])
    if not cv2.imwrite(str(out), make_kind(kind, size_px, seed)):
        print(f"could not write {str(out)!r}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
