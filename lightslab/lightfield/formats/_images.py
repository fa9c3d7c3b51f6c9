"""Reading and writing the image files of light field formats, with errors naming the file.

Conventions
-----------
* Every image is returned as ``(H, W, 3)`` uint8 RGB, rows top-first, columns left-first,
  exactly the pixel order of the file (``img[row, col]``). That is the order of the st image
  of a slab sample array.
* Alpha is dropped after reading; :func:`read_image` reports whether the file had it.
  TIFF samples are taken as stored: lightpack's TIFFs carry *associated* (premultiplied)
  alpha, so the stored colour is already the colour composited over black, the
  background of those sets. (PIL would un-premultiply them, so TIFFs are read with
  OpenCV.)
* Grey images are replicated to three channels. Only 8-bit images are accepted.
* Suffixes: ``.png``, ``.jpg``/``.jpeg``, ``.tif``/``.tiff``, SGI ``.rgb``/``.rgba``/``.sgi``/
  ``.bw`` (read only).
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

from .._errors import LightslabError
from .._lightfield import LightField
from .._slab import LightSlab
from .._store import LightFieldStore, check_store_target, progress_bar
from .._types import U8

#: Suffixes :func:`read_image` understands (lower case, with the dot).
READABLE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".rgb", ".rgba", ".sgi", ".bw")
#: Suffixes :func:`write_image_file` writes.
WRITABLE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")
_SGI_SUFFIXES = (".rgb", ".rgba", ".sgi", ".bw")


class FormatError(LightslabError, ValueError):
    """A light field file that cannot be used; the message names the file (and line)."""


def _to_rgb(arr: NDArray[Any], path: Path, bgr: bool) -> tuple[U8, bool]:
    """Any 8-bit grey/RGB/RGBA array to (H, W, 3) RGB; returns ``(rgb, had_alpha)``."""
    if arr.dtype != np.uint8:
        raise FormatError(f"{path}: only 8-bit images are supported, this one is {arr.dtype}")
    if arr.ndim == 2:
        return np.ascontiguousarray(np.repeat(arr[:, :, None], 3, axis=2)), False
    if arr.ndim != 3 or arr.shape[2] not in (1, 2, 3, 4):
        raise FormatError(f"{path}: unsupported image layout {arr.shape}")
    channels = arr.shape[2]
    had_alpha = channels in (2, 4)
    if channels <= 2:
        return np.ascontiguousarray(np.repeat(arr[:, :, :1], 3, axis=2)), had_alpha
    rgb = arr[:, :, 2::-1] if bgr else arr[:, :, :3]
    return np.ascontiguousarray(rgb), had_alpha


def read_image(path: str | Path) -> tuple[U8, bool]:
    """Read one image file as ``((H, W, 3) uint8 RGB, had_alpha)``.

    Raises :class:`FormatError` naming the file when it is missing, unreadable, corrupt or
    truncated, or of an unsupported kind.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in READABLE_SUFFIXES:
        raise FormatError(
            f"{p}: unsupported image type {suffix!r} (supported: {', '.join(READABLE_SUFFIXES)})"
        )
    if not p.is_file():
        raise FormatError(f"{p}: image file not found")
    if suffix in (".tif", ".tiff"):
        # OpenCV keeps associated-alpha samples as stored (see the module docstring).
        raw = np.fromfile(p, dtype=np.uint8)
        arr = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED) if raw.size else None
        if arr is None:
            raise FormatError(f"{p}: corrupt or unreadable TIFF image")
        return _to_rgb(arr, p, bgr=True)
    try:
        with Image.open(p) as im:
            im.load()  # decodes fully; a truncated file raises here
            if im.mode == "P":  # palette: expand (keeping transparency as alpha)
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
            elif im.mode == "1":
                im = im.convert("L")
            elif im.mode not in ("L", "LA", "RGB", "RGBA"):
                raise FormatError(f"{p}: unsupported image mode {im.mode!r} (need 8-bit)")
            arr = np.asarray(im)
    except FormatError:
        raise
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise FormatError(f"{p}: corrupt or unreadable image ({exc})") from exc
    return _to_rgb(arr, p, bgr=False)


def write_image_file(path: str | Path, img: U8, jpeg_quality: int = 95) -> None:
    """Write ``(H, W, 3)`` uint8 RGB to ``path``; the suffix picks the format.

    PNG and TIFF are lossless (TIFF: LZW); JPEG uses ``jpeg_quality``. The file is written
    to a temporary name first and renamed, so a crash never leaves half an image.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in WRITABLE_SUFFIXES:
        raise FormatError(
            f"{p}: cannot write {suffix!r} images (supported: {', '.join(WRITABLE_SUFFIXES)})"
        )
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise FormatError(f"{p}: expected an (H, W, 3) uint8 image, got {a.shape} {a.dtype}")
    params: list[int] = []
    if suffix in (".jpg", ".jpeg"):
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    ok, buf = cv2.imencode(suffix, np.ascontiguousarray(a[:, :, ::-1]), params)
    if not ok:
        raise FormatError(f"{p}: could not encode the image")
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = p.with_name(f".{p.name}.partial")
    tmp_path.write_bytes(buf.tobytes())
    os.replace(tmp_path, p)


@dataclass(frozen=True)
class ImageRef:
    """One image file to become sample image ``samples[k][iv, iu]``."""

    k: int
    iv: int
    iu: int
    path: Path
    #: Text naming where the image was asked for (``"unit4.lid:24"``) for error messages.
    origin: str = ""
    #: Where the expected image size was stated, e.g. ``"unit4.lid:57"`` (SAMPLES_ST).
    size_origin: str = ""


@dataclass
class ImportPlan:
    """What an importer found: the geometry, the metadata and the image files to read.

    ``images`` lists every ``(k, iv, iu)`` exactly once. Reading happens in
    :meth:`iter_images` (checked against each slab's ``st_samples``), so an importer can
    stream images into a store without holding them all.
    """

    slabs: list[LightSlab]
    metadata: dict[str, Any]
    images: list[ImageRef]
    background_rgb: tuple[int, int, int] = (0, 0, 0)
    #: Slab indices whose images had an alpha channel (filled while reading).
    alpha_slabs: set[int] = field(default_factory=set)

    def iter_images(self) -> Iterator[tuple[ImageRef, U8]]:
        """Yield ``(ref, rgb)``; raises :class:`FormatError` naming the image on a problem.

        Images are decoded by a few threads (the decoders release the GIL), in order.
        """
        workers = max(1, min(4, os.cpu_count() or 1))
        ahead = 4 * workers  # bounded read-ahead: memory stays small for big sets
        with ThreadPoolExecutor(max_workers=workers) as pool:
            futures: deque[Future[tuple[U8, bool]]] = deque()
            refs = iter(self.images)
            for ref in itertools.islice(refs, ahead):
                futures.append(pool.submit(read_image, ref.path))
            for ref in self.images:
                fut = futures.popleft()
                nxt = next(refs, None)
                if nxt is not None:
                    futures.append(pool.submit(read_image, nxt.path))
                try:
                    img, had_alpha = fut.result()
                except FormatError as exc:
                    for f in futures:
                        f.cancel()
                    where = f"{ref.origin}: " if ref.origin else ""
                    raise FormatError(f"{where}{exc}") from exc
                if had_alpha:
                    self.alpha_slabs.add(ref.k)
                want = self.slabs[ref.k].shape[2:]
                if img.shape[:2] != want:
                    for f in futures:
                        f.cancel()
                    where = f"{ref.size_origin}: " if ref.size_origin else ""
                    raise FormatError(
                        f"{where}inconsistent sample counts: expected images of "
                        f"{want[1]} x {want[0]} (S x T) pixels but {ref.path} is "
                        f"{img.shape[1]} x {img.shape[0]}"
                    )
                yield ref, img

    def to_lightfield(self, progress: bool = True) -> LightField:
        """Read every image into memory."""
        samples = [np.zeros((*slab.shape, 3), dtype=np.uint8) for slab in self.slabs]
        with progress_bar(len(self.images), "reading images", progress) as advance:
            for ref, img in self.iter_images():
                samples[ref.k][ref.iv, ref.iu] = img
                advance()
        return LightField(
            slabs=list(self.slabs),
            samples=samples,
            metadata=self.finish_metadata(),
            background_rgb=self.background_rgb,
        )

    def to_store(
        self, path: str | Path, overwrite: bool = False, progress: bool = True
    ) -> LightFieldStore:
        """Stream every image into a new store at ``path``.

        The store is built under a temporary name beside ``path`` and renamed into place
        only when complete, so a failed import never destroys an existing store.
        """
        target = Path(path)
        replace_old = check_store_target(target, overwrite)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp_path = target.with_name(f".{target.name}.partial-{os.getpid()}")
        if tmp_path.exists():
            shutil.rmtree(tmp_path)
        try:
            store = LightFieldStore.create(
                tmp_path, self.slabs, self.metadata, self.background_rgb, overwrite=True
            )
            with progress_bar(len(self.images), f"importing into {target.name}", progress) as adv:
                rows: dict[tuple[int, int], dict[int, U8]] = {}
                for ref, img in self.iter_images():
                    # Whole uv rows go to zarr together (much faster than image by image).
                    row = rows.setdefault((ref.k, ref.iv), {})
                    row[ref.iu] = img
                    nu = self.slabs[ref.k].shape[1]
                    if len(row) == nu:
                        block = np.stack([row[iu] for iu in range(nu)])
                        store.write_row(ref.k, ref.iv, block, flush=False)
                        del rows[(ref.k, ref.iv)]
                    adv()
                for (k, iv), row in rows.items():
                    for iu, img in row.items():
                        store.write_image(k, iv, iu, img, flush=False)
            store.update_metadata(self.finish_metadata(), flush=False)
            store.flush()
            if store.missing_images():
                k, iv, iu = store.missing_images()[0]
                raise FormatError(f"{target}: importer left image ({k}, {iv}, {iu}) unwritten")
        except BaseException:
            shutil.rmtree(tmp_path, ignore_errors=True)
            raise
        if replace_old:
            shutil.rmtree(target)
        elif target.exists():
            target.rmdir()  # an empty directory
        os.replace(tmp_path, target)
        return LightFieldStore.open(target)

    def finish_metadata(self) -> dict[str, Any]:
        """Metadata plus what reading learnt (which slabs had alpha, now dropped)."""
        md = json.loads(json.dumps(self.metadata))
        md.setdefault("source", {})["alpha_dropped_slabs"] = sorted(self.alpha_slabs)
        return md


def write_image_files(
    items: Iterable[tuple[Path, U8]],
    total: int,
    description: str,
    jpeg_quality: int = 95,
    progress: bool = True,
) -> list[Path]:
    """Write many images with a few threads (encoders release the GIL) and a progress bar."""
    workers = max(1, min(4, os.cpu_count() or 1))
    written: list[Path] = []
    with (
        ThreadPoolExecutor(max_workers=workers) as pool,
        progress_bar(total, description, progress) as advance,
    ):
        pending: deque[Future[None]] = deque()
        for path, img in items:
            pending.append(pool.submit(write_image_file, path, img, jpeg_quality))
            written.append(path)
            while len(pending) > 4 * workers:
                pending.popleft().result()
                advance()
        while pending:
            pending.popleft().result()
            advance()
    return written


def image_name_suffix(image_format: str) -> str:
    """``"png"``/``"tif"``/``"jpg"`` (with or without dot, any case) -> ``".png"`` etc."""
    s = "." + image_format.lower().lstrip(".")
    if s not in WRITABLE_SUFFIXES:
        raise FormatError(f"unknown image format {image_format!r} (choose png, jpg or tif)")
    return s

