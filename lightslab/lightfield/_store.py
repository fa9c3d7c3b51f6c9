"""On-disk light field store: a zarr v3 directory plus a JSON manifest.

Layout
------
::

    LF/                      the store (a directory)
      lightfield.json        the manifest (see below)
      zarr.json              zarr v3 root group
      slab0/ slab1/ ...      one zarr array per slab, shape (NV, NU, NT, NS, 3) uint8,
                             chunks (1, 1, NT, NS, 3): one st image per chunk, zstd
                             compressed; chunk files at ``slabK/c/IV/IU/0/0/0``

The manifest ``lightfield.json`` holds ``format`` (``"lightslab-store"``),
``format_version``, ``slabs`` (each :meth:`LightSlab.to_dict`), ``background_rgb``,
``metadata`` (provenance: the importer, source path, anything JSON-serialisable),
``checksum_algorithm`` (``"sha256"``) and ``checksums``: per slab an ``NV x NU`` nested
list holding, for each image written, the hex sha256 of its ``(NT, NS, 3)`` uint8 samples
in C order (rows top-first), or ``null`` while it has not been written.

Sample layout and conventions are those of :mod:`lightslab.lightfield._slab`:
``samples[k][iv, iu, row, col, channel]``, RGB.

Crash safety: an image's chunk is written before its checksum is recorded, and the
manifest is replaced atomically (written to a temporary file, fsynced, then
``os.replace``-d over the old one). A crash therefore leaves either the old or the new
manifest, never a torn one; an image whose checksum is missing is reported by
:meth:`LightFieldStore.missing_images` and can simply be written again (a scan resumes).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import zarr
from numpy.typing import NDArray
from zarr.codecs import ZstdCodec

from ._lightfield import LightField
from ._quad import GeometryError
from ._slab import LightSlab

MANIFEST_NAME = "lightfield.json"
STORE_FORMAT = "lightslab-store"
STORE_FORMAT_VERSION = 1
CHECKSUM_ALGORITHM = "sha256"

#: Show a progress bar when at least this many images are written or read.
PROGRESS_MIN_IMAGES = 64


def _write_all_chunks() -> Any:
    # Every written image gets its chunk file, all-zero ones too (skips zarr's emptiness
    # scan, and a deleted chunk file then reads as corrupt rather than as black).
    return zarr.config.set({"array.write_empty_chunks": True})


class StoreError(ValueError):
    """A store that cannot be used as asked; the message names the store (and image)."""


def image_checksum(img: NDArray[np.uint8]) -> str:
    """Hex sha256 of an image's uint8 samples in C order."""
    return hashlib.sha256(np.ascontiguousarray(img, dtype=np.uint8).tobytes()).hexdigest()


def _array_name(k: int) -> str:
    return f"slab{k}"


@contextlib.contextmanager
def progress_bar(total: int, description: str, enabled: bool = True) -> Iterator[Any]:
    """A rich progress bar on stderr; yields a callable ``advance(n=1)``.

    Disabled (a no-op) when ``enabled`` is False or ``total < PROGRESS_MIN_IMAGES``.
    """
    if not enabled or total < PROGRESS_MIN_IMAGES:
        yield lambda n=1: None
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as bar:
        task = bar.add_task(description, total=total)
        yield lambda n=1: bar.advance(task, n)


def _write_json_atomic(path: Path, obj: dict[str, Any]) -> None:
    """Write JSON to ``path`` so that a crash leaves the old file or the new one."""
    tmp_path = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    data = json.dumps(obj, indent=1).encode()
    with open(tmp_path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp_path, path)


def check_store_target(path: str | Path, overwrite: bool) -> bool:
    """Check that a new store may be made at ``path``; True if an old store must go first.

    Raises :class:`StoreError` when ``path`` is a file, a non-empty directory that is not
    a store (never deleted), or a store and ``overwrite`` is False.
    """
    p = Path(path)
    if not p.exists():
        return False
    if not p.is_dir():
        raise StoreError(f"{p}: exists and is not a directory")
    if not any(p.iterdir()):
        return False
    if not (p / MANIFEST_NAME).is_file():
        raise StoreError(
            f"{p}: exists, is not empty and is not a light field store; refusing to replace it"
        )
    if not overwrite:
        raise StoreError(f"{p}: a light field store exists here (use overwrite / --overwrite)")
    return True


class LightFieldStore:
    """A light field store on disk, opened for reading or appending.

    Make one with :meth:`create` or :meth:`open`; do not call the constructor directly.
    Writes with ``flush=False`` keep their checksums in memory until :meth:`flush` (or the
    end of a ``with`` block); use that for bulk writes, and the default ``flush=True``
    for a scan that must survive a crash after every image.
    """

    def __init__(
        self,
        path: Path,
        manifest: dict[str, Any],
        slabs: list[LightSlab],
        group: zarr.Group,
        mode: Literal["r", "r+"],
    ) -> None:
        self.path = path
        self._manifest = manifest
        self.slabs = slabs
        self._group = group
        self.mode = mode
        self._dirty = False

    # -- making and opening ----------------------------------------------------------------
    @classmethod
    def create(
        cls,
        path: str | Path,
        slabs: Sequence[LightSlab],
        metadata: dict[str, Any] | None = None,
        background_rgb: Sequence[int] = (0, 0, 0),
        overwrite: bool = False,
    ) -> LightFieldStore:
        """Create an empty store for ``slabs`` at ``path`` (a directory).

        An existing store there is replaced only with ``overwrite=True``; a non-empty
        directory that is not a store is never deleted.
        """
        p = Path(path)
        slabs = list(slabs)
        if not slabs:
            raise StoreError(f"{p}: a light field needs at least one slab")
        for slab in slabs:
            if not isinstance(slab, LightSlab):
                raise StoreError(f"{p}: slabs must be LightSlab objects, got {type(slab)}")
        metadata = dict(metadata or {})
        try:
            json.dumps(metadata)
        except (TypeError, ValueError) as exc:
            raise StoreError(f"{p}: metadata must be JSON-serialisable ({exc})") from exc
        bg = tuple(int(c) for c in background_rgb)
        if len(bg) != 3 or any(not 0 <= c <= 255 for c in bg):
            raise StoreError(f"{p}: background_rgb must be three values 0..255, got {bg}")
        if check_store_target(p, overwrite):
            shutil.rmtree(p)
        p.mkdir(parents=True, exist_ok=True)
        group = zarr.open_group(p, mode="w", zarr_format=3)
        for k, slab in enumerate(slabs):
            nv, nu, nt, ns = slab.shape
            group.create_array(
                _array_name(k),
                shape=(nv, nu, nt, ns, 3),
                chunks=(1, 1, nt, ns, 3),
                dtype="uint8",
                fill_value=0,
                compressors=[ZstdCodec(level=1)],  # fast; these images barely compress
                dimension_names=("iv", "iu", "row", "col", "channel"),
                attributes={"slab_name": slab.name},
            )
        manifest: dict[str, Any] = {
            "format": STORE_FORMAT,
            "format_version": STORE_FORMAT_VERSION,
            "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "slabs": [slab.to_dict() for slab in slabs],
            "background_rgb": list(bg),
            "metadata": metadata,
            "checksum_algorithm": CHECKSUM_ALGORITHM,
            "checksums": [[[None] * slab.shape[1] for _ in range(slab.shape[0])] for slab in slabs],
        }
        store = cls(p, manifest, slabs, group, "r+")
        store._dirty = True
        store.flush()
        return store

    @classmethod
    def open(cls, path: str | Path, mode: Literal["r", "r+"] = "r+") -> LightFieldStore:
        """Open an existing store; ``mode="r+"`` (default) to append, ``"r"`` to read."""
        p = Path(path)
        mpath = p / MANIFEST_NAME
        if not p.is_dir():
            raise StoreError(f"{p}: no such light field store (not a directory)")
        if not mpath.is_file():
            raise StoreError(f"{p}: not a light field store (no {MANIFEST_NAME})")
        try:
            manifest = json.loads(mpath.read_text())
        except json.JSONDecodeError as exc:
            raise StoreError(
                f"{mpath}:{exc.lineno}: manifest is not valid JSON ({exc.msg})"
            ) from exc
        except (OSError, UnicodeDecodeError) as exc:
            raise StoreError(f"{mpath}: cannot read the manifest ({exc})") from exc
        if not isinstance(manifest, dict) or manifest.get("format") != STORE_FORMAT:
            raise StoreError(f"{mpath}: not a {STORE_FORMAT} manifest")
        version = manifest.get("format_version")
        if not isinstance(version, int) or version > STORE_FORMAT_VERSION:
            raise StoreError(
                f"{mpath}: store format version {version!r} is newer than this software "
                f"reads ({STORE_FORMAT_VERSION})"
            )
        for key in ("slabs", "checksums", "metadata", "background_rgb"):
            if key not in manifest:
                raise StoreError(f"{mpath}: manifest lacks {key!r}")
        try:
            slabs = [LightSlab.from_dict(d) for d in manifest["slabs"]]
        except (GeometryError, KeyError, TypeError, ValueError) as exc:
            raise StoreError(f"{mpath}: bad slab geometry in the manifest ({exc})") from exc
        try:
            group = zarr.open_group(p, mode=mode, zarr_format=3)
        except Exception as exc:  # zarr raises several kinds
            raise StoreError(f"{p}: cannot open the zarr group ({exc})") from exc
        for k, slab in enumerate(slabs):
            name = _array_name(k)
            try:
                arr = group[name]
            except KeyError as exc:
                raise StoreError(f"{p}: array {name} for slab {k} is missing") from exc
            want = (*slab.shape, 3)
            if not isinstance(arr, zarr.Array) or tuple(arr.shape) != want:
                raise StoreError(f"{p}: array {name} does not have shape {want}")
            sums = manifest["checksums"]
            if (
                k >= len(sums)
                or len(sums[k]) != slab.shape[0]
                or any(len(row) != slab.shape[1] for row in sums[k])
            ):
                raise StoreError(f"{mpath}: checksum table of slab {k} does not match its grid")
        return cls(p, manifest, slabs, group, mode)

    # -- properties ------------------------------------------------------------------------
    @property
    def manifest(self) -> dict[str, Any]:
        """The manifest as a JSON-like dict (a copy)."""
        return json.loads(json.dumps(self._manifest))

    @property
    def metadata(self) -> dict[str, Any]:
        return json.loads(json.dumps(self._manifest["metadata"]))

    @property
    def background_rgb(self) -> tuple[int, int, int]:
        r, g, b = (int(c) for c in self._manifest["background_rgb"])
        return (r, g, b)

    @property
    def format_version(self) -> int:
        return int(self._manifest["format_version"])

    @property
    def n_images(self) -> int:
        return int(sum(s.shape[0] * s.shape[1] for s in self.slabs))

    def array(self, k: int) -> zarr.Array:
        """The zarr array of slab ``k``, shape ``(NV, NU, NT, NS, 3)``."""
        self._check_slab(k)
        arr = self._group[_array_name(k)]
        assert isinstance(arr, zarr.Array)
        return arr

    def chunk_path(self, k: int, iv: int, iu: int) -> Path:
        """File holding image ``(k, iv, iu)`` (absent while unwritten)."""
        return self.path / _array_name(k) / "c" / str(iv) / str(iu) / "0" / "0" / "0"

    def image_name(self, k: int, iv: int, iu: int) -> str:
        return f"image (slab {k}, iv {iv}, iu {iu}) of store {self.path}"

    # -- writing ---------------------------------------------------------------------------
    def _check_slab(self, k: int) -> None:
        if not (isinstance(k, int | np.integer) and 0 <= k < len(self.slabs)):
            raise StoreError(f"{self.path}: no slab {k} (the store has {len(self.slabs)})")

    def _check_index(self, k: int, iv: int, iu: int) -> None:
        self._check_slab(k)
        nv, nu = self.slabs[k].shape[:2]
        if not (0 <= iv < nv and 0 <= iu < nu):
            raise StoreError(
                f"{self.path}: image (iv {iv}, iu {iu}) is outside slab {k}'s {nv} x {nu} "
                "(NV x NU) grid"
            )

    def write_image(
        self, k: int, iv: int, iu: int, img: NDArray[np.uint8], flush: bool = True
    ) -> None:
        """Write the st image of uv sample ``(iv, iu)`` of slab ``k``.

        ``img`` must be ``(NT, NS, 3)`` uint8, rows top-first. The chunk is written, then
        the checksum is recorded; with ``flush=True`` the manifest is saved at once.
        """
        if self.mode != "r+":
            raise StoreError(f"{self.path}: opened read-only; cannot write images")
        self._check_index(k, iv, iu)
        a = np.asarray(img)
        nt, ns = self.slabs[k].shape[2:]
        if a.shape != (nt, ns, 3):
            raise StoreError(
                f"{self.image_name(k, iv, iu)}: image has shape {a.shape}, expected "
                f"({nt}, {ns}, 3) (NT, NS, RGB)"
            )
        if a.dtype != np.uint8:
            raise StoreError(f"{self.image_name(k, iv, iu)}: image dtype is {a.dtype}, need uint8")
        with _write_all_chunks():
            self.array(k)[iv, iu] = a
        self._manifest["checksums"][k][iv][iu] = image_checksum(a)
        self._dirty = True
        if flush:
            self.flush()

    def write_row(self, k: int, iv: int, imgs: NDArray[np.uint8], flush: bool = True) -> None:
        """Write all ``NU`` images of uv row ``iv`` at once: ``imgs`` is ``(NU, NT, NS, 3)``.

        Faster than ``NU`` calls of :meth:`write_image` (zarr writes the chunks together).
        """
        if self.mode != "r+":
            raise StoreError(f"{self.path}: opened read-only; cannot write images")
        self._check_index(k, iv, 0)
        a = np.asarray(imgs)
        nu, nt, ns = self.slabs[k].shape[1:]
        if a.shape != (nu, nt, ns, 3) or a.dtype != np.uint8:
            raise StoreError(
                f"{self.path}: row {iv} of slab {k} has shape {a.shape} {a.dtype}, expected "
                f"({nu}, {nt}, {ns}, 3) uint8 (NU, NT, NS, RGB)"
            )
        with _write_all_chunks():
            self.array(k)[iv] = a
        self._manifest["checksums"][k][iv] = [image_checksum(img) for img in a]
        self._dirty = True
        if flush:
            self.flush()

    def update_metadata(self, updates: dict[str, Any], flush: bool = True) -> None:
        """Merge ``updates`` into the metadata (top-level keys replaced)."""
        if self.mode != "r+":
            raise StoreError(f"{self.path}: opened read-only; cannot change metadata")
        try:
            json.dumps(updates)
        except (TypeError, ValueError) as exc:
            raise StoreError(f"{self.path}: metadata must be JSON-serialisable ({exc})") from exc
        self._manifest["metadata"].update(json.loads(json.dumps(updates)))
        self._dirty = True
        if flush:
            self.flush()

    def flush(self) -> None:
        """Save the manifest atomically if anything changed."""
        if self._dirty and self.mode == "r+":
            _write_json_atomic(self.path / MANIFEST_NAME, self._manifest)
            self._dirty = False

    def __enter__(self) -> LightFieldStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.flush()

    # -- reading ---------------------------------------------------------------------------
    def has_image(self, k: int, iv: int, iu: int) -> bool:
        self._check_index(k, iv, iu)
        return self._manifest["checksums"][k][iv][iu] is not None

    def missing_images(self) -> list[tuple[int, int, int]]:
        """``(k, iv, iu)`` of every image not written yet, in slab, row, column order."""
        out: list[tuple[int, int, int]] = []
        for k, table in enumerate(self._manifest["checksums"]):
            for iv, row in enumerate(table):
                out.extend((k, iv, iu) for iu, c in enumerate(row) if c is None)
        return out

    @property
    def is_complete(self) -> bool:
        return not self.missing_images()

    def _read_one(self, k: int, iv: int, iu: int) -> NDArray[np.uint8]:
        try:
            return np.asarray(self.array(k)[iv, iu], dtype=np.uint8)
        except StoreError:
            raise
        except Exception as exc:  # codec errors come in several kinds
            raise StoreError(
                f"{self.image_name(k, iv, iu)}: chunk cannot be decoded ({exc}); the file "
                f"{self.chunk_path(k, iv, iu)} is corrupt"
            ) from exc

    def _verify_image(self, k: int, iv: int, iu: int, img: NDArray[np.uint8]) -> None:
        want = self._manifest["checksums"][k][iv][iu]
        if want is None:
            raise StoreError(f"{self.image_name(k, iv, iu)} was never written (missing)")
        if not self.chunk_path(k, iv, iu).is_file():
            raise StoreError(
                f"{self.image_name(k, iv, iu)}: its chunk file {self.chunk_path(k, iv, iu)} "
                "is missing (deleted?)"
            )
        if image_checksum(img) != want:
            raise StoreError(
                f"{self.image_name(k, iv, iu)}: checksum mismatch, the stored samples are "
                f"corrupt (chunk file {self.chunk_path(k, iv, iu)})"
            )

    def read_image(self, k: int, iv: int, iu: int, verify: bool = True) -> NDArray[np.uint8]:
        """The ``(NT, NS, 3)`` image of ``(k, iv, iu)``, checked against its checksum."""
        self._check_index(k, iv, iu)
        img = self._read_one(k, iv, iu)
        if verify:
            self._verify_image(k, iv, iu, img)
        return img

    def read_slab(
        self, k: int, verify: bool = True, allow_missing: bool = False
    ) -> NDArray[np.uint8]:
        """All samples of slab ``k`` as a numpy ``(NV, NU, NT, NS, 3)`` array."""
        self._check_slab(k)
        nv, nu = self.slabs[k].shape[:2]
        try:
            data = np.asarray(self.array(k)[...], dtype=np.uint8)
        except Exception:
            # Find and name the image whose chunk does not decode.
            data = np.empty((*self.slabs[k].shape, 3), dtype=np.uint8)
            for iv in range(nv):
                for iu in range(nu):
                    data[iv, iu] = self._read_one(k, iv, iu)
        if verify or not allow_missing:
            for iv in range(nv):
                for iu in range(nu):
                    if self._manifest["checksums"][k][iv][iu] is None:
                        if allow_missing:
                            continue
                        raise StoreError(
                            f"{self.image_name(k, iv, iu)} was never written (missing); "
                            f"{len(self.missing_images())} images are missing in all"
                        )
                    if verify:
                        self._verify_image(k, iv, iu, data[iv, iu])
        return data

    def to_lightfield(self, verify: bool = True, allow_missing: bool = False) -> LightField:
        """Load everything into memory as a :class:`LightField` (numpy samples)."""
        samples = [
            self.read_slab(k, verify=verify, allow_missing=allow_missing)
            for k in range(len(self.slabs))
        ]
        return LightField(
            slabs=list(self.slabs),
            samples=samples,
            metadata=self.metadata,
            background_rgb=self.background_rgb,
        )

    def disk_bytes(self) -> int:
        """Bytes the store occupies on disk (all files)."""
        return int(sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file()))


def open_lightfield(
    path: str | Path, verify: bool = True, allow_missing: bool = False
) -> LightField:
    """Load a store into memory; with ``verify`` every image's checksum is checked.

    Raises :class:`StoreError` naming the image (slab, iv, iu) and the store when an
    image is corrupt or missing (unless ``allow_missing``, which leaves zeros there).
    """
    return LightFieldStore.open(path, mode="r").to_lightfield(
        verify=verify, allow_missing=allow_missing
    )


def save_lightfield(
    lf: LightField, path: str | Path, overwrite: bool = False, progress: bool = True
) -> LightFieldStore:
    """Write a whole :class:`LightField` to a new store at ``path`` (progress bar on stderr)."""
    store = LightFieldStore.create(
        path, lf.slabs, metadata=lf.metadata, background_rgb=lf.background_rgb, overwrite=overwrite
    )
    total = sum(s.shape[0] * s.shape[1] for s in lf.slabs)
    with store, progress_bar(total, f"writing {Path(path).name}", progress) as advance:
        for k, slab in enumerate(lf.slabs):
            arr = lf.samples[k]
            for iv in range(slab.shape[0]):
                row = np.asarray(arr[iv])
                if row.ndim == 4 and row.shape[3] > 3:
                    row = row[..., :3]  # RGBA in memory: the store keeps RGB
                store.write_row(k, iv, np.ascontiguousarray(row), flush=False)
                advance(slab.shape[1])
    return store
