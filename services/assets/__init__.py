"""Data shared by services: the project's default landing pad image.

The detector uses it as its template, the sim as the pad's texture; both take another image by
configuration (``padland up --pad PATH`` sets both). The image is made by
``python -m services.sim.padgen services/assets/pad.png``.

The other pads, each a test case wherever the default is: ``pad_paper.png`` (the paper's style,
low texture) and ``pad_fiducial.png`` (AprilTags), made by ``padgen --kind paper|fiducial``;
``pad_photo.jpg``, a photo: a 512x512 crop of ``grace_hopper.jpg`` from Matplotlib's sample
data (a U.S. Navy photograph of Rear Admiral Grace Hopper, in the public domain).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image

DEFAULT_PAD_PATH = Path(__file__).with_name("pad.png")
PAPER_PAD_PATH = DEFAULT_PAD_PATH.with_name("pad_paper.png")
FIDUCIAL_PAD_PATH = DEFAULT_PAD_PATH.with_name("pad_fiducial.png")
PHOTO_PAD_PATH = DEFAULT_PAD_PATH.with_name("pad_photo.jpg")


MAX_PAD_FILE_BYTES = 64 * 1024 * 1024  # [B] larger files are refused before decoding
MAX_PAD_PIXELS = 100_000_000  # [px] from the file's header, before decoding (no image bombs)
MAX_PAD_SIDE_PX = 1024  # [px] larger pads are downscaled: more pixels add memory, not matches
MIN_PAD_SIDE_PX = 32  # [px] too few pixels for features
MIN_PAD_CONTRAST = 2.0  # [grey levels] standard deviation below which a pad is blank


def _header_size_px(path: Path) -> tuple[int, int] | None:
    """(width, height) from the image file's header without decoding it; None if unknown."""
    try:
        with Image.open(path) as im:
            return int(im.size[0]), int(im.size[1])
    except Image.DecompressionBombError as exc:
        raise ValueError(f"pad image {str(path)!r}: {exc}") from None
    except (OSError, ValueError):  # not a format Pillow knows: OpenCV may still read it
        return None


def load_pad(path: str | Path = DEFAULT_PAD_PATH) -> np.ndarray:
    """Read a pad image (BGR uint8, shape (H, W, 3)), downscaled to at most MAX_PAD_SIDE_PX.

    The file's size and its header's pixel count are checked before anything is decoded, so
    memory stays bounded (an 8000x8000 image decodes once, ~0.4 GB, then is downscaled).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if it is too large, cannot be decoded, is smaller than MIN_PAD_SIDE_PX or is
            blank (nothing to match); the message says which.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pad image {str(path)!r} not found")
    name = repr(str(path))
    size_b = path.stat().st_size
    if size_b > MAX_PAD_FILE_BYTES:
        raise ValueError(f"pad image {name} is {size_b / 2**20:.0f} MiB; at most "
                         f"{MAX_PAD_FILE_BYTES // 2**20} MiB")
    dims = _header_size_px(path)
    if dims is not None and dims[0] * dims[1] > MAX_PAD_PIXELS:
        raise ValueError(f"pad image {name} is {dims[0]}x{dims[1]} px; at most "
                         f"{MAX_PAD_PIXELS // 1_000_000} megapixels (it is downscaled to "
                         f"{MAX_PAD_SIDE_PX} px anyway)")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"pad image {name} could not be decoded as an image")
    h, w = image.shape[:2]
    if min(h, w) < MIN_PAD_SIDE_PX:
        raise ValueError(f"pad image {name} is {w}x{h} px; at least {MIN_PAD_SIDE_PX} px a side")
    if max(h, w) > MAX_PAD_SIDE_PX:
        scale = MAX_PAD_SIDE_PX / max(h, w)
        image = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))),
                           interpolation=cv2.INTER_AREA)
    if float(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).std()) < MIN_PAD_CONTRAST:
        raise ValueError(f"pad image {name} is blank (uniform): it has nothing to match; use "
                         "an image with texture")
    return image
