"""The spatially varying methods' global model (filter_flow, varying) on small images."""

from __future__ import annotations

import math

import numpy as np
import pytest
from skimage import data

from lbds.dataset.psf import linear_psf
from lbds.tools import restoration as d
from lbds.tools.metrics import psnr
from lbds.tools.restoration import filter_flow as ff
from lbds.tools.restoration.inputs import prepare_psf


@pytest.fixture(scope="module")
def sharp() -> np.ndarray:
    return (data.camera()[96:256, 64:288] / 255.0).astype(np.float32)  # (160, 224)


def _centers(shape: tuple[int, ...], gy: int, gx: int) -> np.ndarray:
    ys = (np.arange(gy) + 0.5) * shape[0] / gy
    xs = (np.arange(gx) + 0.5) * shape[1] / gx
    return np.stack(np.meshgrid(xs, ys), axis=-1)


def _circular(x: np.ndarray, k: ff.Psf, shape: tuple[int, int], adjoint: bool) -> np.ndarray:
    """``k ⊗ x`` (or ``k* ⋆ x``) on the periodic grid ``shape``, the plain way."""
    otf = np.fft.rfft2(
        np.roll(np.pad(k.values, [(0, shape[0] - k.shape[0]), (0, shape[1] - k.shape[1])]),
                (-k.center[0], -k.center[1]), axis=(0, 1))
    )  # fmt: skip
    return np.fft.irfft2(np.fft.rfft2(x) * (np.conj(otf) if adjoint else otf), s=shape)


@pytest.mark.parametrize("blend", [0.0, 0.3, 1.0])
def test_flow_is_the_sum_of_windowed_convolutions(blend: float) -> None:
    """``H f = Σ_r h_r ⊗ (w_r f)`` and ``Hᵀ r = Σ_r w_r (h_r* ⋆ r)`` computed term by term on
    the whole periodic frame equal the batched cell-by-cell operator (terms that wrap)."""
    rng = np.random.default_rng(3)
    shape, frame = (70, 90), (60, 84)
    centers = np.stack(np.meshgrid([14.0, 42.0, 70.0], [15.0, 45.0]), axis=-1)
    kernels = [prepare_psf(linear_psf(5 + 3 * i, 0.5 * i), np.float64) for i in range(6)]
    cells = ff.grid_cells(shape, frame, centers, (2, 3), blend, np.float64)
    flow = ff.Flow(shape, cells, kernels, np.float64)
    f, r = rng.random(shape), rng.random(shape)
    blur_ref, adjoint_ref = np.zeros(shape), np.zeros(shape)
    for cell, k in zip(cells, kernels, strict=True):
        w = np.zeros(shape)
        rows = np.arange(cell.rows[0], cell.rows[0] + cell.rows[1]) % shape[0]
        cols = np.arange(cell.cols[0], cell.cols[0] + cell.cols[1]) % shape[1]
        w[np.ix_(rows, cols)] = cell.window
        blur_ref += _circular(w * f, k, shape, adjoint=False)
        adjoint_ref += w * _circular(r, k, shape, adjoint=True)
    np.testing.assert_allclose(flow.blur(f, np.empty(shape)), blur_ref, atol=1e-12)
    np.testing.assert_allclose(flow.adjoint(r, np.empty(shape)), adjoint_ref, atol=1e-12)
    assert float(np.sum(blur_ref * r)) == pytest.approx(float(np.sum(f * adjoint_ref)))


def test_windows_and_regions_are_a_partition_of_unity() -> None:
    shape, frame = (50, 64), (40, 60)
    centers = np.stack(np.meshgrid([10.0, 30.0, 50.0], [10.0, 30.0]), axis=-1)
    x = np.random.default_rng(1).random(shape)
    for blend in (0.0, 0.5, 1.0):
        cells = ff.grid_cells(shape, frame, centers, (2, 3), blend, np.float64)
        total = np.zeros(shape)
        for cell in cells:
            rows = np.arange(cell.rows[0], cell.rows[0] + cell.rows[1]) % shape[0]
            cols = np.arange(cell.cols[0], cell.cols[0] + cell.cols[1]) % shape[1]
            total[np.ix_(rows, cols)] += cell.window
        np.testing.assert_allclose(total, 1.0, atol=1e-12)
        for margin in (0, 7, 40):  # 40: whole axes
            regions = ff.Regions(shape, cells, (margin, margin), np.float64)
            out = regions.blend(regions.spectra(x), np.empty(shape))
            np.testing.assert_allclose(out, x, atol=1e-12)
    with pytest.raises(ValueError, match="blend must be in"):
        ff.blend_windows(np.array([1.0, 3.0]), 5, 1.5)


def test_varying_with_one_kernel_everywhere_is_the_uniform_method(sharp: np.ndarray) -> None:
    k = linear_psf(9.0, 0.4)
    blurred = d.blur(sharp, k)
    grid = np.broadcast_to(k, (2, 3, *k.shape))
    centers = _centers(sharp.shape, 2, 3)
    np.testing.assert_allclose(
        d.richardson_lucy_varying(blurred, grid, centers, iterations=15),
        d.richardson_lucy(blurred, k, iterations=15),
        atol=1e-4,
    )
    other = d.blur(np.roll(sharp, 2, axis=1), k)
    np.testing.assert_allclose(
        d.multi_image_varying([blurred, other], [grid, grid], centers, mode="rl", iterations=10),
        d.multi_image([blurred, other], [k, k], mode="rl", iterations=10),
        atol=1e-4,
    )
    # the filters' regions are periodic on their own: exact once the margin holds their reach
    np.testing.assert_allclose(
        d.wiener_varying(blurred, grid, centers, nsr=1e-2, margin=100),
        d.wiener(blurred, k, nsr=1e-2),
        atol=5e-4,
    )
    np.testing.assert_allclose(
        d.krishnan_fergus_varying(blurred, grid, centers, margin=100),
        d.krishnan_fergus(blurred, k),
        atol=5e-3,
    )


def test_varying_methods_restore_two_kernels_as_the_tiles_do(sharp: np.ndarray) -> None:
    """A frame blurred left and right by different kernels, mixed across 32 px: every global
    model with the tiles' bilinear blend restores it within 1 dB of the independent tiles, and
    far better than the wrong kernel alone."""
    left, right = linear_psf(11, 0.0), linear_psf(11, math.pi / 2)
    x = np.arange(sharp.shape[1])
    mix = np.clip((x - 96) / 32, 0, 1)[None, :]
    blurred = ((1 - mix) * d.blur(sharp, left) + mix * d.blur(sharp, right)).astype(np.float32)
    grid = np.stack([left, right])[None]
    centers = np.array([[[56.0, 80.0], [168.0, 80.0]]])
    cases = {
        "wiener": {"nsr": 1e-2},
        "richardson_lucy": {"iterations": 20},
        "krishnan_fergus": {},
    }
    inner = (slice(16, -16), slice(16, -16))
    for name, params in cases.items():
        method = getattr(d, name)
        ours = d.spatially_varying(name, blurred, grid, centers, blend=1.0, **params)
        tiles = d.spatially_varying(lambda b, k, m=method, p=params: m(b, k, **p), blurred, grid,
                                    centers)  # fmt: skip
        wrong = method(blurred, left, **params)
        score = d_psnr(sharp[inner], ours[inner])
        assert score > d_psnr(sharp[inner], tiles[inner]) - 1.0, name
        assert score > d_psnr(sharp[inner], wrong[inner]) + 2.0, name
    with pytest.raises(ValueError, match="no tiles"):
        d.spatially_varying("richardson_lucy", blurred, grid, centers, overlap=4)


def d_psnr(sharp: np.ndarray, image: np.ndarray) -> float:
    return psnr(sharp, np.clip(image, 0.0, 1.0))
