"""Offline dataset export (nerfstudio ``transforms.json``, COLMAP text model) of sim scans of
a marker scene: small self-lit spheres of distinct colours at known object-frame points on
black. Each exported pose and lens must put every marker centre on the centroid the sim
drew it at (within 0.5 px), for a pinhole lens and for an OpenCV-distorted one; and the
check must fail for a wrong frame, axis, unit or pixel convention.

Pixel coordinates in this file: (0, 0) at the centre of the top-left pixel (mrcal/OpenCV);
nerfstudio's and COLMAP's (corner convention) are converted by - 0.5 where compared.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np
import pycolmap
import pytest
from numpy.typing import NDArray
from PIL import Image
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from lightslab.calibration import LensModel
from lightslab.cli import app
from lightslab.daemon import DaemonService, DaemonState, Journal, ScanRequest, _export
from lightslab.daemon._export import (
    MARKER_NAME,
    ExportCamera,
    ExportError,
    export_scan,
    resolve_scan,
)
from lightslab.lightfield import F64, LightFieldStore

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "configs" / "rigs" / "sim.yaml"

#: marker colour (R, G, B on/off) -> centre in the object (turntable) frame, mm. Placed so
#: that every marker is at least ~29 px from every other in every view of RECIPE.
MARKERS_MM: dict[tuple[int, int, int], tuple[float, float, float]] = {
    (1, 0, 0): (0.0, 0.0, 0.0),
    (0, 1, 0): (75.0, 40.0, -85.0),
    (0, 0, 1): (45.0, 45.0, 80.0),
    (1, 1, 1): (85.0, 65.0, 30.0),
    (1, 1, 0): (-5.0, -45.0, -65.0),
    (1, 0, 1): (-75.0, -70.0, -10.0),
}
CODES = list(MARKERS_MM)
P_OBJ_M = np.array([MARKERS_MM[c] for c in CODES]) * 1e-3
#: the distorted scan's lens: OpenCV k1, k2, p1, p2 (k3..k6 zero), the rig's fx, fy, cx, cy
DIST = [-0.3, 0.1, 0.002, -0.002, 0.0, 0.0, 0.0, 0.0]
RECIPE = """name: markers
uv_samples: [3, 3]
st_samples: [32, 32]
turntable_deg: [0, 90]
slab: {uv_x_mm: [-120, 120], uv_y_mm: [-80, 80], st_size_mm: [250, 250]}
aim: {policy: object_centre, target_mm: [0, 0, 0]}
scene: markers.yaml
"""
N_IMAGES = 2 * 3 * 3
TOL_PX = 0.5
ERRORS: dict[str, F64] = {}  # reprojection errors per format and lens, printed at the end
runner = CliRunner()


def scene_yaml(distorted: bool) -> str:
    lines = ["name: markers", "background_rgb: [0, 0, 0]", "ambient: 0.0", "headlight: 0.0",
             "surround: true", "platter_z_mm: null", "lights: []", "objects:"]
    for i, (code, p) in enumerate(MARKERS_MM.items()):
        lines.append(f"  - {{name: m{i}, kind: sphere, pos_mm: {list(p)}, size_mm: [5], "
                     f"rgba: [{code[0]}, {code[1]}, {code[2]}, 1], emission: 1}}")
    if distorted:
        lines += ["effects:", f"  - {{name: lens_distortion, model: opencv8, coeffs: {DIST}, "
                  "supersample: 2}"]
    else:
        lines.append("effects: []")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Scan:
    store: Path
    scan_id: str
    state_dir: Path
    lens: str


def run_scan(d: Path, distorted: bool, stop_after: int | None = None) -> Scan:
    """A sim scan of the marker scene into ``d``; ``stop_after`` images: the daemon is
    closed mid-scan (as by Ctrl-C), leaving the scan interrupted."""
    d.mkdir(parents=True)
    (d / "markers.yaml").write_text(scene_yaml(distorted))
    (d / "recipe.yaml").write_text(RECIPE)
    intrinsics = None
    if distorted:
        K = np.array([[400.0, 0, 127.5], [0, 400.0, 127.5], [0, 0, 1]])
        intrinsics = d / "lens.cameramodel"
        LensModel.opencv8(K, DIST, 256, 256).to_cameramodel().write(str(intrinsics))
    svc = DaemonService(RIG, d / "state", time_scale=30.0, intrinsics_path=intrinsics)
    svc.start()
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(d / "recipe.yaml"), out=str(d / "scan.lf")))
        end = time.monotonic() + 60.0
        while svc.state != DaemonState.DONE:
            assert svc.state not in (DaemonState.FAULTED, DaemonState.ESTOPPED), svc.last_error
            assert time.monotonic() < end, f"scan stuck in {svc.state}"
            if stop_after is not None and svc.status().images_done >= stop_after:
                break
            time.sleep(0.02)
    finally:
        svc.close()
    return Scan(d / "scan.lf", rec.id, d / "state", "opencv" if distorted else "pinhole")


@pytest.fixture(scope="module")
def scans(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Scan]:
    base = tmp_path_factory.mktemp("export")
    return {"pinhole": run_scan(base / "pinhole", False), "opencv": run_scan(base / "opencv", True)}


@pytest.fixture(scope="module")
def exports(scans: dict[str, Scan], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Both formats of both scans: ``{"colmap-pinhole": DIR, ...}``."""
    base = tmp_path_factory.mktemp("exported")
    out = {}
    for lens, scan in scans.items():
        for fmt in ("nerfstudio", "colmap"):
            res = export_scan(scan.store, base / f"{fmt}-{lens}", fmt)  # type: ignore[arg-type]
            assert (res.n_images, res.n_total, res.complete) == (N_IMAGES, N_IMAGES, True)
            assert res.n_linked == N_IMAGES  # same filesystem: hard links
            out[f"{fmt}-{lens}"] = res.out_dir
    return out


@pytest.fixture(scope="module", autouse=True)
def report_errors() -> Any:
    yield
    for key, e in ERRORS.items():
        print(f"\nreprojection {key}: median {np.median(e):.3f} px, max {e.max():.3f} px, "
              f"{e.size} markers")


# -- measuring ---------------------------------------------------------------------------------
def detect_markers(rgb: NDArray[np.uint8]) -> dict[tuple[int, int, int], tuple[float, float]]:
    """Marker centroids (centre convention): threshold, connected components, each blob's
    colour code from its mean colour, intensity-weighted sub-pixel centroid."""
    g = rgb.max(axis=2).astype(np.float64)
    n, labels = cv2.connectedComponents((g > 20).astype(np.uint8), connectivity=8)
    out: dict[tuple[int, int, int], tuple[float, float]] = {}
    for i in range(1, n):
        ys, xs = np.nonzero(labels == i)
        mean = rgb[ys, xs].astype(np.float64).mean(axis=0)
        code = tuple(int(v) for v in mean / mean.max() > 0.5)
        assert code not in out, f"two blobs of colour {code}"
        w = g[ys, xs]
        out[(code[0], code[1], code[2])] = (float(xs @ w / w.sum()), float(ys @ w / w.sum()))
    return out


def errors_against(folder: Path, names: list[str], project: Callable[[int], F64]) -> F64:
    """|detected - projected| (px) of every marker in every image; ``project(i)`` gives the
    (N, 2) centre-convention projections of P_OBJ_M in image ``names[i]``."""
    errs = []
    for i, name in enumerate(names):
        rgb = np.asarray(Image.open(folder / "images" / name).convert("RGB"))
        found = detect_markers(rgb)
        assert set(found) == set(CODES), f"{name}: markers found {sorted(found)}"
        det = np.array([found[c] for c in CODES])
        errs.append(np.linalg.norm(det - project(i), axis=1))
    return np.concatenate(errs)


def opencv_distort(xy: F64, k: dict[str, float]) -> F64:
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k.get("k1", 0) + r2 * (k.get("k2", 0) + r2 * k.get("k3", 0)))
    p1, p2 = k.get("p1", 0), k.get("p2", 0)
    return np.stack([x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                     y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y], axis=1)


def project_nerfstudio(meta: dict[str, Any], frame: dict[str, Any], p_m: F64) -> F64:
    """nerfstudio's camera: ``transform_matrix`` camera-to-world, OpenGL axes (x right, y
    up, z back), rays through pixel index + 0.5: the inverse of its ray generation. Returns
    centre-convention pixels."""
    T = np.asarray(frame["transform_matrix"], dtype=np.float64)
    p_cam = (np.linalg.inv(T) @ np.c_[p_m, np.ones(len(p_m))].T).T[:, :3]
    assert np.all(p_cam[:, 2] < 0), "markers behind the camera (OpenGL looks down -z)"
    xy = np.stack([p_cam[:, 0] / -p_cam[:, 2], -p_cam[:, 1] / -p_cam[:, 2]], axis=1)
    xy = opencv_distort(xy, meta)
    u = meta["fl_x"] * xy[:, 0] + meta["cx"]
    v = meta["fl_y"] * xy[:, 1] + meta["cy"]
    return np.stack([u, v], axis=1) - 0.5


def nerfstudio_errors(folder: Path, meta: dict[str, Any] | None = None) -> F64:
    m: dict[str, Any] = meta or json.loads((folder / "transforms.json").read_text())
    frames = m["frames"]
    names = [Path(f["file_path"]).name for f in frames]
    return errors_against(folder, names, lambda i: project_nerfstudio(m, frames[i], P_OBJ_M))


def colmap_errors(folder: Path) -> F64:
    rec = pycolmap.Reconstruction(str(folder))
    images = sorted(rec.images.values(), key=lambda im: im.image_id)

    def project(i: int) -> F64:
        uv = [images[i].project_point(p) for p in P_OBJ_M]
        assert all(x is not None for x in uv), f"{images[i].name}: markers behind the camera"
        return np.array([np.asarray(x).ravel() for x in uv]) - 0.5

    return errors_against(folder, [im.name for im in images], project)


# -- the exports reproject the markers ----------------------------------------------------------
@pytest.mark.parametrize("lens", ["pinhole", "opencv"])
def test_colmap_reads_back_and_reprojects(exports: dict[str, Path], lens: str) -> None:
    folder = exports[f"colmap-{lens}"]
    rec = pycolmap.Reconstruction(str(folder))
    assert (rec.num_cameras(), rec.num_images(), rec.num_points3D()) == (1, N_IMAGES, 0)
    cam = rec.cameras[1]
    assert (cam.width, cam.height) == (256, 256)
    want = [400.0, 400.0, 128.0, 128.0]  # the rig's cx = cy = 127.5 (centres) + 0.5
    if lens == "pinhole":
        assert cam.model_name == "PINHOLE"
        np.testing.assert_allclose(cam.params, want)
    else:
        assert cam.model_name == "OPENCV"
        np.testing.assert_allclose(cam.params, want + DIST[:4])
    assert sorted(im.name for im in rec.images.values()) == sorted(
        p.name for p in (folder / "images").glob("*.png"))
    errs = colmap_errors(folder)
    ERRORS[f"colmap {lens}"] = errs
    assert errs.max() < TOL_PX, f"median {np.median(errs):.3f}, max {errs.max():.3f} px"


@pytest.mark.parametrize("lens", ["pinhole", "opencv"])
def test_nerfstudio_reprojects(exports: dict[str, Path], lens: str) -> None:
    folder = exports[f"nerfstudio-{lens}"]
    meta = json.loads((folder / "transforms.json").read_text())
    assert meta["camera_model"] == "OPENCV" and meta["units"] == "m"
    assert (meta["w"], meta["h"], meta["fl_x"], meta["fl_y"], meta["cx"], meta["cy"]) == (
        256, 256, 400.0, 400.0, 128.0, 128.0)
    k = [meta[n] for n in ("k1", "k2", "p1", "p2")]
    assert k == ([0.0] * 4 if lens == "pinhole" else DIST[:4])
    assert np.asarray(meta["applied_transform"]).shape == (3, 4)
    assert "object (turntable)" in meta["lightslab"]["frame"]
    assert len(meta["frames"]) == N_IMAGES
    for f in meta["frames"]:
        R = np.asarray(f["transform_matrix"])[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert (folder / f["file_path"]).is_file()
    errs = nerfstudio_errors(folder, meta)
    ERRORS[f"nerfstudio {lens}"] = errs
    assert errs.max() < TOL_PX, f"median {np.median(errs):.3f}, max {errs.max():.3f} px"


def test_exported_images_are_the_captures_in_rgb(scans: dict[str, Scan],
                                                  exports: dict[str, Path]) -> None:
    raw = scans["pinhole"].store / "raw"
    for png in sorted((exports["colmap-pinhole"] / "images").glob("*.png")):
        via_pil = np.asarray(Image.open(png))
        assert via_pil.ndim == 3 and via_pil.shape[2] == 3
        bgr = cv2.imread(str(raw / png.name))
        assert bgr is not None
        np.testing.assert_array_equal(via_pil, bgr[..., ::-1])
        assert png.stat().st_ino == (raw / png.name).stat().st_ino  # hard-linked
    # the red marker (the object origin) reads red in RGB order, at the image centre
    rgb = np.asarray(Image.open(exports["colmap-pinhole"] / "images" / "k0_v001_u001.png"))
    x, y = (round(v) for v in detect_markers(rgb)[(1, 0, 0)])
    assert abs(x - 127.5) < 2 and abs(y - 127.5) < 2
    assert rgb[y, x, 0] > 200 and rgb[y, x, 1:].max() < 50


# -- the check can fail ---------------------------------------------------------------------------
def _world_frame(meta: dict[str, Any], scan: Scan) -> None:
    """Poses left in the gantry's world frame (the turntable ignored)."""
    for f in meta["frames"]:
        side = json.loads((scan.store / "raw" / Path(f["file_path"]).with_suffix(".json").name)
                          .read_text())
        T = np.asarray(side["T_world_cam"])
        T[:3, 3] *= 1e-3
        f["transform_matrix"] = (T @ np.diag([1.0, -1, -1, 1])).tolist()


def _opencv_axes(meta: dict[str, Any], scan: Scan) -> None:
    for f in meta["frames"]:
        f["transform_matrix"] = (np.asarray(f["transform_matrix"]) @ np.diag([1.0, -1, -1, 1])).tolist()


def _mm(meta: dict[str, Any], scan: Scan) -> None:
    for f in meta["frames"]:
        T = np.asarray(f["transform_matrix"])
        T[:3, 3] *= 1e3
        f["transform_matrix"] = T.tolist()


def _centre_pixels(meta: dict[str, Any], scan: Scan) -> None:
    meta["cx"] -= 0.5
    meta["cy"] -= 0.5


def _no_distortion(meta: dict[str, Any], scan: Scan) -> None:
    for n in ("k1", "k2", "p1", "p2"):
        meta[n] = 0.0


@pytest.mark.parametrize(("lens", "wrong"), [
    ("pinhole", _world_frame), ("pinhole", _mm), ("pinhole", _centre_pixels),
    ("opencv", _no_distortion)])
def test_wrong_conventions_miss_by_more_than_the_tolerance(
        scans: dict[str, Scan], exports: dict[str, Path], lens: str,
        wrong: Callable[[dict[str, Any], Scan], None]) -> None:
    folder = exports[f"nerfstudio-{lens}"]
    meta = copy.deepcopy(json.loads((folder / "transforms.json").read_text()))
    wrong(meta, scans[lens])
    try:
        errs = nerfstudio_errors(folder, meta)
    except AssertionError:  # markers behind the camera or off the image: missed entirely
        return
    print(f"\n{wrong.__name__}: median {np.median(errs):.3f}, max {errs.max():.3f} px")
    assert errs.max() > TOL_PX, wrong.__name__
    if wrong is _centre_pixels:  # every marker half a pixel off in x and y
        assert np.median(errs) > TOL_PX


def test_wrong_camera_axes_put_markers_behind_the_camera(scans: dict[str, Scan],
                                                         exports: dict[str, Path]) -> None:
    meta = json.loads((exports["nerfstudio-pinhole"] / "transforms.json").read_text())
    _opencv_axes(meta, scans["pinhole"])
    with pytest.raises(AssertionError, match="behind the camera"):
        nerfstudio_errors(exports["nerfstudio-pinhole"], meta)


def test_colmap_wrong_pose_direction_or_pixels_miss(exports: dict[str, Path],
                                                    tmp_path: Path) -> None:
    src = exports["colmap-pinhole"]
    # camera-to-world written where COLMAP wants world-to-camera
    bad = tmp_path / "inverse"
    shutil.copytree(src, bad)
    lines = (bad / "images.txt").read_text().splitlines()
    for i, line in enumerate(lines):
        f = line.split()
        if len(f) == 10 and not line.startswith("#"):
            q = np.array([float(v) for v in f[1:5]])
            t = np.array([float(v) for v in f[5:8]])
            R = Rotation.from_quat(q, scalar_first=True).as_matrix()
            t_inv = -R.T @ t
            q_inv = np.r_[q[0], -q[1:]]
            lines[i] = " ".join([f[0], *(repr(float(v)) for v in (*q_inv, *t_inv)), *f[8:]])
    (bad / "images.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(AssertionError):
        errs = colmap_errors(bad)
        assert errs.max() < TOL_PX
    # mrcal's centre-convention principal point written as is
    bad = tmp_path / "centre"
    shutil.copytree(src, bad)
    cams = (bad / "cameras.txt").read_text().replace(" 128.0 128.0", " 127.5 127.5")
    (bad / "cameras.txt").write_text(cams)
    errs = colmap_errors(bad)
    assert errs.max() > TOL_PX and np.median(errs) > 0.3


# -- lens models ----------------------------------------------------------------------------------
def _lens(model: str, intr: list[float]) -> dict[str, Any]:
    return {"lensmodel": model, "intrinsics": intr, "imagersize": [640, 480]}


def test_lens_models_and_refusals() -> None:
    base = [500.0, 510.0, 319.5, 239.5]
    cam = ExportCamera.from_metadata(_lens("LENSMODEL_PINHOLE", base), "x")
    assert cam.colmap() == ("PINHOLE", [500.0, 510.0, 320.0, 240.0])
    assert cam.nerfstudio()["camera_model"] == "OPENCV" and cam.nerfstudio()["k1"] == 0.0
    cam = ExportCamera.from_metadata(_lens("LENSMODEL_OPENCV5", [*base, 0.1, -0.05, 0.001, 0.002,
                                                                 0.01]), "x")
    assert cam.colmap()[0] == "FULL_OPENCV" and cam.nerfstudio()["k3"] == 0.01
    rational = [*base, 0.1, -0.05, 0.001, 0.002, 0.01, 0.02, 0.003, 0.004]
    cam = ExportCamera.from_metadata(_lens("LENSMODEL_OPENCV8", rational), "x")
    with pytest.raises(ExportError, match="LENSMODEL_OPENCV8 has rational terms"):
        cam.nerfstudio()
    model, params = cam.colmap()
    assert model == "FULL_OPENCV"
    # COLMAP's FULL_OPENCV is OpenCV's rational model, principal point + 0.5
    pc = pycolmap.Camera(model=model, width=640, height=480, params=params)
    pts = np.array([[0.1, -0.2, 1.0], [-0.3, 0.25, 1.2], [0.2, 0.15, 0.9]])
    K = np.array([[500.0, 0, 319.5], [0, 510.0, 239.5], [0, 0, 1]])
    cv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, np.array(rational[4:]))
    np.testing.assert_allclose(np.asarray(pc.img_from_cam(pts)) - 0.5, cv.reshape(-1, 2), atol=1e-6)
    for model, intr in (("LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=11_Ny=8_fov_x_deg=90", base),
                        ("LENSMODEL_CAHVOR", [*base, 0, 0, 0, 0, 0])):
        with pytest.raises(ExportError, match=model.split("_order")[0]):
            ExportCamera.from_metadata(_lens(model, intr), "store.lf")


# -- refusals and partial scans -------------------------------------------------------------------
def copy_store(scan: Scan, tmp: Path) -> Path:
    dst = tmp / "copy.lf"
    shutil.copytree(scan.store, dst)
    return dst


def test_refuses_names_from_sidecars_outside_the_folder(scans: dict[str, Scan],
                                                        tmp_path: Path) -> None:
    store = copy_store(scans["pinhole"], tmp_path)
    side = store / "raw" / "k0_v000_u000.json"
    good = json.loads(side.read_text())
    for bad in ("../../evil.png", str(tmp_path / "abs.png"), "sub/x.png", ".hidden.png"):
        side.write_text(json.dumps({**good, "image": bad}))
        with pytest.raises(ExportError, match="not a plain"):
            export_scan(store, tmp_path / "out", "colmap")
        assert not (tmp_path / "out").exists() and not (tmp_path / "evil.png").exists()
        assert [p.name for p in tmp_path.iterdir()] == ["copy.lf"]  # no temporary left


def test_refuses_existing_folder_without_overwrite(scans: dict[str, Scan], tmp_path: Path) -> None:
    store = scans["pinhole"].store
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match="not empty"):
        export_scan(store, out, "nerfstudio")
    # even with overwrite, a folder that is not an earlier export is never replaced
    with pytest.raises(ExportError, match="not a lightslab export"):
        export_scan(store, out, "nerfstudio", overwrite=True)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    # an empty folder is fine; an earlier export is replaced with overwrite
    (out / "keep.txt").unlink()
    export_scan(store, out, "nerfstudio")
    with pytest.raises(ExportError, match="not empty"):
        export_scan(store, out, "colmap")
    res = export_scan(store, out, "colmap", overwrite=True)
    assert (out / "cameras.txt").is_file() and not (out / "transforms.json").exists()
    assert (out / MARKER_NAME).is_file() and set(res.files) >= {"images.txt", "points3D.txt"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    for inside in (store, store / "raw", store.parent):
        with pytest.raises(ExportError, match="scan store"):
            export_scan(store, inside, "colmap", overwrite=True)


def test_interrupted_export_leaves_nothing_whole(scans: dict[str, Scan], tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args: Any) -> list[str]:
        raise KeyboardInterrupt

    monkeypatch.setattr(_export, "_write_colmap", boom)
    with pytest.raises(KeyboardInterrupt):
        export_scan(scans["pinhole"].store, tmp_path / "out", "colmap")
    assert list(tmp_path.iterdir()) == []


def test_scan_in_progress_exports_what_is_committed(scans: dict[str, Scan], tmp_path: Path) -> None:
    store = copy_store(scans["opencv"], tmp_path)
    raw = store / "raw"
    (raw / "k1_v002_u002.json").unlink()  # image written, sidecar not yet: not committed
    (raw / "k1_v002_u001.json").unlink()
    (raw / "k1_v002_u001.png").unlink()  # neither
    (raw / "k1_v002_u000.png").unlink()  # a sidecar without its image: not committed
    LightFieldStore.open(store, "r+").update_metadata({"complete": False})
    res = export_scan(store, tmp_path / "ns", "nerfstudio")
    assert (res.n_images, res.n_committed, res.n_total, res.complete) == (15, 15, 18, False)
    assert "15 of 18" in res.summary() and "in progress or was interrupted" in res.summary()
    meta = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    info = meta["lightslab"]
    assert (info["images_committed"], info["images_total"], info["scan_complete"]) == (15, 18, False)
    names = {Path(f["file_path"]).name for f in meta["frames"]}
    assert len(names) == 15 and not names & {f"k1_v002_u00{i}.png" for i in range(3)}
    assert nerfstudio_errors(tmp_path / "ns", meta).max() < TOL_PX
    res = export_scan(store, tmp_path / "colmap", "colmap")
    rec = pycolmap.Reconstruction(str(tmp_path / "colmap"))
    assert rec.num_images() == 15 == len(list((tmp_path / "colmap" / "images").iterdir()))
    assert "15 of 18 (scan not complete)" in (tmp_path / "colmap" / "images.txt").read_text()


def test_interrupted_daemon_scan_exports_what_is_committed(tmp_path: Path) -> None:
    scan = run_scan(tmp_path / "scan", False, stop_after=4)
    journal = Journal(scan.state_dir / "journal.sqlite")
    rec = journal.scan(scan.scan_id)
    journal.close()
    assert rec is not None and rec.state == DaemonState.INTERRUPTED
    assert 4 <= rec.images_done < N_IMAGES
    res = runner.invoke(app, ["export", scan.scan_id, "-f", "nerfstudio", "-o", str(tmp_path / "ns"),
                              "--state-dir", str(scan.state_dir)])
    assert res.exit_code == 0, res.output
    assert f"{rec.images_done} of {N_IMAGES} images" in flat(res.output)
    assert "in progress or was interrupted" in flat(res.output)
    meta = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    assert len(meta["frames"]) == rec.images_done and not meta["lightslab"]["scan_complete"]
    assert nerfstudio_errors(tmp_path / "ns", meta).max() < TOL_PX


def test_refuses_a_store_that_is_not_a_scan(scans: dict[str, Scan], tmp_path: Path) -> None:
    store = copy_store(scans["pinhole"], tmp_path)
    shutil.rmtree(store / "raw")
    with pytest.raises(ExportError, match="no raw/ captures"):
        export_scan(store, tmp_path / "out", "colmap")
    with pytest.raises(ExportError, match="unknown export format"):
        export_scan(store, tmp_path / "out", "ply")  # type: ignore[arg-type]


# -- the CLI ---------------------------------------------------------------------------------------
def flat(text: str) -> str:
    return " ".join(text.split())


def test_cli_by_scan_id_and_by_path(scans: dict[str, Scan], tmp_path: Path) -> None:
    scan = scans["pinhole"]
    assert resolve_scan(scan.scan_id, scan.state_dir) == scan.store
    res = runner.invoke(app, ["export", scan.scan_id, "--format", "nerfstudio", "--out",
                              str(tmp_path / "ns"), "--state-dir", str(scan.state_dir)])
    assert res.exit_code == 0, res.output
    assert "18 of 18 images (scan complete)" in flat(res.output)
    assert (tmp_path / "ns" / "transforms.json").is_file()
    res = runner.invoke(app, ["export", str(scan.store), "-f", "colmap", "-o", str(tmp_path / "cm")])
    assert res.exit_code == 0, res.output
    assert pycolmap.Reconstruction(str(tmp_path / "cm")).num_images() == N_IMAGES
    # the same again: refused without --overwrite, one line; replaced with it
    args = ["export", str(scan.store), "-f", "colmap", "-o", str(tmp_path / "cm")]
    res = runner.invoke(app, args)
    assert res.exit_code == 2 and "not empty" in flat(res.output) and "Traceback" not in res.output
    assert runner.invoke(app, [*args, "--overwrite"]).exit_code == 0
    for bad, msg in ((["export", "20990101-000000-nope", "-f", "colmap", "-o", str(tmp_path / "x"),
                       "--state-dir", str(scan.state_dir)], "neither a light field store nor a scan id"),
                     (["export", "nope", "-f", "colmap", "-o", str(tmp_path / "x"),
                       "--state-dir", str(tmp_path / "no-state")], "no scan journal"),
                     ([*args[:-1], str(tmp_path / "y"), "--slab", "0"], "exports the raw PNG")):
        res = runner.invoke(app, bad)
        assert res.exit_code == 2 and msg in flat(res.output), res.output
        assert len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "no-state").exists()  # looking up an id creates no journal


def test_cli_stanford_and_lightpack_on_a_scan(scans: dict[str, Scan], tmp_path: Path) -> None:
    scan = scans["pinhole"]
    sd = ["--state-dir", str(scan.state_dir)]
    res = runner.invoke(app, ["export", scan.scan_id, "-f", "stanford", "-o", str(tmp_path / "st"),
                              "--slab", "1", *sd])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "st").glob("*.png"))) == 9
    res = runner.invoke(app, ["export", str(scan.store), "-f", "lightpack", "-o", str(tmp_path / "lp")])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "lp").rglob("*.lid"))) == 1
    assert "18 images" in flat(res.output)
