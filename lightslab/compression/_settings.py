"""Compression settings and the named modes.

Modes
-----
* ``paper``: Levoy & Hanrahan's pipeline exactly: one VQ stage on RGB tiles (default
  2x2x2x2, 48-d), codebook trained by k-means on a random ``train_fraction`` of the tiles,
  fixed-size indices padded to whole bytes, gzip/zstd over the raw little-endian index
  array and the codebook.
* ``ordered``: as ``paper``, plus a codebook ordered along its first principal axis (so
  neighbouring tiles get numerically close indices) and indices stored as byte planes
  (all high bytes, then all low bytes) before the entropy coder. Decodes identically to
  the same codebook unordered; only the file shrinks.
* ``ycc``: ``ordered`` with the codebook trained on a luma/chroma (BT.601 YCbCr) form of
  each tile with chroma averaged over 2 x 2 st samples, weighted to approximate RGB MSE;
  codewords are converted back to RGB per sample before storage, so a fetch is unchanged.
* ``residual``: two-stage residual VQ (``codebook`` then ``codebook2`` on what stage 1
  left), ordered codebooks and byte planes. A fetch reads two indices and two codewords.

* ``predictive``: every view predicted from a few reference views (one per
  ``ref_spacing`` x ``ref_spacing`` views, WebP-coded at ``ref_quality``, 101 = lossless), shifted by a
  disparity chosen per block of ``pred_block_uv`` x ``pred_block_uv`` views and
  ``pred_block`` x ``pred_block`` st pixels (|d| <= ``max_disparity`` st px per uv step,
  quarter-pixel steps); what the prediction misses is VQ-coded by ``codebook`` on
  ``tile``. A fetch reads one block entry, four reference pixels and one codeword, or,
  where the decoder holds every phase of the references prefiltered, a block pointer, one
  reference pixel and one codeword: still O(1). See
  :mod:`lightslab.lightfield.sources`. ``phase_step`` 2 (or 4) rounds every view's shift
  to half (or whole) pixels: four (or one) prefiltered phases per reference for the
  decoder to hold, instead of sixteen, for a little prediction quality.
* ``warp``: ``predictive`` without the residual: every sample is its block's shifted
  reference pixel. Its one stage is a single all-zero codeword that the decoder skips, so
  a fetch reads a block pointer and one prefiltered reference pixel, like the paper's
  two loads. The fastest high-ratio mode, but its quality stops where the prediction
  stops (occlusions, non-Lambertian surfaces).

Every mode may set ``rd_lambda`` > 0: entropy-constrained encoding, each tile takes the
codeword minimising squared error + ``rd_lambda`` x its code length in bits (see
:func:`~._vqcodec.rd_select`); decoding is unchanged.

Every mode may add ``shear`` (``"auto"`` or a disparity in st pixels per uv step): tiles
sheared along a focal plane (see :mod:`lightslab.lightfield.sources`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

from lightslab.lightfield import Tile

Mode = Literal["paper", "ordered", "ycc", "residual", "predictive", "warp"]
MODES: tuple[str, ...] = ("paper", "ordered", "ycc", "residual", "predictive", "warp")
Entropy = Literal["zstd", "gzip", "xz", "ppmd"]
ENTROPY_CODERS: tuple[str, ...] = ("zstd", "gzip", "xz", "ppmd")


@dataclass(frozen=True)
class CompressionSettings:
    """Everything that determines a ``.lfz`` file (same settings + data -> same bytes).

    ``tile`` is ``(V, U, T, S)`` samples along ``(iv, iu, row, col)``; ``codebook`` the number
    of codewords (1..65,536) of the first stage, ``codebook2`` of the residual stage.
    ``train_fraction`` of the tiles (at least ``4 * codebook`` tiles, or all of them) are
    drawn with ``seed`` to train k-means for ``niter`` iterations. ``search``: nearest
    codeword search when encoding (see :func:`~._vqcodec.nearest`); ``chunk_tiles``: tiles
    per encoding task. ``shear`` is ``None``
    (paper), ``"auto"`` (estimated per slab) or a disparity in st pixels per uv step.
    """

    mode: Mode = "paper"
    tile: Tile = (2, 2, 2, 2)
    codebook: int = 16384
    codebook2: int = 256
    train_fraction: float = 0.05
    entropy: Entropy = "zstd"
    level: int = 19
    niter: int = 10
    seed: int = 0
    shear: str | float | None = None
    chunk_tiles: int = 1 << 16
    search: Literal["auto", "exact", "ivf"] = "auto"
    ref_spacing: int = 8
    ref_quality: int = 90
    pred_block: int = 4
    pred_block_uv: int = 4
    max_disparity: float = 8.0
    rd_lambda: float = 0.0
    phase_step: int | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; choose one of {', '.join(MODES)}")
        if self.entropy not in ENTROPY_CODERS:
            raise ValueError(f"unknown entropy coder {self.entropy!r}; use one of "
                             f"{', '.join(ENTROPY_CODERS)}")
        for name, k in (("codebook", self.codebook), ("codebook2", self.codebook2)):
            if not 1 <= int(k) <= 65536:
                raise ValueError(f"{name} must hold 1..65536 codewords, got {k}")
        if not 0.0 < self.train_fraction <= 1.0:
            raise ValueError(f"train_fraction must lie in (0, 1], got {self.train_fraction}")
        if len(self.tile) != 4 or min(self.tile) < 1:
            raise ValueError(f"tile must be four sizes >= 1, got {self.tile}")
        if isinstance(self.shear, str) and self.shear != "auto":
            raise ValueError(f"shear must be None, 'auto' or a number, got {self.shear!r}")
        if self.ref_spacing < 1:
            raise ValueError(f"ref_spacing must be >= 1 view, got {self.ref_spacing}")
        if not 1 <= self.ref_quality <= 101:
            raise ValueError(f"ref_quality must lie in 1..100 (lossy WebP) or be 101 "
                             f"(lossless), got {self.ref_quality}")
        for name, b in (("pred_block", self.pred_block), ("pred_block_uv", self.pred_block_uv)):
            if b < 1 or b & (b - 1):
                raise ValueError(f"{name} must be a power of two, got {b}")
        if not 0.0 <= self.max_disparity <= 31.75:
            raise ValueError(f"max_disparity must lie in 0..31.75 st px per uv step, "
                             f"got {self.max_disparity}")
        if not 0.0 <= self.rd_lambda < 1e9:
            raise ValueError(f"rd_lambda must be >= 0, got {self.rd_lambda}")
        if self.predicts and self.shear is not None:
            raise ValueError(f"{self.mode} mode aligns views by its own disparities; drop shear")
        if self.phase_step not in (None, 1, 2, 4):
            raise ValueError(f"phase_step must be 1, 2 or 4 quarter pixels (or None: "
                             f"automatic), got {self.phase_step}")

    @property
    def phase(self) -> int:
        """The prediction's phase step: ``phase_step``, or automatically 2 (half pixels)
        for ``warp``, whose speed rests on holding few phases, and 1 (quarter pixels, the
        best prediction) for ``predictive``."""
        if self.phase_step is not None:
            return self.phase_step
        return 2 if self.mode == "warp" else 1

    @property
    def predicts(self) -> bool:
        """Modes that predict views from references (``predictive``, ``warp``)."""
        return self.mode in ("predictive", "warp")

    @property
    def stage_codebooks(self) -> tuple[int, ...]:
        return (self.codebook, self.codebook2) if self.mode == "residual" else (self.codebook,)

    @property
    def n_disp(self) -> int:
        """Disparities the predictive mode searches: quarter pixels in +-max_disparity."""
        return 2 * round(4 * self.max_disparity) + 1

    @property
    def ordered(self) -> bool:
        return self.mode != "paper"

    def with_(self, **kw: Any) -> CompressionSettings:
        return replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["tile"] = list(self.tile)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CompressionSettings:
        d = dict(d)
        d["tile"] = tuple(int(x) for x in d["tile"])
        return cls(**d)
