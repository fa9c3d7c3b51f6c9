"""Stanford archive and lightpack .lid importers/exporters, on the real sets and bad input."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from lightslab.lightfield import LightField, LightSlab, Quad, open_lightfield
from lightslab.lightfield.formats import (
    FormatError,
    load_lightfield,
    parse_lid,
    plan_lightpack,
    plan_stanford,
    read_image,
    read_lightpack,
    read_stanford,
    write_lightpack,
    write_stanford,
)

UNIT = [[0, 0], [1, 0], [1, 1], [0, 1]]


# -- shared imports of the real sets (once per session) ----------------------------------------
@pytest.fixture(scope="session")
def lego(lego_dir: Path) -> LightField:
    return read_stanford(lego_dir, progress=False)


@pytest.fixture(scope="session")
def dragon(dragon_lid: Path) -> LightField:
    return read_lightpack(dragon_lid, progress=False)


@pytest.fixture(scope="session")
def lego_png_export(lego: LightField, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lego_png")
    write_stanford(lego, out, image_format="png", progress=False)
    return out


# -- Stanford archive ---------------------------------------------------------------------------
def test_lego_import(lego: LightField, lego_dir: Path) -> None:
    assert len(lego.slabs) == 1
    slab = lego.slabs[0]
    assert slab.shape == (17, 17, 256, 256)
    assert lego.samples[0].shape == (17, 17, 256, 256, 3) and lego.samples[0].dtype == np.uint8
    # samples[iv, iu] is file out_RR_CC with RR = iv (row), CC = iu (column).
    name = next(lego_dir.glob("out_03_11_*.jpg"))
    np.testing.assert_array_equal(lego.samples[0][3, 11], np.asarray(Image.open(name)))
    # Parallax numbers from the names, and the source, are kept.
    y, x = (float(v) for v in re.findall(r"_(-?[\d.]+)", name.stem)[-2:])
    assert lego.metadata["stanford"]["parallax_yx"][3][11] == [y, x]
    assert lego.metadata["source"]["path"] == str(lego_dir.resolve())
    assert lego.metadata["source"]["format"] == "stanford"


def test_lego_geometry_is_the_documented_one(lego: LightField) -> None:
    slab = lego.slabs[0]
    # uv sample (iu, iv) at x = iu - 8, y = iv - 8 on z = 0 (grid steps).
    iuv = np.array([[0, 0], [16, 0], [5, 11], [16, 16]], dtype=float)
    X = slab.uv.tex_to_xyzw(slab.index_to_uv(iuv))
    np.testing.assert_allclose(X[:, :3] / X[:, 3:], np.c_[iuv - 8, np.zeros(4)], atol=1e-12)
    # st plane at z = 2 (N - 1) = 32; columns run along +x, rows along +y (down).
    cr = np.array([[0, 0], [255, 0], [0, 255]], dtype=float)
    P = slab.st.tex_to_xyzw(slab.index_to_st(cr))
    P = P[:, :3] / P[:, 3:]
    np.testing.assert_allclose(P[:, 2], 32.0)
    assert P[1, 0] > P[0, 0] and abs(P[1, 1] - P[0, 1]) < 1e-12
    assert P[2, 1] > P[0, 1] and abs(P[2, 0] - P[0, 0]) < 1e-12
    # Centred: pixel centres are symmetric about the z axis; square pixels.
    np.testing.assert_allclose(P[0, 0], -P[1, 0], atol=1e-12)
    np.testing.assert_allclose(P[1, 0] - P[0, 0], P[2, 1] - P[0, 1], atol=1e-12)
    # Field of view of about 44 degrees across.
    fov = 2 * np.degrees(np.arctan(abs(slab.st.corners_xyzw[0, 0]) / 32.0))
    assert 40 < fov < 48
    # A ray from a uv sample through a pixel centre maps back to those indices.
    o = X[2, :3] / X[2, 3]
    uvst, ok = slab.rays_to_uvst(o, P[1] - o)
    assert ok
    np.testing.assert_allclose(slab.uv_to_index(uvst[:2]), [5, 11], atol=1e-9)
    np.testing.assert_allclose(slab.st_to_index(uvst[2:]), [255, 0], atol=1e-9)


def test_lego_png_round_trip_is_exact(
    lego: LightField, lego_dir: Path, lego_png_export: Path
) -> None:
    names = sorted(p.stem for p in lego_png_export.glob("*.png"))
    assert names == sorted(p.stem for p in lego_dir.glob("*.jpg"))  # same Y_X numbers
    back = read_stanford(lego_png_export, progress=False)
    np.testing.assert_array_equal(back.samples[0], lego.samples[0])
    assert back.slabs[0].to_dict() == lego.slabs[0].to_dict()
    assert back.metadata["stanford"] == lego.metadata["stanford"]


def test_lego_jpg_export_is_close(lego: LightField, tmp_path: Path) -> None:
    # JPEG is lossy: a 3 x 3 corner of the grid is enough to check names and closeness.
    sub = LightField(
        [LightSlab(lego.slabs[0].uv, lego.slabs[0].st, (3, 3), (256, 256))],
        [lego.samples[0][:3, :3]],
    )
    files = write_stanford(sub, tmp_path, image_format="jpg", jpeg_quality=95, progress=False)
    assert len(files) == 9 and all(f.suffix == ".jpg" for f in files)
    back = read_stanford(tmp_path, progress=False)
    err = np.abs(back.samples[0].astype(int) - lego.samples[0][:3, :3]).mean()
    assert 0 < err < 3.0


def test_stanford_export_refuses_overwrite_and_multi_slab(
    lego: LightField, dragon: LightField, lego_png_export: Path, tmp_path: Path
) -> None:
    with pytest.raises(FormatError, match="already holds"):
        write_stanford(lego, lego_png_export, progress=False)
    with pytest.raises(FormatError, match="holds one slab; this light field has 4"):
        write_stanford(dragon, tmp_path / "d", progress=False)
    files = write_stanford(dragon, tmp_path / "d", slab=2, progress=False)
    assert len(files) == 16 and files[0].name == "out_00_00_0.000000_0.000000.png"
    back = read_stanford(tmp_path / "d", progress=False)
    np.testing.assert_array_equal(back.samples[0], dragon.samples[2])


def _tiny_stanford(d: Path, nv: int = 2, nu: int = 3, size: tuple[int, int] = (5, 4)) -> None:
    rng = np.random.default_rng(0)
    d.mkdir(parents=True, exist_ok=True)
    for r in range(nv):
        for c in range(nu):
            img = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
            Image.fromarray(img).save(d / f"out_{r:02d}_{c:02d}_{r * 1.5:.6f}_{-c:.6f}.png")


def test_stanford_bad_input(tmp_path: Path) -> None:
    d = tmp_path / "set"
    _tiny_stanford(d)
    lf = read_stanford(d, progress=False)
    assert lf.slabs[0].shape == (2, 3, 4, 5)
    # Missing image in the grid.
    miss = next(d.glob("out_01_01_*"))
    miss.unlink()
    with pytest.raises(FormatError, match=rf"{d}: missing image\(s\).*out_01_01"):
        plan_stanford(d)
    # Inconsistent image size.
    Image.fromarray(np.zeros((4, 6, 3), np.uint8)).save(d / "out_01_01_0_0.png")
    with pytest.raises(FormatError, match="inconsistent sample counts") as err:
        read_stanford(d, progress=False)
    assert "out_01_01_0_0.png" in str(err.value) and str(d) in str(err.value)
    # Corrupt image.
    (d / "out_01_01_0_0.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(FormatError, match=r"out_01_01_0_0\.png: corrupt"):
        read_stanford(d, progress=False)
    # Two files for one view.
    Image.fromarray(np.zeros((4, 5, 3), np.uint8)).save(d / "out_01_01_0_0.jpg")
    with pytest.raises(FormatError, match="two images for row 1, column 1"):
        plan_stanford(d)
    with pytest.raises(FormatError, match="no images named"):
        plan_stanford(tmp_path / "set" / "..")
    with pytest.raises(FormatError, match="not a folder"):
        plan_stanford(tmp_path / "nope")


def test_truncated_jpeg_is_an_error(lego_dir: Path, tmp_path: Path) -> None:
    src = next(lego_dir.glob("out_00_00_*.jpg"))
    bad = tmp_path / src.name
    bad.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    with pytest.raises(FormatError, match=re.escape(str(bad))):
        read_image(bad)


# -- lightpack ---------------------------------------------------------------------------------
def test_dragon_import(dragon: LightField, dragon_lid: Path) -> None:
    assert [s.name for s in dragon.slabs] == ["N4/dragon", "W4/dragon", "S4/dragon", "E4/dragon"]
    for slab, arr in zip(dragon.slabs, dragon.samples, strict=True):
        assert slab.shape == (4, 4, 128, 128) and arr.shape == (4, 4, 128, 128, 3)
        assert slab.uv_centres == "corner" and slab.st_centres == "cell"
    assert dragon.metadata["source"]["alpha_dropped_slabs"] == [0, 1, 2, 3]
    assert dragon.metadata["lightpack"]["slabs"][1]["basename"] == "W4/dragon"
    # samples[k][iv, iu] is file basename.iu.iv, pixel for pixel, colour as stored (the
    # associated-alpha TIFFs hold colour premultiplied, i.e. composited over black).
    raw = cv2.imread(str(dragon_lid.parent / "W4" / "dragon.1.2.tif"), cv2.IMREAD_UNCHANGED)
    assert raw is not None
    np.testing.assert_array_equal(dragon.samples[1][2, 1], raw[:, :, 2::-1])
    other = cv2.imread(str(dragon_lid.parent / "W4" / "dragon.2.1.tif"), cv2.IMREAD_UNCHANGED)
    assert other is not None
    assert not np.array_equal(dragon.samples[1][2, 1], other[:, :, 2::-1])
    # Composited over black: (next to) no colour where there is no coverage.
    assert raw[raw[:, :, 3] == 0][:, :3].max() <= 1


def test_dragon_geometry_matches_drawslab(dragon: LightField, dragon_lid: Path) -> None:
    parsed = parse_lid(dragon_lid)
    for slab, block in zip(dragon.slabs, parsed, strict=True):
        P = np.asarray(block.uv_rows)[:, :3]
        Q = np.asarray(block.st_rows)[:, :3]
        nu, nv = slab.uv_samples
        ns, nt = slab.st_samples
        for iv in range(nv):
            for iu in range(nu):
                X = slab.uv.tex_to_xyzw(slab.index_to_uv([iu, iv]))
                cop = X[:3] / X[3]
                want = P[0] + (P[1] - P[0]) * iu / (nu - 1) + (P[3] - P[0]) * iv / (nv - 1)
                np.testing.assert_allclose(cop, want, atol=1e-12)
                # Pixel (c, r): columns run corner 0 -> 1, row 0 is the far side from
                # corner 0 along corner 0 -> 3.
                for c, r in ((0, 0), (127, 0), (3, 100), (127, 127)):
                    Y = slab.st.tex_to_xyzw(slab.index_to_st([c, r]))
                    pix = Y[:3] / Y[3]
                    want_pix = (
                        Q[0] + (Q[1] - Q[0]) * (c + 0.5) / ns + (Q[3] - Q[0]) * (1 - (r + 0.5) / nt)
                    )
                    np.testing.assert_allclose(pix, want_pix, atol=1e-12)
                    uvst, ok = slab.rays_to_uvst(cop, pix - cop)
                    assert ok
                    np.testing.assert_allclose(slab.uv_to_index(uvst[:2]), [iu, iv], atol=1e-9)
                    np.testing.assert_allclose(slab.st_to_index(uvst[2:]), [c, r], atol=1e-9)


@pytest.mark.parametrize("image_format", ["tif", "png"])
def test_dragon_round_trip_is_exact(dragon: LightField, tmp_path: Path, image_format: str) -> None:
    lid = write_lightpack(dragon, tmp_path, image_format=image_format, progress=False)
    assert lid.name == "unit4.lid"
    assert (tmp_path / "N4" / f"dragon.3.1.{image_format}").is_file()
    back = read_lightpack(lid, progress=False)
    assert [s.to_dict() for s in back.slabs] == [s.to_dict() for s in dragon.slabs]
    for a, b in zip(back.samples, dragon.samples, strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.metadata["source"]["alpha_dropped_slabs"] == []
    with pytest.raises(FormatError, match="exists; use overwrite"):
        write_lightpack(dragon, tmp_path, image_format=image_format, progress=False)
    write_lightpack(dragon, tmp_path, image_format=image_format, overwrite=True, progress=False)


def test_store_round_trip_of_both_sets(
    lego_dir: Path, dragon_lid: Path, lego: LightField, dragon: LightField, tmp_path: Path
) -> None:
    for plan, lf, name in (
        (plan_stanford(lego_dir), lego, "lego"),
        (plan_lightpack(dragon_lid), dragon, "dragon"),
    ):
        store = plan.to_store(tmp_path / name, progress=False)
        assert store.missing_images() == []
        back = open_lightfield(tmp_path / name)
        for a, b in zip(back.samples, lf.samples, strict=True):
            np.testing.assert_array_equal(a, b)
        assert back.metadata == lf.metadata
        assert not list(tmp_path.glob(".*partial*"))
    assert load_lightfield(tmp_path / "dragon").slabs[3].name == "E4/dragon"
    assert load_lightfield(dragon_lid).samples[0].shape == (4, 4, 128, 128, 3)


def test_failed_import_keeps_the_old_store(dragon_lid: Path, tmp_path: Path) -> None:
    copy = tmp_path / "dragon"
    shutil.copytree(dragon_lid.parent, copy)
    plan_lightpack(copy / "unit4.lid").to_store(tmp_path / "lf", progress=False)
    (copy / "S4" / "dragon.2.2.tif").write_bytes(b"II*\x00 not really a tiff")
    with pytest.raises(FormatError, match=r"unit4\.lid:142: .*S4/dragon\.2\.2\.tif: corrupt"):
        plan_lightpack(copy / "unit4.lid").to_store(tmp_path / "lf", overwrite=True, progress=False)
    assert open_lightfield(tmp_path / "lf").slabs[2].name == "S4/dragon"
    assert not list(tmp_path.glob(".*partial*"))


# -- .lid parsing errors, on small synthetic sets -----------------------------------------------
LID = """\
# test light field
SLAB 0 a/img
SLAB_UV
  -1 -1 4 1  0 0
   1 -1 4 1  1 0
   1  1 4 1  1 1
  -1  1 4 1  0 1
SLAB_ST
  -1 -1 0 1  0 0
   1 -1 0 1  1 0
   1  1 0 1  1 1
  -1  1 0 1  0 1
SAMPLES_UV 2 3
SAMPLES_ST 5 4
FORMAT RGB
"""


def make_lid(d: Path, text: str = LID, suffix: str = ".png") -> Path:
    rng = np.random.default_rng(1)
    (d / "a").mkdir(parents=True, exist_ok=True)
    for iv in range(3):
        for iu in range(2):
            img = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
            Image.fromarray(img).save(d / "a" / f"img.{iu}.{iv}{suffix}")
    lid = d / "t.lid"
    lid.write_text(text)
    return lid


def test_synthetic_lid_reads(tmp_path: Path) -> None:
    lf = read_lightpack(make_lid(tmp_path), progress=False)
    assert lf.slabs[0].shape == (3, 2, 4, 5)
    np.testing.assert_array_equal(
        lf.samples[0][2, 1], np.asarray(Image.open(tmp_path / "a" / "img.1.2.png"))
    )


def test_sgi_rgb_images_and_alpha(tmp_path: Path) -> None:
    lid = make_lid(tmp_path, suffix=".rgb")
    lf = read_lightpack(lid, progress=False)
    np.testing.assert_array_equal(
        lf.samples[0][1, 0], np.asarray(Image.open(tmp_path / "a" / "img.0.1.rgb"))
    )
    assert lf.metadata["source"]["alpha_dropped_slabs"] == []
    rgba = np.zeros((4, 5, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 200, 7
    for p in (tmp_path / "a").glob("*.rgb"):
        p.unlink()
        Image.fromarray(rgba, "RGBA").save(p.with_suffix(".png"))
    lf = read_lightpack(lid, progress=False)
    assert lf.metadata["source"]["alpha_dropped_slabs"] == [0]
    assert (lf.samples[0][..., 0] == 200).all()


def edit(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    ("old", "new", "line", "pattern"),
    [
        ("FORMAT RGB", "FORMAT RGB\nSLAB_XY 1 2", 16, "unknown keyword 'SLAB_XY'"),
        ("   1 -1 4 1  1 0", "   1 -1 4 1  1", 5, "SLAB_UV corner 1: wrong number of values"),
        ("   1  1 0 1  1 1", "   1  1 0 one 1 1", 11, "SLAB_ST corner 2: non-numeric value 'one'"),
        ("   1  1 4 1  1 1", "   1  1 5 1  1 1", 3, "slab 0 SLAB_UV: corners are not coplanar"),
        ("   1  1 0 1  1 1", "   1  1 0.5 1  1 1", 8, "slab 0 SLAB_ST: corners are not coplanar"),
        ("SAMPLES_UV 2 3", "SAMPLES_UV 2 3 4", 13, "SAMPLES_UV needs 2 values, got 3"),
        ("SAMPLES_UV 2 3", "SAMPLES_UV 2 x", 13, "must be positive integers"),
        ("SAMPLES_ST 5 4", "SAMPLES_ST 5 3", 14, "inconsistent sample counts"),
        ("SAMPLES_UV 2 3", "SAMPLES_UV 2 2", 13, "inconsistent sample counts: SAMPLES_UV says"),
        ("SAMPLES_UV 2 3", "SAMPLES_UV 3 3", 2, r"missing image .*img\.2\.0"),
        ("SAMPLES_UV 2 3\n", "", 2, "slab 0 lacks SAMPLES_UV"),
        ("  -1  1 4 1  0 1\n", "", 3, "SLAB_UV needs 4 corner lines"),
        ("  -1  1 4 1  0 1\n", "  -1  1 4 1  0 1\n  0 0 4 1 0 0\n", 8, "unexpected numbers"),
        ("SLAB 0 a/img", "SLAB_UV\nSLAB 0 a/img", 2, "SLAB_UV before any SLAB"),
        ("FORMAT RGB", "FORMAT CMYK", 15, "unsupported FORMAT 'CMYK'"),
        ("FORMAT RGB", "FORMAT RGB\nFORMAT RGB", 16, "FORMAT given twice"),
    ],
)
def test_lid_errors_name_file_and_line(
    tmp_path: Path, old: str, new: str, line: int, pattern: str
) -> None:
    lid = make_lid(tmp_path, edit(LID, old, new))
    with pytest.raises(FormatError, match=pattern) as err:
        read_lightpack(lid, progress=False)
    assert str(err.value).startswith(f"{lid}:{line}: "), str(err.value)


def test_lid_errors_for_images_name_the_image(tmp_path: Path) -> None:
    lid = make_lid(tmp_path)
    bad = tmp_path / "a" / "img.1.1.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(FormatError) as err:
        read_lightpack(lid, progress=False)
    assert str(err.value).startswith(f"{lid}:2: {bad}: corrupt"), str(err.value)
    bad.unlink()
    with pytest.raises(FormatError) as err:
        read_lightpack(lid, progress=False)
    assert str(err.value).startswith(f"{lid}:2: missing image {tmp_path / 'a' / 'img.1.1'}")


def test_unreadable_lid(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match=re.escape(f"{tmp_path / 'none.lid'}: no such .lid file")):
        read_lightpack(tmp_path / "none.lid")
    with pytest.raises(FormatError, match="is a directory"):
        plan_lightpack(tmp_path)
    binary = tmp_path / "bin.lid"
    binary.write_bytes(b"# LIF1.0\nSLAB 0 x\n\xff\xfe\x00garbage")
    with pytest.raises(FormatError, match=re.escape(f"{binary}:3: unreadable .lid file")):
        parse_lid(binary)
    empty = tmp_path / "empty.lid"
    empty.write_text("# nothing\n")
    with pytest.raises(FormatError, match=re.escape(f"{empty}: no SLAB")):
        parse_lid(empty)


def test_lightpack_export_recuts_cell_centred_uv(tmp_path: Path) -> None:
    # A slab with cell-centred uv samples: the .lid cannot say so, so the exporter moves the
    # uv corners onto the first and last samples; the samples keep their world positions.
    uv = Quad([[-2, -1, 0, 1], [2, -1, 0, 1], [2, 1, 0, 1], [-2, 1, 0, 1]], UNIT, name="uv")
    st = Quad([[-1, 1, 3, 1], [1, 1, 3, 1], [1, -1, 3, 1], [-1, -1, 3, 1]], UNIT, name="st")
    slab = LightSlab(uv, st, (4, 2), (6, 5), uv_centres="cell", st_centres="corner")
    rng = np.random.default_rng(5)
    lf = LightField([slab], [rng.integers(0, 256, (*slab.shape, 3), dtype=np.uint8)])
    lid = write_lightpack(lf, tmp_path, image_format="png", progress=False)
    back = read_lightpack(lid, progress=False)
    b = back.slabs[0]
    assert (b.uv_centres, b.st_centres) == ("corner", "cell")
    iuv = np.array([[iu, iv] for iv in range(2) for iu in range(4)], dtype=float)
    X0, X1 = slab.uv.tex_to_xyzw(slab.index_to_uv(iuv)), b.uv.tex_to_xyzw(b.index_to_uv(iuv))
    np.testing.assert_allclose(X0[:, :3] / X0[:, 3:], X1[:, :3] / X1[:, 3:], atol=1e-12)
    icr = np.array([[c, r] for r in range(5) for c in range(6)], dtype=float)
    Y0, Y1 = slab.st.tex_to_xyzw(slab.index_to_st(icr)), b.st.tex_to_xyzw(b.index_to_st(icr))
    np.testing.assert_allclose(Y0[:, :3] / Y0[:, 3:], Y1[:, :3] / Y1[:, 3:], atol=1e-12)
    np.testing.assert_array_equal(back.samples[0], lf.samples[0])
