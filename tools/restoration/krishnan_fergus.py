"""Krishnan & Fergus (NIPS 2009) non-blind deconvolution with a hyper-Laplacian prior.

"Fast image deconvolution using hyper-Laplacian priors": half-quadratic splitting with the beta
continuation, the w-subproblem solved exactly (tabulated per beta, as in the authors' code).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.boundary import extend_frame
from lbds.tools.restoration.fft import RFFT2, crop, fft_shape, psf_to_otf
from lbds.tools.restoration.inputs import Boundary, as_float_image, per_channel, prepare_psf

__all__ = [
    "MIN_PAD",
    "check_parameters",
    "gradient_power",
    "half_quadratic",
    "hyper_laplacian_shrinkage",
    "krishnan_fergus",
]

#: Padding of every axis (px): the gradient prior couples both, even for a one-row PSF.
MIN_PAD = 16


def hyper_laplacian_shrinkage(
    v: npt.NDArray[np.float64], alpha: float, beta: float, iterations: int = 60
) -> npt.NDArray[np.float64]:
    """Exact minimiser of ``|w|^alpha + beta/2 (w - v)^2`` for ``v >= 0``, ``0 < alpha < 1``.

    For ``v > 0`` the minimiser is 0 or the largest root in ``(0, v)`` of
    ``g(w) = alpha w^(alpha-1) + beta (w - v)`` (for alpha = 1/2 the cubic
    ``w^3 - 2v w^2 + v^2 w - 1/(4 beta^2) = 0``, for alpha = 2/3 the quartic
    ``w^4 - 3v w^3 + 3v^2 w^2 - v^3 w + 8/(27 beta^3) = 0`` of Krishnan & Fergus). ``g`` is
    convex on ``w > 0``, so Newton's method started at ``w = v`` decreases monotonically to that
    root when it exists; it fails (slope <= 0 or w <= 0) when it does not.
    """
    w = v.astype(np.float64, copy=True)
    ok = v > 0
    for _ in range(iterations):
        wc = np.where(ok, w, 1.0)
        g = alpha * wc ** (alpha - 1) + beta * (wc - v)
        dg = alpha * (alpha - 1) * wc ** (alpha - 2) + beta
        ok &= dg > 0
        w = np.where(ok, wc - g / np.where(ok, dg, 1.0), 0.0)
        ok &= w > 0
    w = np.where(ok, w, 0.0)
    cost_w = np.abs(w) ** alpha + 0.5 * beta * (w - v) ** 2
    cost_0 = 0.5 * beta * v**2
    return np.where(ok & (cost_w < cost_0), w, 0.0)


@functools.lru_cache(maxsize=64)
def _shrinkage_table(alpha: float, beta: float, vmax: float, n: int = 16384) -> AnyFloatArray:
    """Exact w-subproblem solutions at ``n`` points of ``[0, vmax]`` plus one guard entry."""
    table = hyper_laplacian_shrinkage(np.linspace(0.0, vmax, n), alpha, beta)
    table = np.append(table, table[-1])
    table.setflags(write=False)
    return table


class _ShrinkageTable:
    """Lookup table of the w-subproblem for one (alpha, beta), as in Krishnan & Fergus' code.

    ``n`` exact solutions on a uniform grid of ``|v|`` in ``[0, vmax]``, linearly interpolated;
    magnitudes beyond ``vmax`` are solved directly.
    """

    def __init__(self, alpha: float, beta: float, vmax: float, dtype: npt.DTypeLike) -> None:
        self.alpha = alpha
        self.beta = beta
        table64 = _shrinkage_table(alpha, beta, vmax)
        n = len(table64) - 1
        self.scale = (n - 1) / vmax
        self.table = table64.astype(dtype)
        self.slope = np.diff(table64).astype(dtype)

    def __call__(self, v: AnyFloatArray) -> AnyFloatArray:
        mag = np.abs(v)
        pos = mag * self.scale
        idx = pos.astype(np.intp)
        big = idx >= len(self.slope) - 1
        np.minimum(idx, len(self.slope) - 1, out=idx)
        pos -= idx.astype(v.dtype)
        w = self.table[idx]
        w += pos * self.slope[idx]
        if np.any(big):
            w[big] = hyper_laplacian_shrinkage(
                mag[big].astype(np.float64), self.alpha, self.beta
            ).astype(v.dtype)
        return np.copysign(w, v)


def _shrink(
    v: AnyFloatArray, alpha: float, beta: float, table: _ShrinkageTable | None
) -> AnyFloatArray:
    if alpha == 1.0:
        t = v.dtype.type(1.0 / beta)
        return np.sign(v) * np.maximum(np.abs(v) - t, 0)
    assert table is not None
    return table(v)


def check_parameters(
    lam: float, alpha: float, beta0: float, beta_rate: float, beta_max: float, inner: int
) -> list[float]:
    """The beta continuation ``beta0, beta0 · beta_rate, …`` below ``beta_max``, after checking
    :func:`krishnan_fergus`'s parameters.

    Raises:
        InputError: a parameter out of its range.
    """
    if not (0 < alpha <= 1):
        raise InputError(f"alpha must be in (0, 1], got {alpha}")
    if not (math.isfinite(lam) and lam > 0):
        raise InputError(f"lam must be finite and > 0, got {lam}")
    if not (beta0 > 0 and beta_rate > 1 and beta_max > 0):
        raise InputError(
            f"need beta0 > 0, beta_rate > 1, beta_max > 0; got {beta0}, {beta_rate}, {beta_max}"
        )
    if inner < 1:
        raise InputError(f"inner_iterations must be >= 1, got {inner}")
    betas: list[float] = []
    beta = beta0
    while beta < beta_max:
        betas.append(beta)
        beta *= beta_rate
    return betas


def gradient_power(shape: tuple[int, int], dtype: npt.DTypeLike) -> AnyFloatArray:
    """``|D_x|^2 + |D_y|^2`` of the circular forward differences on the ``rfft2`` grid."""
    ny, nx = shape
    wy = 2 * np.pi * np.fft.fftfreq(ny)[:, None]
    wx = 2 * np.pi * np.fft.rfftfreq(nx)[None, :]
    out: AnyFloatArray = ((2 - 2 * np.cos(wx)) + (2 - 2 * np.cos(wy))).astype(dtype)
    return out


def half_quadratic(
    x: AnyFloatArray,
    solve: Callable[[AnyFloatArray, float], AnyFloatArray],
    *,
    lam: float,
    alpha: float,
    betas: list[float],
    inner_iterations: int,
) -> AnyFloatArray:
    """Krishnan & Fergus' alternation from the estimate ``x`` (the padded frame, periodic).

    Per beta and inner iteration: the w-subproblem on ``x``'s circular forward differences,
    then ``x = solve(Dᵀ w, beta / lam)``, the x-subproblem (the Fourier-domain solve of
    :func:`krishnan_fergus`, or the spatially varying one cell by cell).
    """
    dtype = x.dtype
    gx = np.empty_like(x)
    gy = np.empty_like(x)
    div = np.empty_like(x)
    # table range: a power of two above twice the frame's range (so tables are reused)
    vmax = float(2.0 ** math.ceil(math.log2(max(1.0, 2.0 * float(np.max(np.abs(x)))))))
    for beta_i in betas:
        table = None if alpha == 1.0 else _ShrinkageTable(alpha, beta_i, vmax, dtype)
        for _ in range(inner_iterations):
            # forward differences (circular)
            np.subtract(x[:, 1:], x[:, :-1], out=gx[:, :-1])
            np.subtract(x[:, 0], x[:, -1], out=gx[:, -1])
            np.subtract(x[1:, :], x[:-1, :], out=gy[:-1, :])
            np.subtract(x[0, :], x[-1, :], out=gy[-1, :])
            w_x = _shrink(gx, alpha, beta_i, table)
            w_y = _shrink(gy, alpha, beta_i, table)
            # adjoint of the forward differences: D^T w = w[i-1] - w[i]
            np.subtract(w_x[:, -1], w_x[:, 0], out=div[:, 0])
            np.subtract(w_x[:, :-1], w_x[:, 1:], out=div[:, 1:])
            div[0, :] += w_y[-1, :] - w_y[0, :]
            div[1:, :] += w_y[:-1, :] - w_y[1:, :]
            x = solve(div, beta_i / lam)
    return x


def krishnan_fergus(
    blurred: npt.NDArray[Any],
    psf: npt.NDArray[Any],
    *,
    lam: float = 2000.0,
    alpha: float = 2.0 / 3.0,
    beta0: float = 1.0,
    beta_rate: float = 2.0 * math.sqrt(2.0),
    beta_max: float = 256.0,
    inner_iterations: int = 1,
    boundary: Boundary = "pad",
) -> AnyFloatArray:
    """Krishnan & Fergus (2009) non-blind deconvolution with a hyper-Laplacian gradient prior.

    Minimises ``lam/2 ||h ⊗ x - g||^2 + sum |∇x|^alpha`` by half-quadratic splitting: auxiliary
    gradients ``w`` with penalty ``beta/2 ||w - ∇x||^2``, ``beta`` from ``beta0`` multiplied by
    ``beta_rate`` while ``beta < beta_max`` (the paper's 1, ×2√2, up to 256: six outer
    iterations). ``∇`` is the pair of circular forward differences ``[1, -1]`` along x and y.

    * w-subproblem: per pixel ``min_w |w|^alpha + beta/2 (w - v)^2``; alpha = 1 is soft
      thresholding; for 0 < alpha < 1 (1/2 and 2/3 in the paper) a lookup table per beta, as in
      the authors' code, whose entries are the exact roots (the cubic for 1/2, the quartic for
      2/3, found by Newton's method; values beyond the table are solved directly).
    * x-subproblem: ``X = (conj(H) G + (beta/lam) Σ conj(D_i) W_i) / (|H|^2 + (beta/lam) Σ|D_i|^2)``
      in the Fourier domain.

    Args:
        blurred: ``(H, W)`` or ``(H, W, C)`` blurred image in ``[0, 1]``.
        psf: ``(kh, kw)`` PSF.
        lam: data-term weight ``lambda`` (the paper uses 2000 for ``[0, 1]`` images with ~1%
            noise; larger = sharper and noisier).
        alpha: prior exponent, 0 < alpha <= 1 (2/3 natural images, 1/2 sparser).
        beta0, beta_rate, beta_max: the beta continuation.
        inner_iterations: alternations per beta value (the paper uses 1).
        boundary: ``"pad"``, ``"reflect"`` or ``"periodic"`` (package docstring).

    Returns:
        Restored image, same shape and float dtype as ``blurred`` after conversion.
    """
    betas = check_parameters(lam, alpha, beta0, beta_rate, beta_max, inner_iterations)
    img = as_float_image(blurred)
    dtype = img.dtype
    k = prepare_psf(psf, dtype)
    # the gradient prior couples every axis, so pad both even for a 1-row PSF
    shape = fft_shape(img.shape[:2], k.shape, boundary, min_pad=MIN_PAD)
    otf = psf_to_otf(k.values, shape, center=k.center)
    grad_power = gradient_power(shape, dtype)
    otf_power = (otf.real**2 + otf.imag**2).astype(dtype)

    def one(ch: AnyFloatArray) -> AnyFloatArray:
        g = extend_frame(ch, k, shape, boundary)
        fft = RFFT2(shape, g.dtype)
        numer_data = np.conj(otf) * fft.forward(g)

        def solve(div: AnyFloatArray, gamma: float) -> AnyFloatArray:
            spec = fft.forward(div)
            spec *= dtype.type(gamma)
            spec += numer_data
            spec /= otf_power + dtype.type(gamma) * grad_power
            return fft.inverse(spec)

        x = half_quadratic(
            g.copy(), solve, lam=lam, alpha=alpha, betas=betas, inner_iterations=inner_iterations
        )
        return crop(x, ch.shape, ch.dtype)

    return per_channel(one, img)
