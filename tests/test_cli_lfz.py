"""``.lfz`` wherever a light field is accepted: render, orbit, info, export, depth, mipmap.

A small four-slab sphere field (with a depth channel) is compressed once, in two modes
(ordered VQ: the paper's tiles; predictive VQ: cells); each command's output from the
``.lfz`` is compared with the same command on the decompressed store (the same decoded
samples and depth, so results are equal), and the read paths are checked never to
decompress the whole field.
"""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from typer.testing import CliRunner

from lightslab.cli import _open, app
from lightslab.cli._open import SourceViews, open_any, streaming_field
from lightslab.compression import CompressionSettings, compress_lightfield, decompress, load_lfz
from lightslab.lightfield import (
    AnalyticScene,
    LightField,
    PinholeCamera,
    SlabDepth,
    VQSource,
    four_slab_box,
    look_at,
    open_lightfield,
    save_lightfield,
)
from lightslab.lightfield.formats import FormatError, read_image

runner = CliRunner()
MODES = ("nearest", "uv", "uvst", "depth")


def _field() -> LightField:
    slabs = four_slab_box(half_uv=4, uv_n=4, st_n=16)
    scene = AnalyticScene().add_sphere([0, 0, 0], 0.8, freq=2.0)
    depth = []
    for k, s in enumerate(slabs):  # a ramp plus a step, as real disparity is
        ramp = np.linspace(-1.0, 1.5, s.shape[3], dtype=np.float32)
        disp = np.broadcast_to(ramp, s.shape).copy() + 0.25 * k
        disp[..., : s.shape[2] // 2, :] += 0.5
        conf = np.where(np.arange(s.shape[3]) % 3 == 0, 0.2, 1.0).astype(np.float32)
        depth.append(SlabDepth(disp, np.broadcast_to(conf, s.shape).copy()))
    return LightField(slabs, [scene.sample_slab(s) for s in slabs], depth=depth)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``ordered.lfz`` and ``predictive.lfz`` and their decompressed stores."""
    d = tmp_path_factory.mktemp("lfz")
    lf = _field()
    out: dict[str, Path] = {}
    for name, s in (
        ("ordered", CompressionSettings(mode="ordered", codebook=64, niter=3)),
        ("predictive", CompressionSettings(mode="predictive", codebook=16, niter=2,
                                           ref_spacing=2, ref_quality=101, pred_block=8)),
    ):
        path = d / f"{name}.lfz"
        compress_lightfield(lf, path, s)
        save_lightfield(decompress(path), d / f"{name}.lf", progress=False)
        out[name], out[f"{name}_store"] = path, d / f"{name}.lf"
    cam = PinholeCamera(30, 30, 15.5, 11.5, 32, 24, look_at([0.5, 0.3, 3.0], [0, 0, 0]))
    cam.save(d / "cam.json")
    out["cam"] = d / "cam.json"
    return out


def _ok(args: list[str]) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.output


def _layout_line(path: Path) -> str:
    return f"{path}: .lfz read in place (mode "


@pytest.fixture
def no_full_decode(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any full decompression of a VQ source fails the test."""

    def refuse(*_: object, **__: object) -> None:
        raise AssertionError("a full decompression of the .lfz")

    for name in ("decode_slab", "decode_slab_packed", "to_lightfield"):
        monkeypatch.setattr(VQSource, name, refuse)


# -- render ------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["ordered", "predictive"])
def test_render_uv_and_camera_each_mode_equal_store(
    files: dict[str, Path], tmp_path: Path, kind: str, no_full_decode: None
) -> None:
    lfz, store = files[kind], files[f"{kind}_store"]
    layout = load_lfz(lfz).fetch_layout
    assert layout == ("paper_2222" if kind == "ordered" else "cells_2x2")
    for mode in MODES:
        for view in (["--uv", "1.5", "1.25", "--slab", "2"], ["--camera", str(files["cam"])]):
            a, b = tmp_path / f"a_{mode}.png", tmp_path / f"b_{mode}.png"
            text = _ok(["render", str(lfz), *view, "--mode", mode, "--out", str(a)])
            assert _layout_line(lfz) + kind in text and f"layout {layout}" in text
            _ok(["render", str(store), *view, "--mode", mode, "--out", str(b)])
            img, ref = iio.imread(a), iio.imread(b)
            assert img.max() > 0
            np.testing.assert_array_equal(img, ref, err_msg=f"{kind} {mode} {view[0]}")


def test_render_refocus_aperture_equal_store(files: dict[str, Path], tmp_path: Path) -> None:
    args = ["--uv", "1.5", "1.5", "--disparity", "0.5", "--aperture", "3"]
    _ok(["render", str(files["ordered"]), *args, "--out", str(tmp_path / "a.png")])
    _ok(["render", str(files["ordered_store"]), *args, "--out", str(tmp_path / "b.png")])
    np.testing.assert_array_equal(iio.imread(tmp_path / "a.png"), iio.imread(tmp_path / "b.png"))


def test_render_mipmap_from_lfz_builds_it_in_memory(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "m.png"
    text = _ok(["render", str(files["ordered"]), "--camera", str(files["cam"]), "--mipmap",
                "--out", str(out)])
    assert "holds no mipmap; building one in memory" in text
    _ok(["render", str(files["ordered_store"]), "--camera", str(files["cam"]), "--mipmap",
         "--out", str(tmp_path / "s.png")])
    np.testing.assert_array_equal(iio.imread(out), iio.imread(tmp_path / "s.png"))


def test_render_depth_without_depth_channel_is_refused(tmp_path: Path) -> None:
    lf = _field()
    path = tmp_path / "plain.lfz"
    compress_lightfield(LightField(lf.slabs, lf.samples), path,
                        CompressionSettings(mode="ordered", codebook=16, niter=2))
    out = tmp_path / "x.png"
    res = runner.invoke(app, ["render", str(path), "--uv", "1", "1", "--mode", "depth",
                              "--out", str(out)])
    assert res.exit_code == 2 and "has no depth channel" in res.output
    assert not out.exists()


# -- orbit ------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["uvst", "depth"])
def test_orbit_equal_store(files: dict[str, Path], tmp_path: Path, mode: str,
                           no_full_decode: None) -> None:
    a, b = tmp_path / "a.gif", tmp_path / "b.gif"
    args = ["--frames", "3", "--size", "24", "--mode", mode]
    text = _ok(["orbit", str(files["predictive"]), *args, "--out", str(a)])
    assert _layout_line(files["predictive"]) in text and "3 frames" in text
    _ok(["orbit", str(files["predictive_store"]), *args, "--out", str(b)])
    fa, fb = iio.imread(a), iio.imread(b)
    assert fa.shape[0] == 3 and fa.max() > 0
    np.testing.assert_array_equal(fa, fb)


# -- info -------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["ordered", "predictive"])
def test_info_text_and_json(files: dict[str, Path], kind: str, no_full_decode: None) -> None:
    lfz = files[kind]
    info = json.loads(_ok(["info", str(lfz), "--json"]))
    size = lfz.stat().st_size
    assert info["kind"] == "lfz" and info["path"] == str(lfz)
    assert info["settings"]["mode"] == kind and info["container_version"] == 4
    assert info["n_slabs"] == 4 and info["n_images"] == 64 and info["missing_images"] == 0
    assert info["file_bytes"] == size == info["disk_bytes"]
    assert info["ratio"] == pytest.approx(info["sample_bytes"] / size)
    assert info["psnr_db"] is not None and info["psnr_db"] > 10  # a busy 16 x 16 st texture
    assert info["depth_slabs"] == [0, 1, 2, 3] and info["verified"] is True
    assert info["layout"] == ("paper_2222" if kind == "ordered" else "cells_2x2")
    kinds = {row["section"]: row for row in info["sections"]}
    want = {"codebooks", "indices", "depth"} | (
        {"reference views", "prediction entries"} if kind == "predictive" else set())
    assert set(kinds) == want and kinds["depth"]["count"] == 64
    assert kinds["indices"]["count"] == len(info["stages"]) * 4
    # header + sections + the 12-byte trailer are the whole file
    assert info["header_bytes"] + sum(r["stored_bytes"] for r in info["sections"]) + 12 == size
    assert (info["prediction"] is None) == (kind == "ordered")
    text = _ok(["info", str(lfz)])
    assert f"mode {kind}" in text and f"layout: {info['layout']}" in text
    assert f"ratio {info['ratio']:.1f}:1" in text and f"PSNR {info['psnr_db']:.2f} dB" in text
    assert "reference views" in text if kind == "predictive" else "prediction:" not in text
    assert "depth: slabs [0, 1, 2, 3]" in text and "codebooks" in text


# -- export -----------------------------------------------------------------------------------
def _images(folder: Path) -> dict[str, np.ndarray]:
    return {str(p.relative_to(folder)): read_image(p)[0] for p in sorted(folder.rglob("*"))
            if p.suffix in (".png", ".jpg", ".tif")}


@pytest.mark.parametrize("fmt,image_format", [("stanford", "png"), ("stanford", "jpg"),
                                              ("lightpack", "tif"), ("lightpack", "png")])
def test_export_equal_store(files: dict[str, Path], tmp_path: Path, fmt: str, image_format: str,
                            no_full_decode: None) -> None:
    slab = ["--slab", "1"] if fmt == "stanford" else []
    a, b = tmp_path / "a", tmp_path / "b"
    args = ["--format", fmt, "--image-format", image_format, *slab, "--no-progress"]
    text = _ok(["export", str(files["ordered"]), *args, "--out", str(a)])
    assert _layout_line(files["ordered"]) in text
    _ok(["export", str(files["ordered_store"]), *args, "--out", str(b)])
    ia, ib = _images(a), _images(b)
    assert len(ia) == 16 * (1 if fmt == "stanford" else 4) and ia.keys() == ib.keys()
    for name in ia:
        np.testing.assert_array_equal(ia[name], ib[name], err_msg=name)
    if fmt == "lightpack":
        assert (a / "lightfield.lid").read_text() == (b / "lightfield.lid").read_text()


def test_export_raw_capture_formats_refused(files: dict[str, Path], tmp_path: Path) -> None:
    for fmt in ("nerfstudio", "colmap"):
        res = runner.invoke(app, ["export", str(files["ordered"]), "--format", fmt,
                                  "--out", str(tmp_path / fmt)])
        assert res.exit_code == 2 and "raw captures" in res.output and ".lfz" in res.output
        assert not (tmp_path / fmt).exists()


def test_source_views_decode_per_view(files: dict[str, Path], no_full_decode: None,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    src = load_lfz(files["predictive"])
    lf = open_lightfield(files["predictive_store"])
    views = SourceViews(src, 2)
    assert views.shape == (4, 4, 16, 16, 3) and len(views) == 4
    ref = np.asarray(lf.samples[2])
    np.testing.assert_array_equal(views[1, 3], ref[1, 3])
    np.testing.assert_array_equal(views[-1, 0], ref[3, 0])
    np.testing.assert_array_equal(views[2], ref[2])
    monkeypatch.setattr(_open, "FETCH_CHUNK_SAMPLES", 600)  # 2 views a batch, 1 left over
    np.testing.assert_array_equal(views[3], ref[3])
    np.testing.assert_array_equal(views[0, 1, 5], ref[0, 1, 5])
    with pytest.raises(IndexError):
        views[4, 0]
    field = streaming_field(src)
    assert len(field.samples) == 4 and field.depth is None
    np.testing.assert_array_equal(field.samples[2][1, 3], ref[1, 3])


# -- depth and mipmap ---------------------------------------------------------------------------
def test_depth_from_lfz_writes_a_store(files: dict[str, Path], tmp_path: Path) -> None:
    lfz = files["ordered"]
    res = runner.invoke(app, ["depth", str(lfz)])
    assert res.exit_code == 2 and "--out STORE" in res.output
    res = runner.invoke(app, ["depth", str(lfz), "--out", str(tmp_path / "d.lfz")])
    assert res.exit_code == 2 and "store folder" in res.output
    out = tmp_path / "d.lf"
    text = _ok(["depth", str(lfz), "--slab", "0", "--knob", "n_steps=5",
                "--knob", "aggregation=box", "--out", str(out)])
    assert _layout_line(lfz) in text and "depth of slab(s) 0 stored" in text
    back = open_lightfield(out)
    store = open_lightfield(files["ordered_store"])
    for k in range(4):  # the decoded samples, and the file's depth of the other slabs
        np.testing.assert_array_equal(np.asarray(back.samples[k]), np.asarray(store.samples[k]))
    assert back.depth is not None and store.depth is not None
    assert all(d is not None for d in back.depth)
    d0, s0 = back.depth[0], store.depth[0]
    assert d0 is not None and s0 is not None and not np.array_equal(d0.disparity, s0.disparity)
    d1, s1 = back.depth[1], store.depth[1]
    assert d1 is not None and s1 is not None
    np.testing.assert_array_equal(d1.disparity, s1.disparity)


def test_mipmap_on_lfz_refused(files: dict[str, Path]) -> None:
    res = runner.invoke(app, ["mipmap", str(files["ordered"])])
    assert res.exit_code == 2 and "holds no mipmap" in res.output


# -- bad input ----------------------------------------------------------------------------------
def _bad_files(files: dict[str, Path], d: Path) -> list[Path]:
    data = files["ordered"].read_bytes()
    trunc, flip = d / "trunc.lfz", d / "flip.lfz"
    trunc.write_bytes(data[: len(data) // 2])
    b = bytearray(data)
    b[len(b) // 2] ^= 0x40
    flip.write_bytes(bytes(b))
    named = d / "noext"  # the magic, not the name, says .lfz
    named.write_bytes(data[:100])
    return [trunc, flip, named]


def test_corrupt_lfz_one_line_exit_2_nothing_written(files: dict[str, Path], tmp_path: Path) -> None:
    for bad in _bad_files(files, tmp_path):
        out = tmp_path / "out"
        for args in (
            ["render", str(bad), "--uv", "1", "1", "--out", str(out) + ".png"],
            ["render", str(bad), "--camera", str(files["cam"]), "--out", str(out) + ".png"],
            ["orbit", str(bad), "--frames", "2", "--out", str(out) + ".gif"],
            ["info", str(bad)],
            ["info", str(bad), "--json"],
            ["export", str(bad), "--format", "stanford", "--slab", "0", "--out", str(out)],
            ["export", str(bad), "--format", "lightpack", "--out", str(out)],
            ["depth", str(bad), "--out", str(out)],
        ):
            res = runner.invoke(app, args)
            assert res.exit_code == 2, (args, res.output)
            lines = [ln for ln in res.output.splitlines() if ln.strip()]
            assert len(lines) == 1 and lines[0].startswith("error:"), (args, res.output)
            assert str(bad) in lines[0] and "Traceback" not in res.output
            assert not list(tmp_path.glob("out*")), args


def test_open_any_says_what_is_accepted(tmp_path: Path) -> None:
    (tmp_path / "x.txt").write_text("hello")
    for p in (tmp_path / "x.txt", tmp_path / "missing"):
        with pytest.raises(FormatError, match=r"\.lfz file, a store folder, a lightpack \.lid"):
            open_any(p)
    res = runner.invoke(app, ["render", str(tmp_path / "x.txt"), "--uv", "0", "0", "--out",
                              str(tmp_path / "o.png")])
    assert res.exit_code == 2 and ".lfz file" in res.output


@pytest.mark.parametrize("cmd", ["render", "orbit", "info", "export", "depth"])
def test_help_names_lfz(cmd: str) -> None:
    res = runner.invoke(app, [cmd, "--help"])
    assert res.exit_code == 0 and ".lfz" in res.output
