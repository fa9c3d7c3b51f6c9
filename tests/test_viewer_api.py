"""The browser viewer's HTTP API (docs/viewer-api.md), without a browser: the manifest and
the binary bodies carry enough to decode every layout and to place every slab, errors are
JSON naming the problem, a store filling in shows its views as they arrive, and the daemon
serves the same page at /viewer/."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from starlette.testclient import TestClient
from test_compression import FAST, synthetic_lf

from lightslab.cli._view import viewer_data_for
from lightslab.compression import compress_lightfield, load_lfz
from lightslab.lightfield import LightFieldStore, PinholeCamera, look_at, save_lightfield, slab_pixel_map
from lightslab.viewer import viewer_app

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-c", "from lightslab.cli import main; main()"]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("viewer-api")
    lf = synthetic_lf(nv=4, nu=6, nt=20, ns=24, n_slabs=2)
    save_lightfield(lf, d / "lf")
    out: dict[str, Any] = {"lf": lf, "dir": d}
    for name, mode, tile, shear in (("paper", "paper", (2, 2, 2, 2), None),
                                    ("ordered", "ordered", (1, 2, 4, 2), None),
                                    ("ycc", "ycc", (2, 2, 2, 2), None),
                                    ("residual", "residual", (2, 2, 2, 2), None),
                                    ("sheared", "ordered", (2, 2, 2, 2), -1.0),
                                    ("predictive", "predictive", (2, 2, 2, 2), None)):
        compress_lightfield(lf, d / f"{name}.lfz", FAST.with_(mode=mode, tile=tile, shear=shear))
    return out


def client(path: Path) -> TestClient:
    return TestClient(viewer_app(lambda: viewer_data_for(path)))


def _arr(c: TestClient, url: str, dtype: str, shape: list[int]) -> np.ndarray:
    r = c.get(url)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/octet-stream"
    a = np.frombuffer(r.content, dtype=dtype)
    assert a.size == int(np.prod(shape)), (url, a.size, shape)
    return a.reshape(shape)


def decode_from_api(c: TestClient, m: dict[str, Any], k: int) -> np.ndarray:
    """Stage 2 from the API's bodies alone (what the fragment shader does), in numpy."""
    nv, nu, nt, ns = m["slabs"][k]["shape"]
    iv, iu, row, col = np.meshgrid(np.arange(nv), np.arange(nu), np.arange(nt), np.arange(ns),
                                   indexing="ij")
    acc = np.zeros((nv, nu, nt, ns, 3), np.int64)
    for j, st in enumerate(m["stages"]):
        V, U, T, S = st["tile"]
        cb = _arr(c, f"/api/stage/{j}/codebook.bin", "<i2", [st["n_codewords"], V * U * T * S, 3])
        ix = _arr(c, f"/api/stage/{j}/indices/{k}.bin", "<u2", st["grid"][k])
        r = row + np.asarray(st["shift_row"][k])[iv]
        s = col + np.asarray(st["shift_col"][k])[iu]
        code = ix[iv // V, iu // U, r // T, s // S]
        off = (((iv % V) * U + iu % U) * T + r % T) * S + s % S
        acc += cb[code, off]
    return np.clip(acc, 0, 255).astype(np.uint8)


def test_raw_manifest_and_samples(files: dict[str, Any]) -> None:
    lf = files["lf"]
    c = client(files["dir"] / "lf")
    m = c.get("/api/lightfield.json").json()
    assert (m["format"], m["version"], m["kind"], m["layout"]) == ("lightslab-web", 1, "raw", "raw")
    assert m["views_in"] == m["views_total"] == 2 * 4 * 6 and not m["live"]
    assert m["bytes"] == sum(a.size for a in lf.samples)
    for k in range(2):
        assert m["slabs"][k]["shape"] == [4, 6, 20, 24]
        assert m["slabs"][k]["captured"] == "1" * 24
        a = _arr(c, f"/api/raw/{k}.bin", "u1", [4, 6, 20, 24, 3])
        assert np.array_equal(a, lf.samples[k])
    views = _arr(c, "/api/raw/1.bin?views=0,7,23", "u1", [3, 20, 24, 3])
    assert np.array_equal(views, lf.samples[1][[0, 1, 3], [0, 1, 5]])


@pytest.mark.parametrize("name", ["paper", "ordered", "ycc", "residual", "sheared"])
def test_vq_form_decodes_to_the_renderers_samples(files: dict[str, Any], name: str) -> None:
    path = files["dir"] / f"{name}.lfz"
    src = load_lfz(path)
    c = client(path)
    m = c.get("/api/lightfield.json").json()
    mode = "ordered" if name == "sheared" else name
    assert (m["kind"], m["layout"], m["prediction"]) == ("vq", mode, None)
    if name == "sheared":  # tiles follow a focal plane: the per-view shifts matter
        assert any(any(r) for r in m["stages"][0]["shift_col"])
    assert len(m["stages"]) == (2 if mode == "residual" else 1)
    # the page holds the compressed form: far fewer bytes than the samples
    assert m["bytes"] < 0.5 * sum(a.size for a in files["lf"].samples)
    dec = src.to_lightfield()
    for k in range(2):
        assert np.array_equal(decode_from_api(c, m, k), dec.samples[k])


def test_predictive_form_carries_references_and_entries(files: dict[str, Any]) -> None:
    path = files["dir"] / "predictive.lfz"
    src = load_lfz(path)
    pred = src.prediction
    assert pred is not None
    c = client(path)
    m = c.get("/api/lightfield.json").json()
    p = m["prediction"]
    assert (m["layout"], p["block_uv"], p["block_st"], p["n_disp"], p["phase_step"]) == (
        "predictive", pred.block_uv, pred.block_st, pred.n_disp, pred.phase_step)
    for k in range(2):
        refs = _arr(c, f"/api/prediction/{k}/refs.bin", "u1", [len(p["ref_uv"][k]), 20, 24, 3])
        assert np.array_equal(refs, pred.refs[k])
        assert p["ref_uv"][k] == np.asarray(pred.ref_uv[k]).tolist()
        ent = _arr(c, f"/api/prediction/{k}/entries.bin", "<u2", p["grid"][k])
        assert np.array_equal(ent, pred.entries[k])


def _pixel_maps_from_json(slab: dict[str, Any], cam: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """slab_pixel_map recomputed from the manifest alone, as the page does."""
    C_h = np.append(cam.centre, 1.0)
    K_inv = np.linalg.inv(cam.K)
    D = np.zeros((4, 3))
    D[:3] = cam.T_world_cam[:3, :3] @ K_inv
    out = []
    for q in (slab["uv"], slab["st"]):
        plane, M_inv = np.asarray(q["plane"]), np.asarray(q["M_inv"])
        a = float(C_h @ plane)
        N = (np.outer(C_h, plane) - a * np.eye(4)) @ D
        A = M_inv @ N
        out.append(A / np.abs(A).max())
    return out[0], out[1]


def test_manifest_geometry_reproduces_the_cpu_pixel_maps(files: dict[str, Any]) -> None:
    lf = files["lf"]
    m = client(files["dir"] / "lf").get("/api/lightfield.json").json()
    for eye in ([0.3, -0.2, 2.5], [-1.5, 0.4, 3.0]):
        T = look_at(np.array(eye), np.zeros(3), np.array([0.0, -1.0, 0.0]))
        cam = PinholeCamera(40.0, 40.0, 31.5, 23.5, 64, 48, T)
        for k, slab in enumerate(lf.slabs):
            A_uv, A_st = _pixel_maps_from_json(m["slabs"][k], cam)
            ref = slab_pixel_map(cam, slab)
            np.testing.assert_allclose(A_uv, ref.A_uv, rtol=0, atol=1e-12)
            np.testing.assert_allclose(A_st, ref.A_st, rtol=0, atol=1e-12)
            # texture -> index affines and edges round-trip the slab's own
            (su, ou), (sv, ov) = slab.uv_index_affine()
            assert m["slabs"][k]["uv_index_affine"] == [su, ou, sv, ov]
            np.testing.assert_array_equal(m["slabs"][k]["st"]["tex_edges"], slab.st.tex_edges)


def test_errors_are_json_naming_the_problem(files: dict[str, Any], tmp_path: Path) -> None:
    r = client(tmp_path / "nothing.lfz").get("/api/lightfield.json")
    assert r.status_code == 404 and "nothing.lfz" in r.json()["error"]
    # a format version from the future
    data = bytearray((files["dir"] / "paper.lfz").read_bytes())
    data[4:6] = (99).to_bytes(2, "little")
    (tmp_path / "future.lfz").write_bytes(bytes(data))
    r = client(tmp_path / "future.lfz").get("/api/lightfield.json")
    assert r.status_code == 422 and "future.lfz" in r.json()["error"] and "99" in r.json()["error"]
    c = client(files["dir"] / "paper.lfz")
    c.get("/api/lightfield.json")
    for url, code, words in (("/api/stage/3/codebook.bin", 404, "stage 3"),
                             ("/api/raw/0.bin", 404, "VQ form"),
                             ("/api/prediction/0/refs.bin", 404, "no view prediction"),
                             ("/api/stage/0/indices/2.bin", 404, "slab 2"),
                             ("/api/nowhere", 404, "/api/nowhere")):
        r = c.get(url)
        assert r.status_code == code and words in r.json()["error"], (url, r.text)
    r = client(files["dir"] / "lf").get("/api/raw/0.bin?views=1,x")
    assert r.status_code == 400 and "views" in r.json()["error"]
    r = client(files["dir"] / "lf").get("/api/raw/0.bin?views=24")
    assert r.status_code == 404 and "view 24" in r.json()["error"]


def test_a_store_filling_in_shows_its_views_as_they_arrive(files: dict[str, Any], tmp_path: Path) -> None:
    lf = files["lf"]
    store = LightFieldStore.create(tmp_path / "scan", lf.slabs, {})
    c = client(tmp_path / "scan")
    m = c.get("/api/lightfield.json").json()
    assert (m["live"], m["views_in"], m["views_total"], m["revision"]) == (True, 0, 48, 0)
    store.write_image(0, 1, 2, lf.samples[0][1, 2])
    store.write_image(1, 3, 5, lf.samples[1][3, 5])
    m = c.get("/api/lightfield.json").json()
    assert (m["views_in"], m["revision"]) == (2, 2)
    assert m["slabs"][0]["captured"] == "0" * 8 + "1" + "0" * 15
    assert m["slabs"][1]["captured"] == "0" * 23 + "1"
    v = _arr(c, "/api/raw/0.bin?views=8", "u1", [1, 20, 24, 3])
    assert np.array_equal(v[0], lf.samples[0][1, 2])
    r = c.get("/api/raw/0.bin?views=9")
    assert r.status_code == 404 and "not captured" in r.json()["error"]
    for k in range(2):
        for iv in range(4):
            store.write_row(k, iv, lf.samples[k][iv])
    m = c.get("/api/lightfield.json").json()
    assert (m["live"], m["views_in"]) == (False, 48)


def test_page_without_bundle_says_how_to_build_it(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                  files: dict[str, Any]) -> None:
    from lightslab.viewer import _web

    monkeypatch.setattr(_web, "STATIC_DIR", tmp_path)
    r = client(files["dir"] / "lf").get("/")
    assert r.status_code == 503 and "make setup" in r.text and 'id="error"' not in r.text


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO)


def test_cli_view_refuses_bad_input_in_one_line(files: dict[str, Any], tmp_path: Path) -> None:
    r = _cli("view", str(tmp_path / "missing.lfz"))
    assert r.returncode == 2 and "missing.lfz" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = _cli("view", str(files["dir"] / "paper.lfz"), "--port", str(port))
    assert r.returncode == 2 and f"127.0.0.1:{port}" in r.stderr and "--port" in r.stderr


def test_cli_view_serves_and_prints_the_url(files: dict[str, Any]) -> None:
    import httpx

    p = subprocess.Popen([*CLI, "view", str(files["dir"] / "ycc.lfz"),
                          "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=REPO)
    try:
        assert p.stdout is not None
        url = p.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and url.endswith("/")
        m = httpx.get(url + "api/lightfield.json", timeout=10).json()
        assert (m["name"], m["layout"]) == ("ycc.lfz", "ycc")
    finally:
        p.terminate()
        p.wait(10)


def test_daemon_serves_the_viewer(tmp_path: Path, files: dict[str, Any]) -> None:
    from lightslab.daemon._api import create_app
    from lightslab.daemon._models import DaemonState, ScanRecord

    class Service:
        def __init__(self) -> None:
            self.scans: list[ScanRecord] = []

        def list_scans(self) -> list[ScanRecord]:
            return self.scans

        def status(self) -> Any:
            raise AssertionError("not used")

    svc = Service()
    app = create_app(svc, "tok")  # type: ignore[arg-type]
    c = TestClient(app, client=("127.0.0.1", 5000))
    r = c.get("/viewer/api/lightfield.json")
    assert r.status_code == 503 and "no light field scan" in r.json()["error"]
    store_path = tmp_path / "scan"
    store = LightFieldStore.create(store_path, files["lf"].slabs, {})
    store.write_image(0, 0, 0, files["lf"].samples[0][0, 0])
    svc.scans.append(ScanRecord(id="s1", state=DaemonState.SCANNING, recipe={}, recipe_hash="h",
                                output=str(store_path), images_total=48))
    m = c.get("/viewer/api/lightfield.json").json()
    assert (m["live"], m["views_in"], m["name"]) == (True, 1, "scan s1")
    remote = TestClient(app, client=("192.0.2.7", 5000))
    assert remote.get("/viewer/api/lightfield.json").status_code == 401
    ok = remote.get("/viewer/api/lightfield.json", headers={"Authorization": "Bearer tok"})
    assert ok.status_code == 200
    assert json.loads(ok.content)["views_in"] == 1
