"""Data shared by services: the project's default landing pad image.

The detector uses it as its template, the sim as the pad's texture; both take another image by
configuration (``padland up --pad PATH`` sets both). The image is made by
``python -m services.sim.padgen services/assets/pad.png``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

DEFAULT_PAD_PATH = Path(__file__).with_name("pad.png")


def load_pad(path: str | Path = DEFAULT_PAD_PATH) -> np.ndarray:
    """Read a pad image (BGR uint8, shape (H, W, 3)).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if it exists but OpenCV cannot decode it as an image.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pad image {str(path)!r} not found")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"pad image {str(path)!r} could not be decoded as an image")
    return image
