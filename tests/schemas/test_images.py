"""The one Image decoder: encodings, row padding, colour order, and what it refuses."""

from types import SimpleNamespace

import numpy as np
import pytest

from lbds.schemas.errors import RecordingError
from lbds.schemas.images import grey, image_array


def _message(pixels: np.ndarray, encoding: str, padding: int = 0) -> SimpleNamespace:
    height, width = pixels.shape[:2]
    rows = pixels.reshape(height, -1)
    padded = np.concatenate([rows, np.full((height, padding), 255, np.uint8)], axis=1)
    return SimpleNamespace(
        height=height, width=width, step=padded.shape[1], encoding=encoding, data=padded.tobytes()
    )


def test_grey_rows_are_unpadded() -> None:
    pixels = np.arange(5 * 7, dtype=np.uint8).reshape(5, 7)
    for encoding in ("mono8", "8UC1"):
        np.testing.assert_array_equal(image_array(_message(pixels, encoding, padding=3)), pixels)


def test_colour_comes_back_rgb_whatever_the_order_and_padding() -> None:
    rgb = np.random.default_rng(1).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    np.testing.assert_array_equal(image_array(_message(rgb, "rgb8", padding=2)), rgb)
    np.testing.assert_array_equal(image_array(_message(rgb[..., ::-1], "bgr8", padding=5)), rgb)
    rgba = np.concatenate([rgb, np.full((4, 6, 1), 9, np.uint8)], axis=2)
    np.testing.assert_array_equal(image_array(_message(rgba, "rgba8", padding=4)), rgb)
    bgra = np.concatenate([rgb[..., ::-1], np.full((4, 6, 1), 9, np.uint8)], axis=2)
    np.testing.assert_array_equal(image_array(_message(bgra, "bgra8")), rgb)


def test_grey_of_rgb_weighs_green_most() -> None:
    rgb = np.zeros((1, 3, 3), np.uint8)
    rgb[0, 0, 0] = rgb[0, 1, 1] = rgb[0, 2, 2] = 200
    red, green, blue = grey(rgb)[0]
    assert green > red > blue  # BT.601: 0.587 G, 0.299 R, 0.114 B (a swap of R and B shows)
    assert grey(grey(rgb)) is not None and grey(rgb).shape == (1, 3)


def test_unknown_encodings_and_short_data_are_refused() -> None:
    pixels = np.zeros((2, 2), np.uint8)
    with pytest.raises(RecordingError, match="encoding 'yuv422' is not supported"):
        image_array(_message(pixels, "yuv422"))
    short = _message(pixels, "mono8")
    short.data = short.data[:-1]
    with pytest.raises(RecordingError, match="holds 3 bytes"):
        image_array(short)
