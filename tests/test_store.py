"""The zarr + JSON-manifest light field store: incremental writes, checksums, crash safety."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from lightslab.lightfield import (
    MANIFEST_NAME,
    LightField,
    LightFieldStore,
    LightSlab,
    Quad,
    StoreError,
    image_checksum,
    open_lightfield,
    save_lightfield,
)

UNIT = [[0, 0], [1, 0], [1, 1], [0, 1]]


def small_slab(nu: int = 4, nv: int = 3, ns: int = 10, nt: int = 6, name: str = "s") -> LightSlab:
    uv = Quad([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]], UNIT, name="uv")
    st = Quad([[-1, 1, 2, 1], [1, 1, 2, 1], [1, -1, 2, 1], [-1, -1, 2, 1]], UNIT, name="st")
    return LightSlab(uv, st, (nu, nv), (ns, nt), name=name)


def random_lf(seed: int = 0) -> LightField:
    rng = np.random.default_rng(seed)
    slabs = [small_slab(name="a"), small_slab(2, 2, 5, 7, name="b")]
    samples = [rng.integers(0, 256, (*s.shape, 3), dtype=np.uint8) for s in slabs]
    return LightField(
        slabs, samples, metadata={"source": {"format": "test"}}, background_rgb=(1, 2, 3)
    )


def test_save_open_round_trip(tmp_path: Path) -> None:
    lf = random_lf()
    path = tmp_path / "lf"
    save_lightfield(lf, path)
    back = open_lightfield(path)
    assert [s.to_dict() for s in back.slabs] == [s.to_dict() for s in lf.slabs]
    for a, b in zip(back.samples, lf.samples, strict=True):
        assert isinstance(a, np.ndarray) and a.dtype == np.uint8
        np.testing.assert_array_equal(a, b)
    assert back.metadata == lf.metadata
    assert back.background_rgb == (1, 2, 3)


def test_manifest_layout_and_checksums(tmp_path: Path) -> None:
    lf = random_lf()
    path = tmp_path / "lf"
    save_lightfield(lf, path)
    manifest = json.loads((path / MANIFEST_NAME).read_text())
    assert manifest["format"] == "lightslab-store"
    assert manifest["format_version"] == 1
    assert manifest["checksum_algorithm"] == "sha256"
    assert manifest["slabs"] == [s.to_dict() for s in lf.slabs]
    assert manifest["background_rgb"] == [1, 2, 3]
    img = lf.samples[1][1, 0]
    assert manifest["checksums"][1][1][0] == hashlib.sha256(img.tobytes()).hexdigest()
    assert image_checksum(img) == manifest["checksums"][1][1][0]
    # One zarr array per slab, one image per chunk.
    store = LightFieldStore.open(path, mode="r")
    arr = store.array(0)
    assert arr.shape == (3, 4, 6, 10, 3) and arr.chunks == (1, 1, 6, 10, 3)
    assert store.chunk_path(0, 2, 3).is_file()


def test_incremental_writes_missing_and_resume(tmp_path: Path) -> None:
    lf = random_lf(1)
    path = tmp_path / "scan"
    store = LightFieldStore.create(path, lf.slabs, metadata={"scan": "partial"})
    assert len(store.missing_images()) == 12 + 4
    store.write_image(0, 0, 0, lf.samples[0][0, 0])
    store.write_image(0, 2, 3, lf.samples[0][2, 3])
    store.write_image(1, 1, 1, lf.samples[1][1, 1])
    missing = store.missing_images()
    assert (0, 0, 0) not in missing and (0, 2, 3) not in missing and (1, 1, 1) not in missing
    assert len(missing) == 13
    assert missing[0] == (0, 0, 1)  # slab, row, column order
    del store  # the scan "stops"; every write was flushed

    with pytest.raises(StoreError, match=r"slab 0, iv 0, iu 1.*never written"):
        open_lightfield(path)
    partial = open_lightfield(path, allow_missing=True)
    np.testing.assert_array_equal(partial.samples[0][2, 3], lf.samples[0][2, 3])
    assert not partial.samples[0][0, 1].any()

    resumed = LightFieldStore.open(path)
    for k, iv, iu in resumed.missing_images():
        resumed.write_image(k, iv, iu, lf.samples[k][iv, iu])
    assert resumed.missing_images() == [] and resumed.is_complete
    back = open_lightfield(path)
    for a, b in zip(back.samples, lf.samples, strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.metadata == {"scan": "partial"}


def test_unflushed_writes_are_missing_after_a_crash(tmp_path: Path) -> None:
    lf = random_lf(2)
    path = tmp_path / "scan"
    store = LightFieldStore.create(path, lf.slabs)
    store.write_image(0, 0, 0, lf.samples[0][0, 0])
    store.write_image(0, 0, 1, lf.samples[0][0, 1], flush=False)  # chunk written, no manifest
    del store  # crash before flush
    reopened = LightFieldStore.open(path)
    assert (0, 0, 0) not in reopened.missing_images()
    assert (0, 0, 1) in reopened.missing_images()


def test_manifest_write_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    lf = random_lf(3)
    path = tmp_path / "scan"
    store = LightFieldStore.create(path, lf.slabs)
    store.write_image(0, 0, 0, lf.samples[0][0, 0])
    before = (path / MANIFEST_NAME).read_bytes()

    def crash(src: object, dst: object) -> None:
        raise OSError("simulated crash during rename")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        store.write_image(0, 0, 1, lf.samples[0][0, 1])
    monkeypatch.undo()
    # The old manifest is intact and valid; the interrupted image is simply missing.
    assert (path / MANIFEST_NAME).read_bytes() == before
    reopened = LightFieldStore.open(path)
    assert (0, 0, 1) in reopened.missing_images()
    assert (0, 0, 0) not in reopened.missing_images()


def _store_with_chunks(tmp_path: Path) -> tuple[LightField, Path]:
    lf = random_lf(4)
    path = tmp_path / "lf"
    save_lightfield(lf, path)
    return lf, path


@pytest.mark.parametrize(
    ("where", "why"), [("middle", "checksum mismatch"), ("header", "cannot be decoded")]
)
def test_flipped_bytes_in_chunk_are_detected(tmp_path: Path, where: str, why: str) -> None:
    _, path = _store_with_chunks(tmp_path)
    chunk = LightFieldStore.open(path).chunk_path(0, 1, 2)
    data = bytearray(chunk.read_bytes())
    start = len(data) // 2 if where == "middle" else 0  # the header holds zstd's magic
    for i in range(start, start + 4):
        data[i] ^= 0xFF
    chunk.write_bytes(bytes(data))
    with pytest.raises(StoreError, match=why) as err:
        open_lightfield(path)
    msg = str(err.value)
    assert "slab 0, iv 1, iu 2" in msg and str(path) in msg


def test_swapped_chunk_fails_checksum(tmp_path: Path) -> None:
    # A chunk that decodes fine but holds other samples: only the checksum can tell.
    _, path = _store_with_chunks(tmp_path)
    store = LightFieldStore.open(path)
    shutil.copyfile(store.chunk_path(0, 0, 0), store.chunk_path(0, 2, 1))
    with pytest.raises(StoreError, match=r"slab 0, iv 2, iu 1.*checksum mismatch") as err:
        open_lightfield(path)
    assert str(path) in str(err.value)
    with pytest.raises(StoreError, match="checksum mismatch"):
        store.read_image(0, 2, 1)
    # Without verification the (wrong) samples load.
    lf = open_lightfield(path, verify=False)
    np.testing.assert_array_equal(lf.samples[0][2, 1], lf.samples[0][0, 0])


def test_deleted_chunk_is_detected(tmp_path: Path) -> None:
    _, path = _store_with_chunks(tmp_path)
    LightFieldStore.open(path).chunk_path(1, 0, 1).unlink()
    with pytest.raises(StoreError, match=r"slab 1, iv 0, iu 1.*missing"):
        open_lightfield(path)


def test_black_image_round_trips(tmp_path: Path) -> None:
    slab = small_slab()
    store = LightFieldStore.create(tmp_path / "lf", [slab])
    for iv in range(3):
        for iu in range(4):
            store.write_image(0, iv, iu, np.zeros((6, 10, 3), np.uint8))
    lf = open_lightfield(tmp_path / "lf")
    assert not lf.samples[0].any()


def test_write_image_validates(tmp_path: Path) -> None:
    store = LightFieldStore.create(tmp_path / "lf", [small_slab()])
    good = np.zeros((6, 10, 3), np.uint8)
    with pytest.raises(StoreError, match=r"shape \(10, 6, 3\).*expected \(6, 10, 3\)"):
        store.write_image(0, 0, 0, np.zeros((10, 6, 3), np.uint8))
    with pytest.raises(StoreError, match="dtype is float64"):
        store.write_image(0, 0, 0, good.astype(np.float64))  # pyright: ignore[reportArgumentType]
    with pytest.raises(StoreError, match="outside slab 0"):
        store.write_image(0, 3, 0, good)
    with pytest.raises(StoreError, match="no slab 1"):
        store.write_image(1, 0, 0, good)
    ro = LightFieldStore.open(tmp_path / "lf", mode="r")
    with pytest.raises(StoreError, match="read-only"):
        ro.write_image(0, 0, 0, good)


def test_create_never_loses_data(tmp_path: Path) -> None:
    path = tmp_path / "lf"
    LightFieldStore.create(path, [small_slab()])
    with pytest.raises(StoreError, match="exists"):
        LightFieldStore.create(path, [small_slab()])
    LightFieldStore.create(path, [small_slab(2, 2)], overwrite=True)
    assert LightFieldStore.open(path).slabs[0].uv_samples == (2, 2)
    other = tmp_path / "photos"
    other.mkdir()
    (other / "keep.txt").write_text("precious")
    with pytest.raises(StoreError, match="not a light field store"):
        LightFieldStore.create(other, [small_slab()], overwrite=True)
    assert (other / "keep.txt").read_text() == "precious"
    with pytest.raises(StoreError, match="JSON-serialisable"):
        LightFieldStore.create(tmp_path / "x", [small_slab()], metadata={"a": object()})


def test_open_errors_name_the_store(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="no such light field store"):
        LightFieldStore.open(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(StoreError, match=f"{tmp_path / 'empty'}: not a light field store"):
        open_lightfield(tmp_path / "empty")
    path = tmp_path / "lf"
    LightFieldStore.create(path, [small_slab()])
    text = (path / MANIFEST_NAME).read_text().splitlines()
    text[3] = text[3] + " oops"
    (path / MANIFEST_NAME).write_text("\n".join(text))
    with pytest.raises(StoreError, match=rf"{MANIFEST_NAME}:4: manifest is not valid JSON"):
        LightFieldStore.open(path)


def test_update_metadata(tmp_path: Path) -> None:
    store = LightFieldStore.create(tmp_path / "lf", [small_slab()], metadata={"a": 1})
    store.update_metadata({"b": [1, 2]})
    assert LightFieldStore.open(tmp_path / "lf").metadata == {"a": 1, "b": [1, 2]}
