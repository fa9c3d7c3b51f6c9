"""Offline dataset export of a gantry scan: the raw captures with their poses from the
gantry kinematics and calibration, as a nerfstudio ``transforms.json`` or a COLMAP text
model (``cameras.txt``, ``images.txt``, ``points3D.txt``), for NeRF / Gaussian-splatting
trainers and structure-from-motion tools.

Conventions (each written into the exported files too):

* **Frame: the object (turntable) frame.** The daemon's world frame is fixed to the gantry
  and the object turns with the turntable, so for poses that agree across orientations
  each camera is expressed in the object's frame: ``T_obj_cam = Rz(-turntable_rad) @
  T_world_cam`` (rotation about the world z axis, the turntable axis). It is the world
  frame at turntable 0: origin at the object centre on the turntable axis, z up the axis,
  the frame of the store's slabs. ``turntable_rad`` is the joint *read back* at the
  capture (the sidecar's ``joints_read_back``), the angle the rig measured, not the one
  commanded.
* **Unit: metres** (the scan's mm times 1e-3), what most trainers assume.
* **Camera axes**: nerfstudio's ``transform_matrix`` is camera-to-world with OpenGL camera
  axes (x right, y up, z back): the sidecar's OpenCV axes (x right, y down, z forward)
  times ``diag(1, -1, -1)``. COLMAP's ``images.txt`` is world-to-camera with OpenCV axes,
  as COLMAP defines it, its rotation a Hamilton quaternion scalar first (``QW`` >= 0).
* **Pixels**: mrcal (and OpenCV) put pixel (0, 0) at the *centre* of the top-left pixel;
  nerfstudio (rays through pixel index + 0.5) and COLMAP (centre of the top-left pixel at
  (0.5, 0.5)) at its *corner*, so ``cx`` and ``cy`` are written plus 0.5. fx, fy and the
  distortion (normalised coordinates) are unchanged.
* **Lens**: mrcal ``LENSMODEL_PINHOLE`` and ``LENSMODEL_OPENCV4/5/8/12`` (OpenCV's order:
  k1, k2, p1, p2, k3, k4, k5, k6, ...). nerfstudio ``OPENCV`` takes k1, k2, p1, p2 and its
  radial k3; COLMAP takes ``PINHOLE``, ``OPENCV`` (k1, k2, p1, p2) or ``FULL_OPENCV`` (all
  eight). A lens whose terms a format has no place for is refused, naming the model.
* **Images**: the raw PNGs (``cv2.imencode`` of the camera's BGR arrays, which are
  standard RGB PNGs) are hard-linked into ``images/`` when on the same filesystem, else
  copied; a grayscale PNG is rewritten as RGB.
* **What is exported**: the committed captures (sidecar and image present), so a scan in
  progress or interrupted exports what it has and says so (``images_committed`` of
  ``images_total``, ``scan_complete``).
* **Safety**: nothing is written outside ``out_dir`` (an image name from a sidecar must be
  a plain ``*.png`` file name); an existing non-empty ``out_dir`` is replaced only with
  ``overwrite=True`` and only when it is an earlier lightslab export (never the store, a
  folder inside it or above it); the export is built in a hidden temporary folder next to
  ``out_dir`` and renamed into place at the end, so an interrupted export leaves nothing
  that looks whole.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from lightslab.lightfield import F64, LightFieldStore, LightslabError, progress_bar

from ._journal import Journal

DatasetFormat = Literal["nerfstudio", "colmap"]
DATASET_FORMATS: tuple[str, ...] = ("nerfstudio", "colmap")
#: Written last into every export: marks a whole export (and one ``overwrite`` may replace).
MARKER_NAME = "lightslab-export.json"
FRAME_NOTE = ("object (turntable) frame of the scan: T_obj_cam = Rz(-turntable_rad) @ "
              "T_world_cam, turntable_rad read back at each capture; the daemon's world frame "
              "at turntable 0 (origin at the object centre on the turntable axis, z up the axis)")
PIXEL_NOTE = ("cx, cy with pixel corners at integers (centre of the top-left pixel at "
              "(0.5, 0.5)): mrcal's centre-convention principal point + 0.5")
_IMAGE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*\.png$")
_OPENCV_MODELS = {"LENSMODEL_OPENCV4": 4, "LENSMODEL_OPENCV5": 5, "LENSMODEL_OPENCV8": 8,
                  "LENSMODEL_OPENCV12": 12}
_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # camera axes: OpenCV -> OpenGL (and back)


class ExportError(LightslabError, ValueError):
    """Bad input for an export (the message names the file)."""


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_scan` wrote. ``files`` are relative to ``out_dir``;
    ``n_images`` captures were exported, the committed ones of ``n_total`` planned;
    ``complete`` when the scan finished and every capture is in."""

    out_dir: Path
    fmt: str
    files: tuple[str, ...]
    n_images: int
    n_total: int
    complete: bool
    n_linked: int
    frame: str = "object"
    unit: str = "m"

    @property
    def n_committed(self) -> int:
        return self.n_images

    def summary(self) -> str:
        state = ("scan complete" if self.complete else
                 "the scan is in progress or was interrupted: only its committed captures")
        return (f"wrote {self.fmt} to {self.out_dir}: {self.n_images} of {self.n_total} images "
                f"({state}); poses in the object (turntable) frame, metres")


@dataclass(frozen=True)
class Capture:
    """One committed raw capture: its sidecar, its image and the pose in the object frame
    (camera-to-object, OpenCV camera axes, mm)."""

    step: int
    k: int
    iv: int
    iu: int
    name: str
    image: Path
    sidecar: Path
    turntable_rad: float
    T_obj_cam_mm: F64


@dataclass(frozen=True)
class ExportCamera:
    """The scan's lens in the exported formats' terms: fx, fy, and cx, cy with pixel
    *corners* at integers (mrcal's + 0.5); ``dist`` = OpenCV's k1, k2, p1, p2, k3, k4, k5,
    k6."""

    lensmodel: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: F64

    @classmethod
    def from_metadata(cls, lens: Any, where: str) -> ExportCamera:
        """From a store's ``metadata["lens"]`` (mrcal ``lensmodel``, ``intrinsics``,
        ``imagersize``; pixel (0, 0) at the centre of the top-left pixel)."""
        try:
            model = str(lens["lensmodel"])
            intr = np.asarray(lens["intrinsics"], dtype=np.float64).ravel()
            w, h = (int(v) for v in lens["imagersize"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ExportError(f"{where}: metadata 'lens' needs lensmodel, intrinsics and "
                              f"imagersize ({exc!r})") from exc
        n_dist = 0 if model == "LENSMODEL_PINHOLE" else _OPENCV_MODELS.get(model)
        if n_dist is None:
            raise ExportError(f"{where}: lens model {model} cannot be written as nerfstudio or "
                              "COLMAP OpenCV intrinsics (pinhole and LENSMODEL_OPENCV4/5/8 can)")
        if intr.size != 4 + n_dist or not np.isfinite(intr).all():
            raise ExportError(f"{where}: {model} takes {4 + n_dist} finite intrinsics, got "
                              f"{intr.size}")
        extra = intr[12:]
        if np.any(extra != 0):
            raise ExportError(f"{where}: lens model {model} has thin-prism/tilt terms "
                              f"{extra.tolist()} that neither nerfstudio nor COLMAP can hold")
        dist = np.zeros(8)
        dist[: min(n_dist, 8)] = intr[4:12]
        return cls(model, w, h, float(intr[0]), float(intr[1]), float(intr[2]) + 0.5,
                   float(intr[3]) + 0.5, dist)

    def nerfstudio(self) -> dict[str, Any]:
        """The intrinsics keys of ``transforms.json`` (``OPENCV``)."""
        if np.any(self.dist[5:] != 0):
            raise ExportError(f"lens model {self.lensmodel} has rational terms k4..k6 = "
                              f"{self.dist[5:].tolist()}; nerfstudio's OPENCV model cannot hold "
                              "them (export colmap instead: FULL_OPENCV)")
        k1, k2, p1, p2, k3 = (float(v) for v in self.dist[:5])
        out: dict[str, Any] = {"camera_model": "OPENCV", "fl_x": self.fx, "fl_y": self.fy,
                               "cx": self.cx, "cy": self.cy, "w": self.width, "h": self.height,
                               "k1": k1, "k2": k2, "p1": p1, "p2": p2}
        if k3 != 0:
            out["k3"] = k3
        return out

    def colmap(self) -> tuple[str, list[float]]:
        """COLMAP model name and parameters."""
        base = [self.fx, self.fy, self.cx, self.cy]
        if self.lensmodel == "LENSMODEL_PINHOLE":
            return "PINHOLE", base
        if np.all(self.dist[4:] == 0):
            return "OPENCV", base + [float(v) for v in self.dist[:4]]
        return "FULL_OPENCV", base + [float(v) for v in self.dist]


# -- finding a scan ------------------------------------------------------------------------
def resolve_scan(ref: str | Path, state_dir: str | Path) -> Path:
    """A store path as given, or the store of scan id ``ref`` in the daemon's journal
    (``STATE_DIR/journal.sqlite``, never created here)."""
    p = Path(ref)
    if p.exists():
        return p
    journal_path = Path(state_dir) / "journal.sqlite"
    if not journal_path.is_file():
        raise ExportError(f"{ref}: no such light field store, and no scan journal at "
                          f"{journal_path} to look it up as a scan id (--state-dir)")
    journal = Journal(journal_path)
    try:
        rec = journal.scan(str(ref))
    finally:
        journal.close()
    if rec is None:
        raise ExportError(f"{ref}: neither a light field store nor a scan id in {journal_path}")
    out = Path(rec.output)
    if not out.exists():
        raise ExportError(f"scan {ref}: its store {out} is missing")
    return out


# -- reading the captures ------------------------------------------------------------------
def _rot_z(theta_rad: float) -> F64:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    R = np.eye(4)
    R[:2, :2] = [[c, -s], [s, c]]
    return R


def _png_header(path: Path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's IHDR chunk."""
    with open(path, "rb") as f:
        head = f.read(29)
    if len(head) < 29 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise ExportError(f"{path}: not a PNG file")
    return (int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"),
            head[24], head[25])


def _capture(sidecar: Path, metadata: dict[str, Any]) -> Capture | None:
    """The capture of one sidecar, or None when its image is not written yet."""
    try:
        d = json.loads(sidecar.read_text())
    except json.JSONDecodeError as exc:
        raise ExportError(f"{sidecar}:{exc.lineno}: not valid JSON ({exc.msg})") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ExportError(f"{sidecar}: cannot read it ({exc})") from exc
    try:
        name = str(d["image"])
        k, iv, iu = int(d["k"]), int(d["iv"]), int(d["iu"])
        step = int(d.get("step", -1))
        T = np.asarray(d["T_world_cam"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise ExportError(f"{sidecar}: needs image, k, iv, iu and T_world_cam ({exc!r})") from exc
    if not _IMAGE_NAME.match(name) or name in (".", ".."):
        raise ExportError(f"{sidecar}: image {name!r} is not a plain *.png file name; "
                          "refusing to write outside the export folder")
    R = T[:3, :3] if T.shape == (4, 4) else np.zeros((3, 3))
    if (T.shape != (4, 4) or not np.isfinite(T).all() or not np.allclose(T[3], [0, 0, 0, 1])
            or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0):
        raise ExportError(f"{sidecar}: T_world_cam is not a 4x4 rigid transform")
    turntable = (d.get("joints_read_back") or {}).get("turntable")
    if turntable is None:  # an older sidecar: the commanded orientation
        try:
            turntable = math.radians(float(metadata["turntable_deg"][k]))
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise ExportError(f"{sidecar}: no turntable angle (joints_read_back) and no "
                              f"turntable_deg[{k}] in the store's metadata") from exc
    image = sidecar.parent / name
    if not image.is_file():
        return None
    theta = float(turntable)
    return Capture(step, k, iv, iu, name, image, sidecar, theta, _rot_z(-theta) @ T)


def committed_captures(store: LightFieldStore) -> tuple[list[Capture], int]:
    """The committed captures (sidecar and image present) in scan order, and the number
    the scan plans (one per uv sample of every slab)."""
    raw = store.path / "raw"
    total = int(sum(s.shape[0] * s.shape[1] for s in store.slabs))
    if not raw.is_dir():
        raise ExportError(f"{store.path}: no raw/ captures (a store not made by a daemon scan, "
                          "or a recipe with keep_raw: false); nothing to export with poses")
    meta = store.metadata
    found = [c for p in sorted(raw.glob("*.json")) if not p.name.startswith(".")
             if (c := _capture(p, meta)) is not None]
    found.sort(key=lambda c: (c.step, c.k, c.iv, c.iu))
    seen: set[str] = set()
    for c in found:
        if c.name in seen:
            raise ExportError(f"{c.sidecar}: image {c.name} is claimed by another sidecar too")
        seen.add(c.name)
    return found, total


# -- writing ---------------------------------------------------------------------------------
def _place_image(src: Path, dst: Path, size: tuple[int, int]) -> bool:
    """Put the capture at ``dst`` as an RGB(A) PNG; True when hard-linked."""
    w, h, depth, colour = _png_header(src)
    if (w, h) != size:
        raise ExportError(f"{src}: {w} x {h} pixels, but the lens is {size[0]} x {size[1]}")
    if colour in (2, 6):  # truecolour (+ alpha): what cv2 writes for a BGR(A) array
        try:
            os.link(src, dst)
            return True
        except OSError:  # another filesystem, or links not allowed
            shutil.copyfile(src, dst)
            return False
    img = cv2.imread(str(src), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ExportError(f"{src}: cannot decode the PNG (bit depth {depth}, colour type {colour})")
    if img.ndim == 2:  # grayscale: trainers expect three channels
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise ExportError(f"{src}: cannot re-encode as an RGB PNG")
    dst.write_bytes(png.tobytes())
    return False


def _T_obj_cam_m(c: Capture) -> F64:
    T = c.T_obj_cam_mm.copy()
    T[:3, 3] *= 1e-3
    return T


def _fmt(v: float) -> str:
    return repr(float(v))


def _provenance(store: LightFieldStore, fmt: str, captures: list[Capture], total: int,
                complete: bool, camera: ExportCamera) -> dict[str, Any]:
    meta = store.metadata
    return {
        "format": fmt, "scan_id": meta.get("scan_id"), "store": str(store.path.resolve()),
        "frame": FRAME_NOTE, "units": "m", "unit_note": "the scan's mm times 1e-3",
        "pixel_convention": PIXEL_NOTE, "lens": {"lensmodel": camera.lensmodel,
                                                 "source": (meta.get("lens") or {}).get("source")},
        "geometry": meta.get("geometry"), "images_committed": len(captures),
        "images_total": total, "scan_complete": complete,
        "note": ("every committed capture is exported" if complete else
                 "the scan is in progress or was interrupted: only the committed captures "
                 "(sidecar and image present) are exported"),
    }


def _write_nerfstudio(tmp: Path, captures: list[Capture], camera: ExportCamera,
                      prov: dict[str, Any]) -> list[str]:
    frames = []
    for c in captures:
        T = _T_obj_cam_m(c) @ _GL_FROM_CV
        frames.append({"file_path": f"images/{c.name}", "transform_matrix": T.tolist(),
                       "lightslab": {"step": c.step, "k": c.k, "iv": c.iv, "iu": c.iu,
                                     "turntable_rad": c.turntable_rad}})
    doc: dict[str, Any] = {
        **camera.nerfstudio(),
        "units": "m",
        # nerfstudio's key: the transform from the original data's coordinates to these.
        # The original frame here is the scan's object frame (in m); there is no one
        # transform from the gantry's world frame, as each orientation turns the object.
        "applied_transform": np.eye(4)[:3].tolist(),
        "lightslab": {
            **prov,
            "camera_axes": "OpenGL (x right, y up, z back); transform_matrix is camera-to-world",
            "transform_note": ("transform_matrix = S @ Rz(-turntable_rad) @ T_world_cam @ "
                               "diag(1, -1, -1, 1): T_world_cam from each raw sidecar (OpenCV "
                               "axes, mm), Rz about the turntable axis into the object frame, S "
                               "scales translations mm -> m, the diagonal turns OpenCV camera "
                               "axes into OpenGL ones. applied_transform is the identity: the "
                               "poses are already in the object frame, in metres. To keep this "
                               "metric frame in nerfstudio, train with nerfstudio-data "
                               "--orientation-method none --center-method none "
                               "--auto-scale-poses False."),
        },
        "frames": frames,
    }
    (tmp / "transforms.json").write_text(json.dumps(doc, indent=1))
    return ["transforms.json"]


def _write_colmap(tmp: Path, captures: list[Capture], camera: ExportCamera,
                  prov: dict[str, Any]) -> list[str]:
    model, params = camera.colmap()
    note = [f"# lightslab scan {prov['scan_id']}: world = {FRAME_NOTE}",
            "# units: m; camera axes OpenCV (x right, y down, z forward); " + PIXEL_NOTE,
            f"# images: {prov['images_committed']} of {prov['images_total']} "
            f"({'scan complete' if prov['scan_complete'] else 'scan not complete'})"]
    cams = ["# Camera list with one line of data per camera:",
            "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]", "# Number of cameras: 1", *note,
            " ".join(["1", model, str(camera.width), str(camera.height), *map(_fmt, params)])]
    imgs = ["# Image list with two lines of data per image:",
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
            "#   POINTS2D[] as (X, Y, POINT3D_ID)",
            f"# Number of images: {len(captures)}, mean observations per image: 0", *note]
    for i, c in enumerate(captures, start=1):
        T_cam_obj = np.linalg.inv(_T_obj_cam_m(c))
        q = Rotation.from_matrix(T_cam_obj[:3, :3]).as_quat(scalar_first=True)
        q = -q if q[0] < 0 else q
        imgs.append(" ".join([str(i), *map(_fmt, q), *map(_fmt, T_cam_obj[:3, 3]), "1", c.name]))
        imgs.append("")  # no 2D points
    pts = ["# 3D point list with one line of data per point:",
           "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
           "# Number of points: 0, mean track length: 0"]
    for name, lines in (("cameras.txt", cams), ("images.txt", imgs), ("points3D.txt", pts)):
        (tmp / name).write_text("\n".join(lines) + "\n")
    return ["cameras.txt", "images.txt", "points3D.txt"]


def _check_out(out: Path, store_path: Path, overwrite: bool) -> bool:
    """May the export go to ``out``? True when an earlier export must be replaced."""
    o, s = out.resolve(), store_path.resolve()
    if o == s or o in s.parents or s in o.parents:
        raise ExportError(f"{out}: is the scan store {s}, inside it or above it; "
                          "choose another folder")
    if not out.exists():
        return False
    if not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    if not any(out.iterdir()):
        return False
    if not overwrite:
        raise ExportError(f"{out}: exists and is not empty (use overwrite / --overwrite)")
    if not (out / MARKER_NAME).is_file():
        raise ExportError(f"{out}: exists, is not empty and is not a lightslab export; "
                          "refusing to replace it, even with --overwrite")
    return True


def export_scan(store_or_path: LightFieldStore | str | Path, out_dir: str | Path,
                fmt: DatasetFormat, overwrite: bool = False,
                progress: bool = False) -> ExportResult:
    """Export a scan's committed raw captures, their poses and the lens to ``out_dir`` as
    ``fmt`` (``"nerfstudio"`` or ``"colmap"``); conventions in the module docstring."""
    if fmt not in DATASET_FORMATS:
        raise ExportError(f"unknown export format {fmt!r} (nerfstudio or colmap)")
    store = (store_or_path if isinstance(store_or_path, LightFieldStore)
             else LightFieldStore.open(store_or_path, mode="r"))
    out = Path(out_dir)
    replace = _check_out(out, store.path, overwrite)
    meta = store.metadata
    if "lens" not in meta:
        raise ExportError(f"{store.path}: no 'lens' in the store's metadata (not a daemon "
                          "scan); nothing to export with intrinsics")
    camera = ExportCamera.from_metadata(meta["lens"], str(store.path))
    if fmt == "nerfstudio":
        camera.nerfstudio()  # refuse an unrepresentable lens before anything is written
    captures, total = committed_captures(store)
    if not captures:
        raise ExportError(f"{store.path}: no committed captures in raw/ yet")
    complete = bool(meta.get("complete")) and len(captures) == total
    prov = _provenance(store, fmt, captures, total, complete, camera)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        tmp.chmod(0o755)  # mkdtemp makes it private; the export is an ordinary folder
        (tmp / "images").mkdir()
        linked = 0
        with progress_bar(len(captures), f"export {fmt}", progress) as advance:
            for c in captures:
                linked += _place_image(c.image, tmp / "images" / c.name,
                                       (camera.width, camera.height))
                advance()
        writer = _write_nerfstudio if fmt == "nerfstudio" else _write_colmap
        files = writer(tmp, captures, camera, prov)
        files += [f"images/{c.name}" for c in captures]
        (tmp / MARKER_NAME).write_text(json.dumps(prov, indent=1))  # last: the export is whole
        files.append(MARKER_NAME)
        if replace:
            old = out.with_name(f".{out.name}.old-{uuid.uuid4().hex[:8]}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            if out.exists():
                out.rmdir()  # empty
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ExportResult(out, fmt, tuple(files), len(captures), total, complete, linked)
