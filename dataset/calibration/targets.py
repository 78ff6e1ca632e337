"""Calibration targets: their corners in the target frame and how to find them in an image.

A target is named by a one-line spec (the target ``lbds calibrate`` is given):

* ``checkerboard:COLSxROWS:SQUARE_M``: a chessboard of COLS × ROWS *inner* corners, squares
  SQUARE_M metres; found by ``cv2.findChessboardCornersSB``, else the classic
  ``cv2.findChessboardCorners``. Corner id ``r · COLS + c`` at ``(c · SQUARE_M, r · SQUARE_M,
  0)``. A chessboard's two 180°-rotated corner orders look alike, so ids may come out reversed;
  intrinsics do not care.
* ``charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]``: OpenCV's ChArUco board of COLS × ROWS
  *squares* (``cv2.aruco.CharucoBoard``, so (COLS − 1)(ROWS − 1) corners with OpenCV's ids and
  positions), markers MARKER_M wide from dictionary DICT (an OpenCV ``DICT_…`` name; default
  ``DICT_6X6_250``, the dictionary of OpenCV's ChArUco tutorial and its ``create_board_charuco``
  sample). OpenCV's current (non-legacy) board pattern.
* ``aprilgrid:ROWSxCOLS:TAG_M:SPACING``: Kalibr's AprilGrid of ROWS × COLS AprilTag 36h11 tags
  (ids ``0 … ROWS·COLS − 1``), TAG_M metres edge to edge of the black square, the gap between
  tags ``SPACING · TAG_M``. The convention of Kalibr and of the detections CSV: the target's x
  axis runs along a row of tags, its y axis from tag row 0 to the next (up on the printed grid,
  tag 0 at its bottom left); tag ``t`` sits in row ``t // COLS``, column ``t % COLS`` with its
  corners 0…3 at the tag's bottom-left, bottom-right, top-right, top-left, i.e. tag 0's corner 0
  at (0, 0, 0) and corner 1 at (TAG_M, 0, 0); corner id ``4 · tag_id + corner_idx``. Tags are
  found by ``cv2.aruco`` (``DICT_APRILTAG_36h11``) with Kalibr's 2-bit black border first, then
  the 1-bit border of AprilTag 3's images. This relies on OpenCV ≥ 5's AprilTag orientation,
  which matches the AprilTag project's images (corners clockwise from the tag's top left).
"""

import math
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.schemas.arrays import FloatArray, IntArray
from lbds.schemas.errors import InputError

#: The accepted spec forms, for messages.
SPEC_FORMS = (
    "checkerboard:COLSxROWS:SQUARE_M, charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] or "
    "aprilgrid:ROWSxCOLS:TAG_M:SPACING (e.g. aprilgrid:6x6:0.088:0.3)"
)
#: ChArUco's dictionary when the spec names none (OpenCV's ChArUco tutorial's).
DEFAULT_CHARUCO_DICT = "DICT_6X6_250"
#: Border widths (in code cells) tried for AprilGrid tags: Kalibr's, then AprilTag 3's.
APRILGRID_BORDER_BITS = (2, 1)
#: How far (pixels) across a tag's edge its sub-pixel position is searched for.
_EDGE_SEARCH_PX = 2.0
#: Grey levels between an edge's two sides for it to be used.
_EDGE_MIN_CONTRAST = 30.0

TargetKind = Literal["checkerboard", "charuco", "aprilgrid"]


@dataclass(frozen=True)
class TargetSpec:
    """A calibration target: its corners and how to detect them.

    Attributes:
        spec: the spec text it was parsed from.
        kind: ``"checkerboard"``, ``"charuco"`` or ``"aprilgrid"``.
        shape: (COLS, ROWS) for a checkerboard or ChArUco board, (ROWS, COLS) for an AprilGrid,
            as the spec gives them.
        size_m: square (checkerboard, ChArUco) or tag (AprilGrid) edge, metres.
        marker_m: ChArUco marker edge, metres (0 otherwise).
        spacing: AprilGrid gap as a fraction of the tag edge (0 otherwise).
        dictionary: the ArUco dictionary's name (ChArUco, AprilGrid), else "".
        ids: (N,) every corner's id.
        object_points: (N, 3) every corner in the target frame, metres (z = 0).
    """

    spec: str
    kind: TargetKind
    shape: tuple[int, int]
    size_m: float
    marker_m: float = 0.0
    spacing: float = 0.0
    dictionary: str = ""
    ids: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    object_points: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))

    def points_of(self, ids: IntArray) -> FloatArray:
        """(M, 3) target-frame points of corner ids (M,).

        Raises:
            InputError: an id that is not one of this target's.
        """
        index = {int(i): k for k, i in enumerate(self.ids)}
        try:
            rows = [index[int(i)] for i in np.asarray(ids).ravel()]
        except KeyError as err:
            raise InputError(f"target {self.spec}: no corner id {err.args[0]}") from err
        return self.object_points[rows]

    def counts(self) -> str:
        """What the spec's grid counts, for a message when the target is found nowhere."""
        a, b = self.shape
        if self.kind == "checkerboard":
            return f"{self.kind}:{a}x{b} counts inner corners (a board of {a + 1}×{b + 1} squares)"
        if self.kind == "charuco":
            return f"{self.kind}:{a}x{b} counts squares, with {self.dictionary} markers"
        return f"{self.kind}:{a}x{b} counts tags (rows × columns) of AprilTag 36h11"

    def detect(self, image: NDArray[np.uint8]) -> tuple[FloatArray, IntArray]:
        """Find the target's corners in a grey (H, W) or RGB (H, W, 3) uint8 image.

        Returns:
            image_points: (M, 2) pixel (x, y), sub-pixel; ids: (M,) their corner ids, sorted
            (M = 0 when the target is not seen).
        """
        grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        grey = np.ascontiguousarray(grey, dtype=np.uint8)
        if self.kind == "checkerboard":
            points, ids = self._detect_checkerboard(grey)
        elif self.kind == "charuco":
            points, ids = self._detect_charuco(grey)
        else:
            points, ids = self._detect_aprilgrid(grey)
        order = np.argsort(ids, kind="stable")
        return points[order], ids[order]

    # -- detectors ----------------------------------------------------------------------------

    def _detect_checkerboard(self, grey: NDArray[np.uint8]) -> tuple[FloatArray, IntArray]:
        corners = _find_chessboard(grey, self.shape)
        if corners is None:
            return _none()
        points = np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)
        # the SB detector's corners scatter by ~0.15 px; cornerSubPix on the X-corners is ~0.03 px
        cols = self.shape[0]
        steps = np.linalg.norm(np.diff(points.reshape(-1, cols, 2), axis=1), axis=-1)
        half = int(np.clip(0.3 * float(np.min(steps)), 2, 7))
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
        refined = cv2.cornerSubPix(grey, points, (half, half), (-1, -1), criteria)
        moved = np.linalg.norm((refined - points).reshape(-1, 2), axis=1)
        out = np.where((moved < 1.0)[:, None], refined.reshape(-1, 2), points.reshape(-1, 2))
        return out.astype(np.float64), np.arange(out.shape[0], dtype=np.int64)

    def _charuco_board(self) -> "cv2.aruco.CharucoBoard":
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.shape, self.size_m, self.marker_m, dictionary)

    def _detect_charuco(self, grey: NDArray[np.uint8]) -> tuple[FloatArray, IntArray]:
        detector = cv2.aruco.CharucoDetector(self._charuco_board())
        corners, ids, _markers, _marker_ids = detector.detectBoard(grey)
        if corners is None or ids is None or len(ids) == 0:
            return _none()
        return (
            np.asarray(corners, dtype=np.float64).reshape(-1, 2),
            np.asarray(ids, dtype=np.int64).ravel(),
        )

    def _detect_aprilgrid(self, grey: NDArray[np.uint8]) -> tuple[FloatArray, IntArray]:
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        tags = self.shape[0] * self.shape[1]
        for border in APRILGRID_BORDER_BITS:
            parameters = cv2.aruco.DetectorParameters()
            parameters.markerBorderBits = border
            parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
            detector = cv2.aruco.ArucoDetector(dictionary, parameters)
            corners, marker_ids, _rejected = detector.detectMarkers(grey)
            if marker_ids is None:
                continue
            points, ids = [], []
            for quad, tag in zip(corners, np.asarray(marker_ids).ravel(), strict=True):
                if not 0 <= tag < tags:
                    continue  # a tag that is not part of this grid
                quad = refine_quad(grey, np.asarray(quad, dtype=np.float64).reshape(4, 2))
                # OpenCV: top-left, top-right, bottom-right, bottom-left; Kalibr: bottom-left,
                # bottom-right, top-right, top-left (counter-clockwise, the target's y up).
                points.append(quad[::-1])
                ids.append(4 * int(tag) + np.arange(4))
            if points:
                return np.concatenate(points), np.concatenate(ids).astype(np.int64)
        return _none()


def _edge_points(image: FloatArray, start: FloatArray, end: FloatArray) -> FloatArray:
    """Sub-pixel points of the straight step edge from ``start`` to ``end`` (each (2,), pixels):
    along the edge's inner 80 %, where each normal profile crosses its half level nearest the
    edge (that crossing is unbiased for any symmetric blur)."""
    along = end - start
    length = float(np.hypot(*along))
    if length < 6.0:
        return np.zeros((0, 2))
    normal = np.array([-along[1], along[0]]) / length
    s = np.linspace(0.1, 0.9, max(6, int(length / 1.5)))
    offsets = np.linspace(-_EDGE_SEARCH_PX, _EDGE_SEARCH_PX, 8 * int(_EDGE_SEARCH_PX) + 1)
    centres = start + s[:, None] * along  # (S, 2)
    samples = centres[:, None, :] + offsets[None, :, None] * normal  # (S, O, 2)
    profile = cv2.remap(
        image, samples[..., 0].astype(np.float32), samples[..., 1].astype(np.float32),
        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE,
    ).astype(np.float64)  # fmt: skip
    low, high = profile.min(axis=1), profile.max(axis=1)
    points = []
    for row, lo, hi, centre in zip(profile, low, high, centres, strict=True):
        if hi - lo < _EDGE_MIN_CONTRAST:
            continue
        sign = np.sign(row - 0.5 * (lo + hi))
        crossings = np.flatnonzero(sign[:-1] * sign[1:] < 0)
        if crossings.size == 0:
            continue
        k = crossings[np.argmin(np.abs(offsets[crossings] + offsets[crossings + 1]))]
        a, b = row[k] - 0.5 * (lo + hi), row[k + 1] - 0.5 * (lo + hi)
        offset = offsets[k] + (offsets[k + 1] - offsets[k]) * a / (a - b)
        points.append(centre + offset * normal)
    return np.asarray(points).reshape(-1, 2)


def refine_quad(grey: NDArray[np.uint8], quad: FloatArray) -> FloatArray:
    """A tag's four outer corners (4, 2) refined as intersections of lines fitted to its edges.

    OpenCV's corner refinement pulls an L-shaped corner (a black square's on white) towards the
    square by ~0.2 px in a blurred image; the edges' lines are not biased. A corner whose refined
    position moves more than :data:`_EDGE_SEARCH_PX` (or an edge too short or faint to fit) keeps
    OpenCV's.
    """
    image = grey.astype(np.float32)
    lines = []
    for k in range(4):
        points = _edge_points(image, quad[k], quad[(k + 1) % 4])
        if points.shape[0] < 4:
            return quad
        centre = points.mean(axis=0)
        _, _, vt = np.linalg.svd(points - centre)
        lines.append((centre, vt[0]))
    refined = quad.copy()
    for k in range(4):
        (p, u), (q, v) = lines[k - 1], lines[k]  # the edges ending and starting at corner k
        matrix = np.column_stack([u, -v])
        if abs(np.linalg.det(matrix)) < 1e-6:
            continue
        a, _ = np.linalg.solve(matrix, q - p)
        corner = p + a * u
        if np.hypot(*(corner - quad[k])) <= _EDGE_SEARCH_PX:
            refined[k] = corner
    return refined


def _none() -> tuple[FloatArray, IntArray]:
    return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)


def _bad(spec: str, problem: str) -> InputError:
    return InputError(f"target {spec!r}: {problem}; give {SPEC_FORMS}", parameter="target")


def _grid(spec: str, text: str, what: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise _bad(spec, f"{text!r} is not {what}") from err
    if not (2 <= a <= 1000 and 2 <= b <= 1000):
        raise _bad(spec, f"{text!r}: give 2 to 1000 in each direction")
    return a, b


def _length(spec: str, text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError as err:
        raise _bad(spec, f"{what} {text!r} is not a number") from err
    if not (math.isfinite(value) and 0.0 < value <= 100.0):
        raise _bad(spec, f"{what} {text!r} is not a positive length in metres")
    return value


def parse_target(spec: str) -> TargetSpec:
    """The target a spec names (see the module docstring for the forms).

    Raises:
        InputError: one line naming the spec, what is wrong and the accepted forms.
    """
    parts = [p.strip() for p in spec.strip().split(":")]
    kind = parts[0].lower()
    if kind == "checkerboard":
        if len(parts) != 3:
            raise _bad(spec, "a checkerboard takes COLSxROWS:SQUARE_M")
        cols, rows = _grid(spec, parts[1], "COLSxROWS inner corners")
        square = _length(spec, parts[2], "square size")
        r, c = np.divmod(np.arange(rows * cols), cols)
        points = np.stack([c * square, r * square, np.zeros(r.size)], axis=-1)
        return TargetSpec(
            spec, "checkerboard", (cols, rows), square,
            ids=np.arange(rows * cols, dtype=np.int64), object_points=points,
        )  # fmt: skip
    if kind == "charuco":
        if len(parts) not in (4, 5):
            raise _bad(spec, "a ChArUco board takes COLSxROWS:SQUARE_M:MARKER_M[:DICT]")
        cols, rows = _grid(spec, parts[1], "COLSxROWS squares")
        square = _length(spec, parts[2], "square size")
        marker = _length(spec, parts[3], "marker size")
        if marker >= square:
            raise _bad(
                spec, f"the marker ({marker} m) must be smaller than the square ({square} m)"
            )
        name = parts[4].upper() if len(parts) == 5 else DEFAULT_CHARUCO_DICT
        if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
            raise _bad(spec, f"{name!r} is not an OpenCV ArUco dictionary (e.g. DICT_6X6_250)")
        target = TargetSpec(spec, "charuco", (cols, rows), square, marker, dictionary=name)
        try:
            board = target._charuco_board()
        except cv2.error as err:
            raise _bad(spec, f"OpenCV cannot make this board ({err.msg.strip()})") from err
        points = np.asarray(board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
        return TargetSpec(
            spec, "charuco", (cols, rows), square, marker, dictionary=name,
            ids=np.arange(points.shape[0], dtype=np.int64), object_points=points,
        )  # fmt: skip
    if kind == "aprilgrid":
        if len(parts) != 4:
            raise _bad(spec, "an AprilGrid takes ROWSxCOLS:TAG_M:SPACING")
        rows, cols = _grid(spec, parts[1], "ROWSxCOLS tags")
        if rows * cols > 587:
            raise _bad(spec, f"{rows}x{cols} tags: AprilTag 36h11 has only 587")
        tag = _length(spec, parts[2], "tag size")
        try:
            spacing = float(parts[3])
        except ValueError as err:
            raise _bad(spec, f"spacing {parts[3]!r} is not a number") from err
        if not (math.isfinite(spacing) and 0.0 < spacing <= 10.0):
            raise _bad(spec, f"spacing {parts[3]!r} is not a gap/tag ratio in (0, 10]")
        pitch = tag * (1.0 + spacing)
        tag_id, corner = np.divmod(np.arange(4 * rows * cols), 4)
        row, col = np.divmod(tag_id, cols)
        dx = np.array([0.0, tag, tag, 0.0])[corner]
        dy = np.array([0.0, 0.0, tag, tag])[corner]
        points = np.stack([col * pitch + dx, row * pitch + dy, np.zeros(dx.size)], axis=-1)
        return TargetSpec(
            spec, "aprilgrid", (rows, cols), tag, spacing=spacing,
            dictionary="DICT_APRILTAG_36h11",
            ids=4 * tag_id + corner, object_points=points,
        )  # fmt: skip
    raise _bad(spec, f"unknown target kind {parts[0]!r}")


def check_object_points(target: TargetSpec, ids: IntArray, object_points: FloatArray) -> float:
    """How far (metres, the largest) given corners' target points are from the target's.

    For detections that carry their own target points (a CSV): a large value means the CSV was
    made with another target than the spec names.

    Raises:
        InputError: an id that the target does not have.
    """
    expected = target.points_of(ids)
    return float(np.max(np.abs(expected - np.asarray(object_points)), initial=0.0))


#: Images wider than this are searched for a chessboard at half size first (the corners are then
#: refined at full size): ``findChessboardCornersSB`` costs ~0.05 s on a 640-px image, ~0.7 s
#: with its exhaustive, accurate search on a 1280 × 960 one.
_HALF_SIZE_SEARCH_PX = 960


def _find_chessboard(grey: NDArray[np.uint8], shape: tuple[int, int]) -> NDArray[np.float32] | None:
    """The chessboard's inner corners (N, 1, 2) roughly (to be refined), or None.

    ``cv2.findChessboardCornersSB`` on a half-size copy of a large image (pixel ``(x, y)`` there is
    ``(2x + 0.5, 2y + 0.5)`` here), then at full size with its exhaustive search when that fails,
    then the classic ``cv2.findChessboardCorners``.
    """
    if grey.shape[1] > _HALF_SIZE_SEARCH_PX:
        half = cv2.resize(grey, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        found, corners = cv2.findChessboardCornersSB(half, shape)
        if found and corners is not None:
            return np.asarray(corners, dtype=np.float32) * 2.0 + 0.5
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    found, corners = cv2.findChessboardCornersSB(grey, shape, flags=flags)
    if found and corners is not None:
        return np.asarray(corners, dtype=np.float32)
    # The classic detector finds some boards the SB one misses: a board close up under strong
    # distortion, its squares far from a grid's (issue 23: 4 of 50 views of an 848 × 800 fisheye).
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, shape, flags=flags)
    return np.asarray(corners, dtype=np.float32) if found and corners is not None else None
