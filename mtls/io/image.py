"""Images (PNG frames and label images) read and written with Pillow.

:func:`write_image` writes 8-bit RGB or grey, or 16-bit grey label images, to a temporary name and renames
it when complete; :func:`read_image` gives the array back (RGB as (H, W, 3) uint8, grey and label images
as (H, W)), naming the file when it is not a readable image.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mtls.errors import DataFormatError
from mtls.io._files import atomic_path

__all__ = ["write_image", "read_image"]


def write_image(path: str | os.PathLike[str], image: np.ndarray, *, compress_level: int = 6) -> Path:
    """Write an (H, W, 3) uint8, (H, W) uint8 or (H, W) uint16 array as PNG (Pillow's zlib ``compress_level``, 0-9:
    the same pixels whatever the level; 1 writes a noisy camera frame about twice as fast as 6, 14 % larger)."""
    from PIL import Image

    img = np.asarray(image)
    if not ((img.dtype == np.uint8 and (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)))
            or (img.dtype == np.uint16 and img.ndim == 2)):
        raise ValueError(f"expected uint8 (H, W) or (H, W, 3), or uint16 (H, W); got {img.dtype} {img.shape}")
    out = Path(path)
    with atomic_path(out) as tmp:
        Image.fromarray(np.ascontiguousarray(img)).save(tmp, format="PNG", compress_level=compress_level)
    return out


def read_image(path: str | os.PathLike[str], *, rgb: bool = False) -> np.ndarray:
    """An image as an array: with ``rgb`` converted to (H, W, 3) uint8; otherwise as stored ((H, W) for grey
    and label images, (H, W, 3|4) for colour).

    Raises
    ------
    DataFormatError
        Naming the file when Pillow cannot read it.
    """
    from PIL import Image

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB") if rgb else im)
    except (OSError, ValueError) as exc:
        raise DataFormatError(f"not a readable image ({exc})", path=path) from None
