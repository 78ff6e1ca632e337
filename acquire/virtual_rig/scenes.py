"""Planar test targets of the virtual rig (thesis §4.2–4.4).

Every target of the thesis is a textured plane: the checkerboard glass plate and the posters of
pebble stone, prismatic objects and an office scene in front of the rail camera (§4.2, Fig. 4.4),
and the checkerboard placed in front of the walking robot (§4.4, Fig. 4.8). A plane seen by a
pinhole camera in any 6-D pose is an exact homography of its texture, which is what
:mod:`lbds.acquire.virtual_rig.imaging` renders.

Texture coordinates: texel ``(col, row)`` of pyramid level 0 has its centre at the world point
``origin_w + texel_m * (col * axis_u_w + row * axis_v_w)``; plane metres ``(u, v)`` are measured
from the same origin along the same axes, so ``(u, v) = texel_m * (col, row)``. Seen from the
front (from the side ``normal_w`` points to), ``axis_u_w`` runs right and ``axis_v_w`` down, so a
camera looking along ``-normal_w`` with its ``up`` along ``up_w`` sees the texture upright and not
mirrored.

Radiance is linear in ``[0, 1]`` (the camera is mono8 and linear); photographs are decoded from
sRGB. Nothing is downloaded: photographs are the images shipped inside the scikit-image wheel.
"""

import logging
import math
from dataclasses import dataclass, field
from typing import Literal, TypedDict, get_args

import cv2
import numpy as np
import skimage.data
from numpy.typing import ArrayLike, NDArray

from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

Texture = NDArray[np.float32]
SceneName = Literal["checkerboard", "pebble", "prismatic", "office"]

#: The scene names of the thesis's rail data set (§4.2, Table 4.1, Fig. 4.4).
SCENE_NAMES: tuple[str, ...] = get_args(SceneName)

#: Radiance of the printed black and white of the checkerboard (kept off 0 and 1 so that the
#: sensor model's noise is not clipped).
PAPER_BLACK = 0.04
PAPER_WHITE = 0.80
#: Radiance of the black background behind the prismatic objects.
BACKGROUND_BLACK = 0.02

#: Pyramid levels stop before either side drops below this many texels.
_MIN_LEVEL_SIDE = 8
#: Tiled textures get sides divisible by this, so the pyramid keeps the wrap exact for 5 levels.
_TILE_SIDE_MULTIPLE = 32
#: Photographs are cropped to multiples of this before mirroring.
_PHOTO_SIDE_MULTIPLE = 64
#: OpenCV's warps address the source with 16-bit coordinates.
_MAX_TEXTURE_SIDE = 32_000
_MEMORY_WARNING_BYTES = 200 * 2**20
#: Supersampling factor per axis for the prismatic objects' area anti-aliasing.
_PRISM_SUPERSAMPLING = 4
_FILL_SHIFT = 8


class Placement(TypedDict):
    """Where a scene plane stands; pass as ``make_scene(name, **placement, ...)``."""

    center_w: FloatArray
    normal_w: FloatArray
    up_w: FloatArray


def rail_plate_placement(distance_m: float) -> Placement:
    """The target of the rail (§4.2): parallel to the image plane of a camera with ``R_wc = I``.

    The plane is ``z = distance_m`` with texture columns along +x and rows along +y, so the rail
    camera at the world origin sees it upright, centred on the optical axis.

    Args:
        distance_m: plane distance Z along the optical axis, metres (the thesis's rail: 0.172).
    """
    return Placement(
        center_w=np.array([0.0, 0.0, distance_m]),
        normal_w=np.array([0.0, 0.0, -1.0]),
        up_w=np.array([0.0, -1.0, 0.0]),
    )


def robot_wall_placement(distance_m: float, *, center_height_m: float = 0.0) -> Placement:
    """The checkerboard wall in front of the walking robot (§4.4, Fig. 4.8).

    The world is OptiTrack's (y up, the robot walks along -z); the wall is the plane
    ``z = -distance_m`` facing +z, texture columns along world +x and rows along world -y, so a
    camera with ``R_wc = diag(1, -1, -1)`` sees it upright.

    Args:
        distance_m: D, the wall's distance from the world origin along -z, metres.
        center_height_m: world y of the texture centre, metres (e.g. the camera height).
    """
    return Placement(
        center_w=np.array([0.0, center_height_m, -distance_m]),
        normal_w=np.array([0.0, 0.0, 1.0]),
        up_w=np.array([0.0, 1.0, 0.0]),
    )


@dataclass(frozen=True, eq=False)
class PlanarScene:
    """A textured plane; the pyramid of anti-aliased 2x reductions is built on construction.

    Attributes:
        name: scene name, one of :data:`SCENE_NAMES` for the built-in scenes.
        texture: (H, W) linear radiance in [0, 1].
        texel_m: metres per texel of level 0 (square texels).
        origin_w: (3,) world position of the centre of texel (0, 0).
        axis_u_w: (3,) unit world direction of increasing texture column.
        axis_v_w: (3,) unit world direction of increasing texture row.
        corners_uv: (M, 2) ground-truth corners in plane metres (u, v) from ``origin_w``;
            (0, 2) if the scene has none. For a tiled scene, one period's corners.
        tile: True: the texture repeats beyond its border (a wall); False: black outside.
        pyramid: levels 0..L-1; level ``l`` is (ceil(H / 2**l), ceil(W / 2**l)) and its texel
            ``(c, r)`` is centred on level-0 texel ``(2**l * c, 2**l * r)`` (cv2.pyrDown's
            Gaussian 5-tap reduction). Level 0 is ``texture`` itself.
    """

    name: str
    texture: Texture
    texel_m: float
    origin_w: FloatArray
    axis_u_w: FloatArray
    axis_v_w: FloatArray
    corners_uv: FloatArray
    tile: bool
    pyramid: tuple[Texture, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        _check_scene(self)
        object.__setattr__(self, "pyramid", _build_pyramid(self.texture, tile=self.tile))
        nbytes = sum(level.nbytes for level in self.pyramid)
        if nbytes > _MEMORY_WARNING_BYTES:
            log.warning("scene %r holds %.0f MB of texture", self.name, nbytes / 2**20)

    @property
    def normal_w(self) -> FloatArray:
        """(3,) unit front normal of the plane (``axis_v_w x axis_u_w``), towards the viewer."""
        return np.cross(self.axis_v_w, self.axis_u_w)

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the texture in metres (one period for a tiled scene)."""
        height, width = self.texture.shape
        return width * self.texel_m, height * self.texel_m


def make_scene(
    name: str,
    *,
    center_w: ArrayLike,
    normal_w: ArrayLike,
    up_w: ArrayLike,
    width_m: float,
    texel_m: float,
    height_m: float | None = None,
    seed: int = 0,
    tile: bool = False,
    square_m: float = 0.008,
    print_width_m: float | None = None,
) -> PlanarScene:
    """Build one of the thesis's targets as a textured plane.

    Scenes:
        * ``"checkerboard"``: squares of ``square_m``, black in the top-left, area anti-aliased
          exactly (each texel is the exact mean of the pattern over its square). A finite board
          keeps a white quiet zone of at least one square and ``corners_uv`` holds every inner
          corner; a tiled one is an endless checkerboard whose ``corners_uv`` are the corners of
          one period (``texel_m`` is then rounded so a square is a whole number of texels).
        * ``"pebble"``: ``skimage.data.gravel()``, the stand-in for the pebble-stone poster.
        * ``"prismatic"``: procedural prisms (extruded convex polygons, one shade per face, a
          top face and the side faces turned to the viewer) on a black background, area
          anti-aliased by 4x4 supersampling; ``corners_uv`` are the visible polygon vertices.
        * ``"office"``: ``skimage.data.coffee()`` in grey, a stand-in for the thesis's own office
          photograph (Fig. 4.4, top), which is not public.

    Photographs are decoded from sRGB to linear, cropped to multiples of 64 px and mirror-tiled
    (at a random offset drawn from ``seed``) to fill the plane; one photograph pixel is one texel
    unless ``print_width_m`` resamples the photograph to that printed width.

    Args:
        name: one of :data:`SCENE_NAMES`.
        center_w: (3,) world position of the texture centre, metres.
        normal_w: (3,) front normal, pointing from the plane towards the camera; the camera
            looks along about ``-normal_w``.
        up_w: (3,) world direction that is "up" in the texture; only its component in the plane
            is used (rows increase along ``-up_w``).
        width_m: plane width, metres; for a tiled scene the width of one period (rounded so
            the pattern repeats seamlessly).
        texel_m: metres per texel. Choose it at most about one image pixel's footprint on the
            plane at the closest distance (the rail: 0.05–0.1 mm at Z = 0.172 m, f = 1720 px).
        height_m: plane height, metres; default ``0.75 * width_m`` (the sensor's 4:3).
        seed: seed of the scene's randomness (prism layout, photograph offset).
        tile: the texture repeats beyond its border (a wall) instead of black outside.
        square_m: checkerboard square side, metres (8 mm on the rail's glass plate).
        print_width_m: printed width of one copy of a photograph, metres; default: one
            photograph pixel per texel.

    Returns:
        The scene, its pyramid built.

    Raises:
        InputError: unknown name, degenerate axes or a plane too small for the pattern.
    """
    if name not in SCENE_NAMES:
        raise InputError(f"unknown scene {name!r}; expected one of {SCENE_NAMES}")
    height_m = 0.75 * width_m if height_m is None else height_m
    if min(width_m, height_m, texel_m) <= 0.0:
        raise InputError("width_m, height_m and texel_m must be positive")
    axis_u, axis_v = _plane_axes(normal_w, up_w)
    rng = np.random.default_rng(seed)
    width_px = max(1, round(width_m / texel_m))
    height_px = max(1, round(height_m / texel_m))
    corners_uv: FloatArray = np.zeros((0, 2))

    if name == "checkerboard":
        texture, corners_uv, texel_m = _checkerboard_texture(
            width_m, height_m, texel_m=texel_m, square_m=square_m, tile=tile
        )
    elif name == "prismatic":
        if tile:
            width_px, height_px = (_round_up(n, _TILE_SIDE_MULTIPLE) for n in (width_px, height_px))
        texture, corners_px = _prismatic_texture(width_px, height_px, rng=rng)
        corners_uv = corners_px * texel_m
    else:
        photo = _grey_photograph(name)
        if print_width_m is not None:
            photo = _resample_photograph(photo, print_width_m / texel_m)
        texture = _mirror_tiled(photo, width_px, height_px, tile=tile, rng=rng)

    height_px, width_px = texture.shape
    center = np.asarray(center_w, dtype=np.float64)
    origin_w = center - texel_m * ((width_px - 1) / 2 * axis_u + (height_px - 1) / 2 * axis_v)
    scene = PlanarScene(
        name=name,
        texture=texture,
        texel_m=texel_m,
        origin_w=origin_w,
        axis_u_w=axis_u,
        axis_v_w=axis_v,
        corners_uv=corners_uv,
        tile=tile,
    )
    log.debug(
        "scene %s: %dx%d texels of %.3g mm, %d corners, %d levels, tile=%s",
        name,
        width_px,
        height_px,
        texel_m * 1e3,
        len(corners_uv),
        len(scene.pyramid),
        tile,
    )
    return scene


def _plane_axes(normal_w: ArrayLike, up_w: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Texture axes (u right, v down as seen from the front) from a front normal and an up."""
    normal = np.asarray(normal_w, dtype=np.float64)
    up = np.asarray(up_w, dtype=np.float64)
    normal = normal / np.linalg.norm(normal)
    up_in_plane = up - (up @ normal) * normal
    norm = float(np.linalg.norm(up_in_plane))
    if not math.isfinite(norm) or norm <= 1e-9 * float(np.linalg.norm(up)):
        raise InputError("up_w must not be parallel to normal_w")
    axis_v = -up_in_plane / norm
    axis_u = np.cross(normal, axis_v)
    return axis_u, axis_v


# --- checkerboard -------------------------------------------------------------------------------


def _checkerboard_texture(
    width_m: float, height_m: float, *, texel_m: float, square_m: float, tile: bool
) -> tuple[Texture, FloatArray, float]:
    """Exactly area-averaged checkerboard and its corners in plane metres.

    Returns:
        texture: (H, W); corners_uv: (M, 2); texel_m: the texel used (rounded if tiled).
    """
    if tile:
        texels_per_square = max(1, round(square_m / texel_m))
        texel_m = square_m / texels_per_square
        squares_step = math.lcm(2, _TILE_SIDE_MULTIPLE // math.gcd(texels_per_square, 32))
        n_cols, n_rows = (
            max(squares_step, _round_to(side / square_m, squares_step))
            for side in (width_m, height_m)
        )
        width_px, height_px = n_cols * texels_per_square, n_rows * texels_per_square
        board_left_m = board_top_m = 0.0
        inner = slice(0, None)
    else:
        width_px, height_px = round(width_m / texel_m), round(height_m / texel_m)
        n_cols = math.floor(width_px * texel_m / square_m + 1e-9) - 2
        n_rows = math.floor(height_px * texel_m / square_m + 1e-9) - 2
        if min(n_cols, n_rows) < 2:
            raise InputError("plane too small for a checkerboard with a one-square quiet zone")
        board_left_m = (width_px * texel_m - n_cols * square_m) / 2
        board_top_m = (height_px * texel_m - n_rows * square_m) / 2
        inner = slice(1, None)

    in_x, sign_x = _square_wave_texel_means(width_px, texel_m, board_left_m, n_cols, square_m)
    in_y, sign_y = _square_wave_texel_means(height_px, texel_m, board_top_m, n_rows, square_m)
    black_fraction = 0.5 * (np.outer(in_y, in_x) + np.outer(sign_y, sign_x))
    texture = (PAPER_WHITE - (PAPER_WHITE - PAPER_BLACK) * black_fraction).astype(np.float32)

    # Plane metres are measured from the centre of texel 0, half a texel inside the edge.
    corners_u = board_left_m + square_m * np.arange(n_cols)[inner] - texel_m / 2
    corners_v = board_top_m + square_m * np.arange(n_rows)[inner] - texel_m / 2
    uu, vv = np.meshgrid(corners_u, corners_v)
    corners_uv = np.column_stack([uu.ravel(), vv.ravel()])
    return texture, corners_uv, texel_m


def _square_wave_texel_means(
    n_texels: int, texel_m: float, start_m: float, n_squares: int, square_m: float
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Per-texel means of the board's indicator and of its +-1 square wave along one axis.

    The board covers ``[start_m, start_m + n_squares * square_m]`` measured from the texture's
    edge; the square wave is +1 on its first square. Exact, through the antiderivatives (a ramp
    for the indicator, a triangle wave for the square wave).

    Returns:
        (n_texels,) indicator means, (n_texels,) square-wave means.
    """
    edges = np.arange(n_texels + 1) * texel_m
    along = np.clip(edges - start_m, 0.0, n_squares * square_m)
    phase = np.mod(along, 2 * square_m)
    triangle = np.where(phase < square_m, phase, 2 * square_m - phase)
    indicator_mean = np.diff(along) / texel_m
    sign_mean = np.diff(triangle) / texel_m
    return indicator_mean.astype(np.float32), sign_mean.astype(np.float32)


# --- prismatic objects --------------------------------------------------------------------------


def _prismatic_texture(
    width_px: int, height_px: int, *, rng: np.random.Generator
) -> tuple[Texture, FloatArray]:
    """A few shaded prisms on black, one per cell of a grid about 4 cells wide.

    Returns:
        texture: (H, W); corners: (M, 2) visible polygon vertices in texel coordinates.
    """
    texture = np.full((height_px, width_px), BACKGROUND_BLACK, dtype=np.float32)
    n_cells_x = 4
    n_cells_y = max(1, round(n_cells_x * height_px / width_px))
    cell_w, cell_h = width_px / n_cells_x, height_px / n_cells_y
    light = np.array([math.cos(-2.2), math.sin(-2.2)])  # from the upper left
    corners: list[FloatArray] = []
    for iy in range(n_cells_y):
        for ix in range(n_cells_x):
            centre = np.array([(ix + 0.5) * cell_w, (iy + 0.5) * cell_h])
            faces, shades, vertices = _random_prism(
                centre, min(cell_w, cell_h), light=light, rng=rng
            )
            _paint_polygons(texture, faces, shades)
            corners.append(vertices)
    return texture, np.concatenate(corners) if corners else np.zeros((0, 2))


def _random_prism(
    centre: FloatArray, cell_side: float, *, light: FloatArray, rng: np.random.Generator
) -> tuple[list[FloatArray], list[float], FloatArray]:
    """An extruded convex polygon seen obliquely: visible side faces, then the top face.

    Returns:
        faces: polygons (K_i, 2) in painting order, texel coordinates; shades: one radiance per
        face; vertices: (M, 2) distinct visible vertices.
    """
    n_sides = int(rng.integers(3, 7))
    radius = rng.uniform(0.20, 0.28) * cell_side
    angles = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(n_sides) / n_sides
    radii = radius * rng.uniform(0.9, 1.0, n_sides)
    base = np.column_stack([np.cos(angles), np.sin(angles)]) * radii[:, None]
    base = cv2.convexHull(base.astype(np.float32), clockwise=False)[:, 0, :].astype(np.float64)
    extrusion = rng.uniform(0.4, 0.8) * radius * np.array([-0.35, -0.94])
    jitter = rng.uniform(-0.03, 0.03, 2) * cell_side
    base = base + (centre - extrusion / 2 + jitter)
    top = base + extrusion
    albedo = rng.uniform(0.7, 1.0)

    faces: list[FloatArray] = []
    shades: list[float] = []
    visible = [top]
    edges = np.roll(base, -1, axis=0) - base
    # (e_y, -e_x) is the outward normal of a positively oriented polygon; flip it otherwise.
    orientation = 1.0 if _cross2(edges[0], edges[1]) > 0.0 else -1.0
    normals = orientation * np.column_stack([edges[:, 1], -edges[:, 0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    for i in range(len(base)):
        if normals[i] @ extrusion >= 0.0:
            continue
        j = (i + 1) % len(base)
        face = np.array([base[i], base[j], top[j], top[i]])
        faces.append(face)
        shades.append(albedo * (0.15 + 0.35 * (1.0 + normals[i] @ light)))
        visible.append(face[:2])
    faces.append(top)
    shades.append(albedo * 0.85)
    vertices = np.unique(np.concatenate(visible).round(9), axis=0).astype(np.float64)
    return faces, shades, vertices


def _paint_polygons(texture: Texture, faces: list[FloatArray], shades: list[float]) -> None:
    """Paint faces over ``texture`` in order, area anti-aliased by supersampling, in place.

    Later faces hide earlier ones inside one group; the group's coverage is averaged exactly
    per texel, so shared edges leave no background seam.
    """
    s = _PRISM_SUPERSAMPLING
    points = np.concatenate(faces)
    height, width = texture.shape
    c0, r0 = (max(0, math.floor(v) - 1) for v in points.min(axis=0))
    c1 = min(width, math.ceil(points[:, 0].max()) + 2)
    r1 = min(height, math.ceil(points[:, 1].max()) + 2)
    shape = ((r1 - r0) * s, (c1 - c0) * s)
    shade_map = np.zeros(shape, dtype=np.uint16)
    coverage = np.zeros(shape, dtype=np.uint16)
    full = np.iinfo(np.uint16).max
    for face, shade in zip(faces, shades, strict=True):
        # Supersample pixel j is centred on texel (j - (s - 1) / 2) / s of the region.
        local = (face - (c0, r0)) * s + (s - 1) / 2
        fixed = [np.round(local * 2**_FILL_SHIFT).astype(np.int32)]
        cv2.fillPoly(shade_map, fixed, round(shade * full), lineType=cv2.LINE_8, shift=_FILL_SHIFT)
        cv2.fillPoly(coverage, fixed, full, lineType=cv2.LINE_8, shift=_FILL_SHIFT)
    size = (c1 - c0, r1 - r0)
    shade_mean = cv2.resize(shade_map, size, interpolation=cv2.INTER_AREA) / full
    coverage_mean = cv2.resize(coverage, size, interpolation=cv2.INTER_AREA) / full
    region = texture[r0:r1, c0:c1]
    region[...] = region * (1.0 - coverage_mean) + shade_mean


# --- photographs --------------------------------------------------------------------------------


def _grey_photograph(name: str) -> Texture:
    """The scikit-image photograph standing in for a thesis poster, linear grey in [0, 1]."""
    if name == "pebble":
        srgb = skimage.data.gravel()
    elif name == "office":
        srgb = skimage.data.coffee()
    else:
        raise InputError(f"no photograph for scene {name!r}")
    linear = _srgb_to_linear(np.asarray(srgb, dtype=np.float32) / 255.0)
    if linear.ndim == 3:
        linear = linear[..., :3] @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    height, width = (n // _PHOTO_SIDE_MULTIPLE * _PHOTO_SIDE_MULTIPLE for n in linear.shape[:2])
    top, left = (linear.shape[0] - height) // 2, (linear.shape[1] - width) // 2
    return np.ascontiguousarray(linear[top : top + height, left : left + width], dtype=np.float32)


def _srgb_to_linear(srgb: NDArray[np.float32]) -> NDArray[np.float32]:
    """IEC 61966-2-1 sRGB decoding."""
    linear = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    return linear.astype(np.float32)


def _resample_photograph(photo: Texture, width_texels: float) -> Texture:
    """Resample a photograph to about ``width_texels`` wide, sides kept multiples of 64."""
    scale = width_texels / photo.shape[1]
    width, height = (
        max(_PHOTO_SIDE_MULTIPLE, _round_to(n * scale, _PHOTO_SIDE_MULTIPLE))
        for n in (photo.shape[1], photo.shape[0])
    )
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LANCZOS4
    resized = cv2.resize(photo, (width, height), interpolation=interpolation)
    return np.clip(resized, 0.0, 1.0).astype(np.float32)


def _mirror_tiled(
    photo: Texture, width_px: int, height_px: int, *, tile: bool, rng: np.random.Generator
) -> Texture:
    """Fill (height_px, width_px) with the photograph mirrored about its edges.

    A tiled texture is a whole number of mirror periods (2x the photograph), so it wraps
    seamlessly.
    """
    rows = _mirrored_indices(height_px, photo.shape[0], tile=tile, rng=rng)
    cols = _mirrored_indices(width_px, photo.shape[1], tile=tile, rng=rng)
    return np.ascontiguousarray(photo[np.ix_(rows, cols)])


def _mirrored_indices(
    n_out: int, n_in: int, *, tile: bool, rng: np.random.Generator
) -> NDArray[np.intp]:
    period = 2 * n_in
    if tile:
        n_out = max(1, round(n_out / period)) * period
    phase = (np.arange(n_out) + int(rng.integers(0, period))) % period
    return np.where(phase < n_in, phase, period - 1 - phase)


# --- pyramid and checks -------------------------------------------------------------------------


def _build_pyramid(texture: Texture, *, tile: bool) -> tuple[Texture, ...]:
    """Levels 0..L-1, each a cv2.pyrDown of the previous (wrapped or black borders).

    A tiled texture stops at the first odd side, so every level still wraps exactly.
    """
    levels = [texture]
    border = cv2.BORDER_WRAP if tile else cv2.BORDER_CONSTANT
    while True:
        previous = levels[-1]
        height, width = previous.shape
        if min(height, width) < 2 * _MIN_LEVEL_SIDE or (tile and (height % 2 or width % 2)):
            break
        padded = cv2.copyMakeBorder(previous, 2, 2, 2, 2, border, value=0.0)
        # pyrDown's output texel j sits on padded texel 2j, i.e. on previous texel 2j - 2.
        reduced = cv2.pyrDown(padded)[1 : 1 + (height + 1) // 2, 1 : 1 + (width + 1) // 2]
        levels.append(np.ascontiguousarray(reduced))
    return tuple(levels)


def _check_scene(scene: PlanarScene) -> None:
    texture = scene.texture
    if texture.ndim != 2 or texture.dtype != np.float32:
        raise InputError(
            f"texture must be a 2-D float32 array, got {texture.dtype} {texture.shape}"
        )
    if max(texture.shape) > _MAX_TEXTURE_SIDE:
        raise InputError(f"texture side above {_MAX_TEXTURE_SIDE} texels: {texture.shape}")
    if not (np.all(np.isfinite(texture)) and texture.min() >= 0.0 and texture.max() <= 1.0):
        raise InputError("texture radiance must be finite and in [0, 1]")
    if scene.texel_m <= 0.0:
        raise InputError("texel_m must be positive")
    u, v = scene.axis_u_w, scene.axis_v_w
    if not (np.isclose(u @ u, 1.0) and np.isclose(v @ v, 1.0) and abs(u @ v) < 1e-9):
        raise InputError("axis_u_w and axis_v_w must be orthonormal")
    if scene.corners_uv.ndim != 2 or scene.corners_uv.shape[1] != 2:
        raise InputError("corners_uv must be (M, 2)")


def _cross2(a: FloatArray, b: FloatArray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _round_up(n: int, multiple: int) -> int:
    return -(-n // multiple) * multiple


def _round_to(x: float, multiple: int) -> int:
    return max(1, round(x / multiple)) * multiple
