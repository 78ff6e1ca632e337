"""Rendering through a real camera: lens distortion and rolling shutter, pixel by pixel.

A distorted camera does not image the plane by one homography, but each pixel still sees the plane
along one ray: ``Camera.unproject`` gives it (pixel centres at integer coordinates), and the
sub-pose's homography maps that ray to texture coordinates. So a frame is rendered with
``cv2.remap`` on maps computed per sub-pose: the pixels' undistorted normalised coordinates
``(x / z, y / z)`` (computed once per camera) through the sub-pose's normalised-to-texture
homography (``cv2.perspectiveTransform``).

A rolling shutter exposes row ``y`` from ``t0 + y · line_delay_s``; the caller gives every band of
rows its own sub-poses (:func:`lbds.acquire.virtual_rig.camera.exposure_row_poses` chooses bands
thin enough that the rows in one band move less than 0.1 px apart).

The image is cut into tiles (at most :data:`TILE_ROWS` × :data:`TILE_COLS` pixels, inside one band),
and each tile of each sub-pose samples its own pyramid level: the texel footprint is measured at
the tile's centre and corners through the lens's Jacobian (a fisheye compresses the image edges,
so they take a coarser level than the centre), with the rule of
:func:`lbds.acquire.virtual_rig.imaging.pyramid_level`.
"""

# The thesis's and OpenCV's notation: K, R and the homographies are matrices.
# ruff: noqa: N803, N806

import itertools
import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.acquire.virtual_rig import imaging
from lbds.acquire.virtual_rig.scenes import PlanarScene
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import MIN_DEPTH_M, Camera
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

#: Largest tile, pixels: level choice and visibility are decided per tile and sub-pose.
TILE_ROWS = 120
TILE_COLS = 320
#: Texels added around a level's window (the tiles' curved outlines bulge between probes).
_WINDOW_MARGIN = 8
#: Probe points of a tile (fractions of its width and height): centre, corners, edge middles.
_PROBES = np.array(
    [[0.5, 0.5], [0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0], [0.5, 1], [0, 0.5], [1, 0.5]]
)


@dataclass(frozen=True)
class _Tile:
    """One tile: rows r0:r1, columns c0:c1, in band ``band``; probe geometry."""

    r0: int
    r1: int
    c0: int
    c1: int
    band: int
    normalised: NDArray[np.float32]  # (h * w, 1, 2) contiguous, for perspectiveTransform
    invalid: NDArray[np.bool_] | None  # (h, w) rays at or behind 90° of the axis, if any
    probes_q: FloatArray  # (9, 3) homogeneous normalised coordinates of the probe pixels
    probe_jacobians: FloatArray  # (9, 2, 2) d(normalised) / d(pixel) at the probes


class RayGrid:
    """Every pixel's undistorted normalised coordinates, cut into tiles (one per camera).

    Args:
        camera: the camera (its ``image_size`` is required).
        row_edges: (N + 1,) band edges (rows), from 0 to the height.
    """

    def __init__(self, camera: Camera, row_edges: ArrayLike) -> None:
        if camera.image_size is None:
            raise InputError("the camera needs an image_size to be rendered")
        width, height = camera.image_size
        self.camera = camera
        self.image_size = (width, height)
        edges = np.asarray(row_edges, dtype=np.int64)
        if edges[0] != 0 or edges[-1] != height or np.any(np.diff(edges) <= 0):
            raise InputError(f"row_edges must rise from 0 to {height}, got {edges.tolist()}")
        self.row_edges = edges
        normalised, valid = _pixel_rays(camera)
        self.tiles: list[_Tile] = []
        for band, (b0, b1) in enumerate(itertools.pairwise(edges)):
            n_rows = -(-(int(b1) - int(b0)) // TILE_ROWS)
            row_cuts = np.linspace(b0, b1, n_rows + 1).round().astype(int)
            n_cols = -(-width // TILE_COLS)
            col_cuts = np.linspace(0, width, n_cols + 1).round().astype(int)
            for r0, r1 in itertools.pairwise(row_cuts):
                for c0, c1 in itertools.pairwise(col_cuts):
                    self.tiles.append(_tile(normalised, valid, band, r0, r1, c0, c1))


def _tile(
    normalised: FloatArray,
    valid: NDArray[np.bool_],
    band: int,
    r0: int,
    r1: int,
    c0: int,
    c1: int,
) -> _Tile:
    """A tile of the frame's normalised coordinates (H, W, 2), with its probes' geometry.

    The probes' Jacobians d(normalised) / d(pixel) are central differences of neighbouring
    pixels (one-sided at the frame's border).
    """
    height, width = valid.shape
    block = normalised[r0:r1, c0:c1]
    invalid = ~valid[r0:r1, c0:c1]
    xs = np.round(c0 + _PROBES[:, 0] * (c1 - 1 - c0)).astype(int)
    ys = np.round(r0 + _PROBES[:, 1] * (r1 - 1 - r0)).astype(int)
    x_lo, x_hi = np.maximum(xs - 1, 0), np.minimum(xs + 1, width - 1)
    y_lo, y_hi = np.maximum(ys - 1, 0), np.minimum(ys + 1, height - 1)
    d_dx = (normalised[ys, x_hi] - normalised[ys, x_lo]) / (x_hi - x_lo)[:, None]
    d_dy = (normalised[y_hi, xs] - normalised[y_lo, xs]) / (y_hi - y_lo)[:, None]
    q = normalised[ys, xs]
    return _Tile(
        r0=r0,
        r1=r1,
        c0=c0,
        c1=c1,
        band=band,
        normalised=np.ascontiguousarray(block, dtype=np.float32).reshape(-1, 1, 2),
        invalid=invalid if invalid.any() else None,
        probes_q=np.column_stack([q, np.ones(len(q))]),
        probe_jacobians=np.stack([d_dx, d_dy], axis=-1),  # (9, 2 [q x, q y], 2 [d/dx, d/dy])
    )


def _normalised(camera: Camera, pixels: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """(..., 2) ``(x / z, y / z)`` of the pixels' rays and (...) whether the ray looks forward."""
    rays = camera.unproject(pixels)
    valid = rays[..., 2] > MIN_DEPTH_M
    with np.errstate(divide="ignore", invalid="ignore"):
        q = rays[..., :2] / np.where(valid, rays[..., 2], 1.0)[..., None]
    return np.where(valid[..., None], q, 0.0), valid


def _camera_key(camera: Camera) -> tuple[object, ...]:
    return (
        camera.camera_matrix.tobytes(),
        camera.distortion.tobytes(),
        camera.lens_model,
        camera.image_size,
    )


_RAYS: dict[tuple[object, ...], tuple[FloatArray, NDArray[np.bool_]]] = {}
_GRIDS: dict[tuple[object, ...], RayGrid] = {}
_CACHE_SIZE = 8


def _pixel_rays(camera: Camera) -> tuple[FloatArray, NDArray[np.bool_]]:
    """(H, W, 2) normalised coordinates of every pixel and (H, W) forward rays, cached per
    camera (unprojecting a frame through a lens takes about a second)."""
    key = _camera_key(camera)
    if key not in _RAYS:
        if len(_RAYS) >= 2:
            _RAYS.pop(next(iter(_RAYS)))
        if camera.image_size is None:
            raise InputError("the camera needs an image_size to be rendered")
        width, height = camera.image_size
        xs, ys = np.meshgrid(
            np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)
        )
        _RAYS[key] = _normalised(camera, np.stack([xs, ys], axis=-1))
    return _RAYS[key]


def ray_grid(camera: Camera, row_edges: ArrayLike) -> RayGrid:
    """The :class:`RayGrid` of a camera and bands, cached."""
    edges = np.asarray(row_edges, dtype=np.int64)
    key = (*_camera_key(camera), edges.tobytes())
    if key not in _GRIDS:
        if len(_GRIDS) >= _CACHE_SIZE:
            _GRIDS.pop(next(iter(_GRIDS)))
        _GRIDS[key] = RayGrid(camera, edges)
    return _GRIDS[key]


def render_bands(
    scene: PlanarScene,
    camera: Camera,
    poses_R: ArrayLike,
    poses_p: ArrayLike,
    row_edges: ArrayLike,
    *,
    out: imaging.Image | None = None,
) -> imaging.Image:
    """Irradiance over an exposure through a lens: each band of rows with its own sub-poses.

    Args:
        scene: the textured plane.
        camera: the camera (``image_size`` set); its lens maps pixels to rays.
        poses_R: (S, N, 3, 3) camera-to-world rotations, sub-pose s of band n.
        poses_p: (S, N, 3) camera centres, world metres.
        row_edges: (N + 1,) the bands' first rows, then the height.
        out: optional (height, width) float32 buffer (overwritten).

    Returns:
        (height, width) float32: the mean over the S sub-poses, black where a ray misses the plane.
    """
    Rs = np.asarray(poses_R, dtype=np.float64)
    ps = np.asarray(poses_p, dtype=np.float64)
    grid = ray_grid(camera, row_edges)
    n_bands = len(grid.row_edges) - 1
    if Rs.ndim != 4 or Rs.shape[1:] != (n_bands, 3, 3) or ps.shape != (*Rs.shape[:2], 3):
        raise InputError(
            f"need poses (S, {n_bands}, 3, 3) and (S, {n_bands}, 3), got {Rs.shape}, {ps.shape}"
        )
    width, height = grid.image_size
    if out is None:
        out = np.zeros((height, width), dtype=np.float32)
    elif out.shape != (height, width) or out.dtype != np.float32:
        raise InputError(f"out must be float32 of shape {(height, width)}")
    else:
        out.fill(0.0)
    n_sub = Rs.shape[0]
    # Level-0 texture from normalised coordinates, per sub-pose and band.
    ray_from_texture = imaging.texture_homographies(
        np.eye(3), Rs.reshape(-1, 3, 3), ps.reshape(-1, 3), scene, 0
    )
    texture_from_ray = np.linalg.inv(ray_from_texture).reshape(n_sub, n_bands, 3, 3)
    tiles = grid.tiles
    bands = np.array([t.band for t in tiles])
    T = texture_from_ray[:, bands]  # (S, n_tiles, 3, 3)
    probes_q = np.stack([t.probes_q for t in tiles])  # (n_tiles, 9, 3)
    jac_q = np.stack([t.probe_jacobians for t in tiles])  # (n_tiles, 9, 2, 2)
    levels, in_front = _tile_levels(T, probes_q, jac_q, len(scene.pyramid))
    whole: NDArray[np.bool_] = np.all(in_front, axis=2)  # (S, n_tiles)
    seen: NDArray[np.bool_] = np.any(in_front, axis=2)
    sources = _sources(scene, T, probes_q, levels, whole)
    pinhole_from_tile = None
    if camera.lens_model == "pinhole":  # normalised = K⁻¹ (pixel + tile origin)
        K_inv = np.linalg.inv(camera.camera_matrix)
        offsets = np.array([[[1.0, 0, t.c0], [0, 1.0, t.r0], [0, 0, 1.0]] for t in tiles])
        pinhole_from_tile = K_inv[None] @ offsets
    for s in range(n_sub):
        for k, tile in enumerate(tiles):
            if not seen[s, k]:
                continue
            level = int(levels[s, k])
            if whole[s, k]:
                source = sources[level]
            else:
                source = imaging.WarpSource(
                    scene.pyramid[level], 0, 0, imaging.wrap_or_black(scene)
                )
            A = np.diag([0.5**level, 0.5**level, 1.0]) @ T[s, k]
            A[:2] -= np.outer([source.col0, source.row0], A[2])
            if pinhole_from_tile is not None:  # no lens: a homography of the tile's pixels
                _warp_tile(out, tile, source, A @ pinhole_from_tile[k], partial=not whole[s, k])
            else:
                _add_tile(out, tile, source, A, partial=not whole[s, k])
    out *= np.float32(1.0 / n_sub)
    return out


def _add_tile(
    out: imaging.Image, tile: _Tile, source: "imaging.WarpSource", A: FloatArray, *, partial: bool
) -> None:
    """Remap one tile of one sub-pose and add it to ``out``."""
    shape = (tile.r1 - tile.r0, tile.c1 - tile.c0)
    maps = cv2.perspectiveTransform(tile.normalised, A).reshape(*shape, 2)
    warped = cv2.remap(
        source.texture,
        maps,
        None,
        interpolation=cv2.INTER_LINEAR,
        borderMode=source.border,
        borderValue=0.0,
    )
    if partial:  # zero the rays that meet the plane behind the camera or not at all
        q = tile.normalised.reshape(*shape, 2)
        w = A[2, 0] * q[..., 0] + A[2, 1] * q[..., 1] + A[2, 2]
        warped[w <= 0.0] = 0.0
    if tile.invalid is not None:
        warped[tile.invalid] = 0.0
    out[tile.r0 : tile.r1, tile.c0 : tile.c1] += warped


def _warp_tile(
    out: imaging.Image, tile: _Tile, source: "imaging.WarpSource", A: FloatArray, *, partial: bool
) -> None:
    """One tile of one sub-pose of a lens-free camera: warp by the homography ``A`` (texture
    from tile pixel) and add it to ``out``."""
    shape = (tile.r1 - tile.r0, tile.c1 - tile.c0)
    warped = cv2.warpPerspective(
        source.texture,
        A,
        (shape[1], shape[0]),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=source.border,
        borderValue=0.0,
    )
    if partial:
        rows, cols = np.arange(shape[0]), np.arange(shape[1])
        w = (A[2, 0] * cols)[None, :] + (A[2, 1] * rows + A[2, 2])[:, None]
        warped[w <= 0.0] = 0.0
    out[tile.r0 : tile.r1, tile.c0 : tile.c1] += warped


def _tile_levels(
    T: FloatArray, probes_q: FloatArray, jac_q: FloatArray, n_levels: int
) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """Pyramid level per sub-pose and tile, and which probes see the plane in front.

    The texels per pixel at a probe are ``sqrt |det(d texel / d q · d q / d pixel)|``; the level
    is that of :func:`imaging.pyramid_level` for the median over the tile's probes in front.

    Args:
        T: (S, n, 3, 3) level-0 texture from normalised coordinates.
        probes_q: (n, 9, 3); jac_q: (n, 9, 2, 2).

    Returns:
        (S, n) levels; (S, n, 9) probes in front.
    """
    mapped = np.einsum("snij,npj->snpi", T, probes_q)  # (S, n, 9, 3)
    w = mapped[..., 2]
    in_front = w > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        texels = mapped[..., :2] / w[..., None]
        A = T[:, :, None, :2, :2]
        b = T[:, :, None, 2, :2]
        d_texel_d_q = (A - texels[..., :, None] * b[..., None, :]) / w[..., None, None]
        jacobians = d_texel_d_q @ jac_q[None]
        texels_per_pixel = np.sqrt(np.abs(np.linalg.det(jacobians)))
    texels_per_pixel[~in_front] = np.nan
    levels = np.zeros(T.shape[:2], dtype=np.intp)
    seen = in_front.any(axis=2)
    if np.any(seen):
        median = np.nanmedian(texels_per_pixel[seen], axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            raw = np.floor(np.log2(median) + imaging.LEVEL_TOLERANCE)
        levels[seen] = np.clip(np.nan_to_num(raw, nan=0.0, posinf=0.0, neginf=0.0), 0, n_levels - 1)
    return levels, in_front


def _sources(
    scene: PlanarScene,
    T: FloatArray,
    probes_q: FloatArray,
    levels: NDArray[np.intp],
    whole: NDArray[np.bool_],
) -> dict[int, "imaging.WarpSource"]:
    """Per level, the texture (or unrolled window of a tiled one) its whole tiles sample."""
    sources = {}
    for level in np.unique(levels[whole]):
        chosen = whole & (levels == level)
        mapped = np.einsum("kij,kpj->kpi", T[chosen], probes_q[np.nonzero(chosen)[1]])
        texels = (mapped[..., :2] / mapped[..., 2:]).reshape(-1, 2) * 0.5 ** float(level)
        span = np.ptp(texels, axis=0).max() if len(texels) else 0.0
        margin = _WINDOW_MARGIN + int(np.ceil(0.02 * span))
        sources[int(level)] = imaging.warp_source_for_texels(
            scene, int(level), texels, margin=margin
        )
    return sources
