"""ChArUco calibration boards with AprilTag 36h11 markers, and their ``board.yaml``.

Conventions
-----------
* **Board frame** (mm): origin at the board's top-left *outer* corner (the corner of the
  top-left square), x to the right, y down the printed image, z = x × y (into the board,
  away from a camera that sees its front). The board is the plane z = 0.
* **Corner grid**: a board of ``squares = [nx, ny]`` has ``(nx - 1) x (ny - 1)`` inner
  chessboard corners. Corner ``(row, col)`` lies at board point
  ``((col + 1) * square_mm, (row + 1) * square_mm, 0)``; OpenCV's ChArUco id of that corner
  is ``row * (nx - 1) + col``. This is mrcal's board layout with ``object_width_n = nx - 1``,
  ``object_height_n = ny - 1``, ``object_spacing = square_mm``; mrcal's own board frame has
  its origin on corner (0, 0), i.e. ``p_mrcal = p_board - (square_mm, square_mm, 0)``.
* **PNG pixels**: (0, 0) is the *centre* of the top-left pixel. Board point (X, Y) mm lies
  at PNG pixel ``origin_px + px_per_mm * (X, Y)``; ``origin_px = margin_px - 0.5`` because
  the board's first pixel column, at index ``margin_px``, spans ``margin_px ± 0.5``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, model_validator

from lightslab.lightfield import F64, FieldError, LightslabError, load_yaml_model

DICTIONARIES = {
    "DICT_APRILTAG_36h11": cv2.aruco.DICT_APRILTAG_36h11,
    "DICT_APRILTAG_25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "DICT_APRILTAG_16h5": cv2.aruco.DICT_APRILTAG_16h5,
}


class BoardError(LightslabError, ValueError):
    """A board definition that cannot be used; the message names the file (and line).
    ``field`` names the parameter at fault, where one is."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board and the raster it is printed from (see the module docstring)."""

    squares: tuple[int, int] = (14, 10)
    square_mm: float = 20.0
    marker_mm: float = 14.0
    px_per_mm: float = 10.0
    margin_mm: float = 15.0
    dictionary: str = "DICT_APRILTAG_36h11"
    legacy_pattern: bool = False
    _board: Any = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self) -> None:
        nx, ny = (int(self.squares[0]), int(self.squares[1]))
        if nx < 3 or ny < 3:
            raise BoardError(f"a board needs at least 3 x 3 squares, got {nx} x {ny}", "squares")
        if not (self.square_mm > 0 and 0 < self.marker_mm < self.square_mm):
            raise BoardError(
                f"need 0 < marker_mm < square_mm, got marker {self.marker_mm}, "
                f"square {self.square_mm}", "marker_mm"
            )
        if self.dictionary not in DICTIONARIES:
            raise BoardError(
                f"unknown dictionary {self.dictionary!r}; one of {sorted(DICTIONARIES)}",
                "dictionary",
            )
        sq_px = self.square_mm * self.px_per_mm
        if abs(sq_px - round(sq_px)) > 1e-6 or round(sq_px) < 8:
            raise BoardError(
                f"square_mm * px_per_mm = {sq_px:g} must be a whole number of pixels (>= 8) so "
                "squares land on pixel edges", "square_mm"
            )
        m_px = self.margin_mm * self.px_per_mm
        if abs(m_px - round(m_px)) > 1e-6:
            raise BoardError(f"margin_mm * px_per_mm = {m_px:g} must be a whole number of pixels",
                             "margin_mm")
        n_markers = (nx * ny) // 2
        dictionary = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary])
        if n_markers > dictionary.bytesList.shape[0]:
            raise BoardError(
                f"{nx} x {ny} squares need {n_markers} markers; {self.dictionary} has fewer",
                "squares",
            )
        object.__setattr__(self, "squares", (nx, ny))
        board = cv2.aruco.CharucoBoard(
            (nx, ny), float(self.square_mm), float(self.marker_mm), dictionary
        )
        board.setLegacyPattern(bool(self.legacy_pattern))
        object.__setattr__(self, "_board", board)

    # -- geometry -------------------------------------------------------------------------
    @property
    def cv_board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard``."""
        return self._board

    @property
    def corners_shape(self) -> tuple[int, int]:
        """``(Ny, Nx)`` of the inner-corner grid (mrcal's ``(object_height_n, object_width_n)``)."""
        return (self.squares[1] - 1, self.squares[0] - 1)

    @property
    def size_mm(self) -> tuple[float, float]:
        return (self.squares[0] * self.square_mm, self.squares[1] * self.square_mm)

    @property
    def margin_px(self) -> int:
        return round(self.margin_mm * self.px_per_mm)

    @property
    def origin_px(self) -> tuple[float, float]:
        o = self.margin_px - 0.5
        return (o, o)

    @property
    def image_size_px(self) -> tuple[int, int]:
        """``(width, height)`` of the printable PNG, margins included."""
        sq = round(self.square_mm * self.px_per_mm)
        m = self.margin_px
        return (self.squares[0] * sq + 2 * m, self.squares[1] * sq + 2 * m)

    def corner_points_mm(self) -> F64:
        """(Ny, Nx, 3) inner-corner positions in the board frame (mm)."""
        ny, nx = self.corners_shape
        c, r = np.meshgrid(np.arange(nx), np.arange(ny))
        pts = np.stack([(c + 1) * self.square_mm, (r + 1) * self.square_mm, np.zeros(c.shape)], -1)
        return np.asarray(pts, dtype=np.float64)

    def board_mm_to_png_px(self, xy_mm: F64) -> F64:
        """(..., 2) board point (mm) -> (..., 2) PNG pixel (pixel-centre convention)."""
        xy = np.asarray(xy_mm, dtype=np.float64)
        return np.asarray(np.asarray(self.origin_px) + self.px_per_mm * xy, dtype=np.float64)

    # -- raster ---------------------------------------------------------------------------
    def render_png(self, with_text: bool = True) -> NDArray[np.uint8]:
        """The printable board, uint8 greyscale, ``image_size_px`` with white margins and its
        parameters written in the bottom margin."""
        sq = round(self.square_mm * self.px_per_mm)
        nx, ny = self.squares
        inner = self._board.generateImage((nx * sq, ny * sq), marginSize=0, borderBits=1)
        m = self.margin_px
        img = cv2.copyMakeBorder(inner, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
        if with_text:
            lines = [
                f"ChArUco {nx} x {ny} squares, square {self.square_mm:g} mm, marker "
                f"{self.marker_mm:g} mm, {self.dictionary}",
                f"{self.px_per_mm:g} px/mm ({self.px_per_mm * 25.4:.1f} dpi): print at 100%, "
                f"board {self.size_mm[0]:g} x {self.size_mm[1]:g} mm; lightslab board.yaml",
            ]
            scale = max(0.2, 0.04 * self.px_per_mm * min(self.margin_mm, 15.0) / 15.0 * 2.5)
            thick = max(1, round(scale * 2))
            y = inner.shape[0] + m + round(0.35 * m)
            for line in lines:
                cv2.putText(
                    img, line, (m, y), cv2.FONT_HERSHEY_SIMPLEX, scale, 0, thick, cv2.LINE_AA
                )
                y += round(0.3 * m)
        return img

    # -- yaml -----------------------------------------------------------------------------
    def to_yaml_dict(self) -> dict[str, Any]:
        return {
            "dictionary": self.dictionary,
            "squares": [self.squares[0], self.squares[1]],
            "square_mm": float(self.square_mm),
            "marker_mm": float(self.marker_mm),
            "px_per_mm": float(self.px_per_mm),
            "origin_px": [float(self.origin_px[0]), float(self.origin_px[1])],
            "margin_mm": float(self.margin_mm),
            "legacy_pattern": bool(self.legacy_pattern),
            "corners": [self.squares[0] - 1, self.squares[1] - 1],
            "image_size_px": list(self.image_size_px),
        }


def write_board(spec: BoardSpec, out: str | Path) -> tuple[Path, Path]:
    """Write the printable board (``.png`` or ``.pdf``, at true scale) and ``board.yaml``
    next to it. A PDF also gets the PNG it embeds (``out`` with ``.png``), which is the
    raster ``board.yaml``'s pixel coordinates refer to. Returns ``(image, yaml)`` paths."""
    from PIL import Image

    p = Path(out)
    suffix = p.suffix.lower()
    if suffix not in (".png", ".pdf"):
        raise BoardError(f"{p}: the board is written as .png or .pdf")
    p.parent.mkdir(parents=True, exist_ok=True)
    img = spec.render_png()
    dpi = spec.px_per_mm * 25.4
    png = p.with_suffix(".png")
    Image.fromarray(img).save(png, dpi=(dpi, dpi))
    if suffix == ".pdf":
        # Pillow embeds the raster with its resolution, so the page is the board's true
        # size (a 1-bit image: crisp edges at any printer resolution).
        Image.fromarray(img).save(p, "PDF", resolution=dpi)
    yml = p.parent / "board.yaml"
    d = spec.to_yaml_dict()
    d["image"] = png.name
    yml.write_text(yaml.safe_dump(d, sort_keys=False))
    return p, yml


class BoardFile(BaseModel):
    """``board.yaml`` as written by :func:`write_board` (and ``lightslab board``): the
    :class:`BoardSpec` parameters plus values derived from them (``origin_px``,
    ``corners``, ``image_size_px``), which must match, and the printed ``image``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    dictionary: str
    squares: tuple[int, int]
    square_mm: float
    marker_mm: float
    px_per_mm: float = 10.0
    margin_mm: float = 15.0
    legacy_pattern: bool = False
    origin_px: tuple[float, float] | None = None
    corners: tuple[int, int] | None = None
    image_size_px: tuple[int, int] | None = None
    image: str | None = None

    def spec(self) -> BoardSpec:
        return BoardSpec(squares=self.squares, square_mm=self.square_mm,
                         marker_mm=self.marker_mm, px_per_mm=self.px_per_mm,
                         margin_mm=self.margin_mm, dictionary=self.dictionary,
                         legacy_pattern=self.legacy_pattern)

    @model_validator(mode="after")
    def _consistent(self) -> BoardFile:
        try:
            spec = self.spec()
        except BoardError as exc:
            raise FieldError(((exc.field,) if exc.field else (), str(exc))) from None
        derived: dict[str, tuple[float, ...]] = {
            "origin_px": spec.origin_px, "image_size_px": spec.image_size_px,
            "corners": (spec.squares[0] - 1, spec.squares[1] - 1)}
        for key, expected in derived.items():
            got = getattr(self, key)
            if got is not None and not np.allclose(got, expected):
                raise FieldError(((key,), f"{list(got)} does not match the board's other "
                                  f"parameters (expected {list(expected)})"))
        return self


def load_board(path: str | Path) -> BoardSpec:
    """Read ``board.yaml``; every problem names ``file:line:column`` and the key."""
    p = Path(path)
    if not p.is_file():
        raise BoardError(f"{p}: no such board file")
    return load_yaml_model(p, BoardFile, error=BoardError).spec()
