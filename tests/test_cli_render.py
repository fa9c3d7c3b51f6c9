"""CLI: render (camera and uv modes), orbit, and clear errors on bad input."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from typer.testing import CliRunner

from lightslab.cli import app
from lightslab.lightfield import (
    AnalyticScene,
    LightField,
    PinholeCamera,
    four_slab_box,
    look_at,
    save_lightfield,
)

runner = CliRunner()


@pytest.fixture(scope="module")
def small_lf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    slabs = four_slab_box(half_uv=4, uv_n=4, st_n=32)
    scene = AnalyticScene().add_sphere([0, 0, 0], 0.8, freq=2.0)
    path = tmp_path_factory.mktemp("lf") / "box.lf"
    save_lightfield(LightField(slabs, [scene.sample_slab(s) for s in slabs]), path, progress=False)
    return path


def test_render_camera_json(small_lf: Path, tmp_path: Path) -> None:
    cam = PinholeCamera(60, 60, 31.5, 31.5, 64, 48, look_at([0.5, 0.3, 3.0], [0, 0, 0]))
    cam.save(tmp_path / "cam.json")
    out = tmp_path / "view.png"
    res = runner.invoke(
        app,
        [
            "render",
            str(small_lf),
            "--camera",
            str(tmp_path / "cam.json"),
            "--mode",
            "uvst",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    img = iio.imread(out)
    assert img.shape == (48, 64, 3)
    assert img.max() > 50  # the sphere is in view


def test_render_uv_with_refocus_and_aperture(small_lf: Path, tmp_path: Path) -> None:
    out = tmp_path / "uv.png"
    res = runner.invoke(
        app,
        [
            "render",
            str(small_lf),
            "--uv",
            "1.5",
            "2.25",
            "--slab",
            "2",
            "--disparity",
            "0.5",
            "--aperture",
            "3",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    assert iio.imread(out).shape == (32, 32, 3)


def test_orbit_gif(small_lf: Path, tmp_path: Path) -> None:
    out = tmp_path / "orbit.gif"
    res = runner.invoke(app, ["orbit", str(small_lf), "--frames", "4", "--size", "32", "--out", str(out)])
    assert res.exit_code == 0, res.output
    frames = iio.imread(out)
    assert frames.shape[0] == 4
    # every frame sees the object: orbit cameras stay inside the slabs' lines
    assert all(f[..., :3].max() > 50 for f in frames)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--uv", "9", "0"], "outside"),
        (["--camera", "missing.json"], "missing.json"),
        ([], "exactly one of"),
    ],
)
def test_render_errors_are_one_clear_line(
    small_lf: Path, tmp_path: Path, args: list[str], message: str
) -> None:
    res = runner.invoke(app, ["render", str(small_lf), *args, "--out", str(tmp_path / "x.png")])
    assert res.exit_code == 2
    assert message in res.output
    assert "Traceback" not in res.output


def test_bad_camera_json_names_file_and_line(small_lf: Path, tmp_path: Path) -> None:
    bad = tmp_path / "cam.json"
    bad.write_text('{"fx": 1,\n "fy": }')
    res = runner.invoke(
        app, ["render", str(small_lf), "--camera", str(bad), "--out", str(tmp_path / "x.png")]
    )
    assert res.exit_code == 2
    assert f"{bad}:2" in res.output.replace("\n", "")


def test_info_json_shape(small_lf: Path) -> None:
    res = runner.invoke(app, ["info", str(small_lf), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    s = d["slabs"][0]
    assert np.array(s["uv"]).shape == (4, 4) and np.array(s["st_tex"]).shape == (4, 2)
    assert s["uv_samples"] == [4, 4] and s["st_samples"] == [32, 32]
