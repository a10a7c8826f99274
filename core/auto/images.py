"""The image interface of the automatic matchers, and an in-memory implementation.

The matchers read two things from a photo: a *reduced level* (level ``k`` is the photo
reduced by ``2**k`` with a box filter; a level-``k`` pixel ``(c, r)`` covers level-0
``[c 2^k, (c+1) 2^k) x [r 2^k, (r+1) 2^k)``, so level-0 coordinates are level-``k``
coordinates times ``2**k``) and *full-resolution windows*. That is the interface of
``app.image_pyramid.ImagePyramid`` (``level_size``, ``region``, ``read_full_resolution``),
which the command line and the GUI pass; :class:`ArrayImage` offers the same over a numpy
array (tests, synthetic photos). Pixel convention of ``core.model``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np


class ImageSource(Protocol):
    def level_size(self, level: int) -> tuple[int, int]: ...

    def region(self, level: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray: ...

    def read_full_resolution(self, x0: int, y0: int, x1: int, y1: int, gray: bool = True) -> np.ndarray: ...


def _grey(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim == 3:
        a = a[..., :3] @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    return a.astype(np.float32, copy=False)


def reduce2(a: np.ndarray) -> np.ndarray:
    """The 2 x 2 box mean (a trailing odd row or column averages what it has), as the pyramid does."""
    h, w = a.shape[:2]
    h2, w2 = h // 2, w // 2
    out = a[:2 * h2, :2 * w2].reshape(h2, 2, w2, 2).mean(axis=(1, 3))
    if w % 2 or h % 2:
        full = np.empty(((h + 1) // 2, (w + 1) // 2), dtype=out.dtype)
        full[:h2, :w2] = out
        if w % 2:
            full[:h2, w2] = a[:2 * h2, -1].reshape(h2, 2).mean(axis=1)
        if h % 2:
            full[h2, :w2] = a[-1, :2 * w2].reshape(w2, 2).mean(axis=1)
        if w % 2 and h % 2:
            full[h2, w2] = a[-1, -1]
        out = full
    return out


class ArrayImage:
    """A photo held in memory as a grey array, with its reduced levels made on demand."""

    def __init__(self, array: np.ndarray, name: str = "image") -> None:
        self.name = name
        self._levels: dict[int, np.ndarray] = {0: _grey(array)}

    @classmethod
    def from_file(cls, path) -> "ArrayImage":
        """Decode an image file to grey (Pillow). Raises OSError naming the file."""
        from PIL import Image

        p = Path(path)
        try:
            with Image.open(p) as im:
                if im.size[0] * im.size[1] > 1_000_000_000:
                    raise OSError(f"{p}: {im.size[0]} x {im.size[1]} px is larger than 1 Gpx")
                Image.MAX_IMAGE_PIXELS = max(Image.MAX_IMAGE_PIXELS or 0, 1_000_000_000)
                arr = np.asarray(im.convert("L"))
        except (OSError, ValueError) as exc:
            raise OSError(f"cannot read image {p}: {exc}") from exc
        return cls(arr, p.name)

    def level(self, k: int) -> np.ndarray:
        if k not in self._levels:
            self._levels[k] = reduce2(self.level(k - 1))
        return self._levels[k]

    def level_size(self, level: int) -> tuple[int, int]:
        a = self.level(level)
        return a.shape[1], a.shape[0]

    def region(self, level: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        a = self.level(level)
        return a[max(0, y0):max(0, y1), max(0, x0):max(0, x1)]

    def read_full_resolution(self, x0: int, y0: int, x1: int, y1: int, gray: bool = True) -> np.ndarray:
        return self.region(0, x0, y0, x1, y1).astype(np.float64)


def level_grey(source: ImageSource, level: int) -> np.ndarray:
    """The whole reduced level ``level`` as a float32 grey array."""
    w, h = source.level_size(level)
    return _grey(source.region(level, 0, 0, w, h))


def window(source: ImageSource, x0: int, y0: int, x1: int, y1: int) -> tuple[np.ndarray, tuple[float, float]]:
    """A full-resolution window clipped to the image and the image coordinates of its top-left corner."""
    w, h = source.level_size(0)
    x0, y0 = max(0, int(x0)), max(0, int(y0))
    x1, y1 = min(w, int(x1)), min(h, int(y1))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0)), (float(x0), float(y0))
    return np.asarray(source.read_full_resolution(x0, y0, x1, y1), dtype=np.float64), (float(x0), float(y0))
