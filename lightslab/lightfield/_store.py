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

Optional, derived from the images (and dropped from the manifest when an image of the slab
is written again)::

      depth0/ depth1/ ...    per slab with a depth channel (:class:`SlabDepth`): zarr arrays
                             ``disparity`` and ``confidence``, float32 (NV, NU, NT, NS),
                             chunks (1, 1, NT, NS), zstd
      mipmap/                4D mipmap levels (``lightslab.viewer.build_mipmap``): one uint8
                             array ``uvA_stB_slabK`` (NV', NU', NT', NS', 3) per level and slab

The manifest ``lightfield.json`` holds ``format`` (``"lightslab-store"``),
``format_version``, ``slabs`` (each :meth:`LightSlab.to_dict`), ``background_rgb``,
``metadata`` (provenance: the importer, source path, anything JSON-serialisable),
``checksum_algorithm`` (``"sha256"``) and ``checksums``: per slab an ``NV x NU`` nested
list holding, for each image written, the hex sha256 of its ``(NT, NS, 3)`` uint8 samples
in C order (rows top-first), or ``null`` while it has not been written. Optional keys:
``depth`` (per slab ``null`` or the sha256 of its disparity and confidence float32 bytes, C
order, the sha256 of the checksum table it was computed from, and its disparity range) and
``mipmap`` (its levels: uv and st level, the level's slabs and per-slab sha256, plus the
digests of the images it was built from; a stale mipmap is ignored). Stores without them
(older ones) open with no depth and no mipmap.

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

from ._depthchannel import SlabDepth
from ._errors import LightslabError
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


class StoreError(LightslabError, ValueError):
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
        self._invalidate_derived(k)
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
        self._invalidate_derived(k)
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

    def to_lightfield(
        self, verify: bool = True, allow_missing: bool = False, depth: bool = True
    ) -> LightField:
        """Load everything into memory as a :class:`LightField` (numpy samples), with the
        depth channel unless ``depth=False`` (a corrupt depth then cannot stop a re-run of
        ``lightslab depth``)."""
        samples = [
            self.read_slab(k, verify=verify, allow_missing=allow_missing)
            for k in range(len(self.slabs))
        ]
        lf = LightField(
            slabs=list(self.slabs),
            samples=samples,
            metadata=self.metadata,
            background_rgb=self.background_rgb,
            depth=self.read_all_depth(verify=verify) if depth else None,
        )
        # where it came from: lightslab.viewer's mipmap=True looks for a stored mipmap here
        lf.__dict__["_store_path"] = self.path
        return lf

    # -- depth channel (optional, per slab) ------------------------------------------------
    def _images_digest(self, k: int) -> str:
        """sha256 of slab ``k``'s image checksum table: what derived data was computed from."""
        return hashlib.sha256(json.dumps(self._manifest["checksums"][k]).encode()).hexdigest()

    def _depth_table(self) -> list[Any]:
        table = self._manifest.get("depth")
        if not isinstance(table, list) or len(table) != len(self.slabs):
            table = [None] * len(self.slabs)
        return table

    def depth_dir(self, k: int) -> Path:
        """Folder of slab ``k``'s depth arrays (``disparity``, ``confidence``)."""
        return self.path / f"depth{k}"

    def has_depth(self, k: int | None = None) -> bool:
        """Whether slab ``k`` (or, with None, any slab) has a current depth channel."""
        table = self._depth_table()
        if k is None:
            return any(e is not None for e in table)
        self._check_slab(k)
        return table[k] is not None

    def write_depth(self, k: int, depth: SlabDepth) -> None:
        """Store slab ``k``'s depth (float32 disparity and confidence, ``(NV, NU, NT, NS)``).

        Crash safe: the arrays are written under a temporary name, the old entry is dropped
        from the manifest, the folder renamed into place, then the new entry (checksums of
        both arrays and of the images it was computed from) recorded. An interrupted write
        leaves the old depth, no depth, or the new depth; never a half-written one.
        """
        if self.mode != "r+":
            raise StoreError(f"{self.path}: opened read-only; cannot write depth")
        self._check_slab(k)
        if not isinstance(depth, SlabDepth):
            raise StoreError(f"{self.path}: depth of slab {k} must be a SlabDepth")
        want = self.slabs[k].shape
        disp = np.ascontiguousarray(depth.disparity, dtype=np.float32)
        conf = np.ascontiguousarray(depth.confidence, dtype=np.float32)
        if disp.shape != want:
            raise StoreError(
                f"{self.path}: depth of slab {k} has shape {disp.shape}, expected {want} "
                "(NV, NU, NT, NS)"
            )
        nt, ns = want[2:]
        for stale in self.path.glob(f".depth{k}.tmp-*"):  # left by a killed write
            shutil.rmtree(stale, ignore_errors=True)
        tmp = self.path / f".depth{k}.tmp-{os.getpid()}"
        group = zarr.open_group(tmp, mode="w", zarr_format=3)
        for name, arr in (("disparity", disp), ("confidence", conf)):
            a = group.create_array(
                name,
                shape=want,
                chunks=(1, 1, nt, ns),
                dtype="float32",
                fill_value=0.0,
                compressors=[ZstdCodec(level=3)],
                dimension_names=("iv", "iu", "row", "col"),
                config={"write_empty_chunks": True},  # every chunk on disk: checkable
            )
            with _write_all_chunks():
                a[...] = arr
        table = self._depth_table()
        table[k] = None
        self._manifest["depth"] = table
        self._dirty = True
        self.flush()
        final = self.depth_dir(k)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        table[k] = {
            "disparity_sha256": hashlib.sha256(disp.tobytes()).hexdigest(),
            "confidence_sha256": hashlib.sha256(conf.tobytes()).hexdigest(),
            "images_sha256": self._images_digest(k),
            "disparity_range": [float(np.nanmin(disp)), float(np.nanmax(disp))]
            if disp.size
            else [0.0, 0.0],
        }
        self._dirty = True
        self.flush()

    def read_depth(self, k: int, verify: bool = True) -> SlabDepth | None:
        """Slab ``k``'s depth, or None when it has none; checked against its checksums."""
        self._check_slab(k)
        entry = self._depth_table()[k]
        if entry is None:
            return None
        folder = self.depth_dir(k)
        out = []
        for name in ("disparity", "confidence"):
            try:
                arr = np.asarray(zarr.open_array(folder / name, mode="r")[...], dtype=np.float32)
            except Exception as exc:  # zarr raises several kinds
                raise StoreError(
                    f"{self.path}: {name} of slab {k}'s depth ({folder / name}) cannot be read "
                    f"({exc}); run `lightslab depth` again"
                ) from exc
            if arr.shape != self.slabs[k].shape or (
                verify and hashlib.sha256(arr.tobytes()).hexdigest() != entry[f"{name}_sha256"]
            ):
                raise StoreError(
                    f"{self.path}: {name} of slab {k}'s depth fails its checksum (corrupt: "
                    f"{folder / name}); run `lightslab depth` again"
                )
            out.append(arr)
        return SlabDepth(out[0], out[1])

    def read_all_depth(self, verify: bool = True) -> list[SlabDepth | None] | None:
        """Every slab's depth (None entries where a slab has none), or None without any."""
        if not self.has_depth():
            return None
        return [self.read_depth(k, verify) for k in range(len(self.slabs))]

    def _invalidate_derived(self, k: int) -> None:
        # New images make slab k's depth and the mipmap stale: drop their entries (their
        # folders are replaced by the next write).
        table = self._manifest.get("depth")
        if isinstance(table, list) and k < len(table) and table[k] is not None:
            table[k] = None
            self._dirty = True
        if self._manifest.get("mipmap") is not None:
            self._manifest["mipmap"] = None
            self._dirty = True

    # -- mipmap (optional, built by lightslab.viewer.build_mipmap) -------------------------
    @property
    def mipmap_dir(self) -> Path:
        return self.path / "mipmap"

    def mipmap_levels(self) -> list[tuple[int, int, list[LightSlab]]] | None:
        """``(uv_level, st_level, slabs)`` of every stored mipmap level, or None (no mipmap,
        or one computed from images that have since been rewritten)."""
        entry = self._manifest.get("mipmap")
        if not isinstance(entry, dict):
            return None
        digests = [self._images_digest(k) for k in range(len(self.slabs))]
        if entry.get("images_sha256") != digests:
            return None
        try:
            return [
                (int(lv["uv"]), int(lv["st"]), [LightSlab.from_dict(d) for d in lv["slabs"]])
                for lv in entry["levels"]
            ]
        except (GeometryError, KeyError, TypeError, ValueError) as exc:
            raise StoreError(f"{self.path}: bad mipmap table in the manifest ({exc})") from exc

    @property
    def mipmap_attrs(self) -> dict[str, Any]:
        entry = self._manifest.get("mipmap")
        return dict(entry.get("attrs", {})) if isinstance(entry, dict) else {}

    def write_mipmap(
        self,
        levels: Sequence[tuple[int, int, Sequence[LightSlab], Sequence[NDArray[np.uint8]]]],
        attrs: dict[str, Any] | None = None,
    ) -> None:
        """Store mipmap levels ``(uv_level, st_level, slabs, samples)`` (one uint8
        ``(NV', NU', NT', NS', 3)`` array per slab) under ``mipmap/``, crash safe like
        :meth:`write_depth` (temporary folder, renamed into place, then the manifest)."""
        if self.mode != "r+":
            raise StoreError(f"{self.path}: opened read-only; cannot write a mipmap")
        for stale in self.path.glob(".mipmap.tmp-*"):  # left by a killed write
            shutil.rmtree(stale, ignore_errors=True)
        tmp = self.path / f".mipmap.tmp-{os.getpid()}"
        group = zarr.open_group(tmp, mode="w", zarr_format=3)
        table = []
        for a, b, slabs, samples in levels:
            sums = []
            for k, (slab, arr) in enumerate(zip(slabs, samples, strict=True)):
                data = np.ascontiguousarray(arr, dtype=np.uint8)
                if data.shape != (*slab.shape, 3):
                    raise StoreError(
                        f"{self.path}: mipmap level (uv {a}, st {b}) slab {k} has shape "
                        f"{data.shape}, expected {(*slab.shape, 3)}"
                    )
                nt, ns = slab.shape[2:]
                z = group.create_array(
                    f"uv{a}_st{b}_slab{k}",
                    shape=data.shape,
                    chunks=(1, 1, nt, ns, 3),
                    dtype="uint8",
                    fill_value=0,
                    compressors=[ZstdCodec(level=1)],
                    config={"write_empty_chunks": True},
                )
                with _write_all_chunks():
                    z[...] = data
                sums.append(hashlib.sha256(data.tobytes()).hexdigest())
            table.append({"uv": int(a), "st": int(b), "slabs": [s.to_dict() for s in slabs],
                          "sha256": sums})
        self._manifest["mipmap"] = None
        self._dirty = True
        self.flush()
        if self.mipmap_dir.exists():
            shutil.rmtree(self.mipmap_dir)
        os.replace(tmp, self.mipmap_dir)
        self._manifest["mipmap"] = {
            "levels": table,
            "attrs": json.loads(json.dumps(attrs or {})),
            "images_sha256": [self._images_digest(k) for k in range(len(self.slabs))],
        }
        self._dirty = True
        self.flush()

    def read_mipmap_level(self, a: int, b: int, verify: bool = True) -> list[NDArray[np.uint8]]:
        """The samples of mipmap level (uv ``a``, st ``b``), one array per slab, checked."""
        entry = self._manifest.get("mipmap")
        levels = entry.get("levels", []) if isinstance(entry, dict) else []
        match = [lv for lv in levels if lv.get("uv") == a and lv.get("st") == b]
        if not match:
            raise StoreError(f"{self.path}: no mipmap level (uv {a}, st {b})")
        out = []
        for k, want in enumerate(match[0]["sha256"]):
            p = self.mipmap_dir / f"uv{a}_st{b}_slab{k}"
            try:
                data = np.asarray(zarr.open_array(p, mode="r")[...], dtype=np.uint8)
            except Exception as exc:  # zarr raises several kinds
                raise StoreError(f"{self.path}: mipmap array {p} cannot be read ({exc})") from exc
            if verify and hashlib.sha256(data.tobytes()).hexdigest() != want:
                raise StoreError(f"{self.path}: mipmap array {p} fails its checksum (corrupt)")
            out.append(data)
        return out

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
        for k, d in enumerate(lf.depth or []):
            if d is not None:
                store.write_depth(k, d)
    return store
