"""``lightslab import``, ``export`` and ``info`` through Typer's test runner."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lightslab.cli import app
from lightslab.lightfield import LightFieldStore, open_lightfield
from lightslab.lightfield.formats import read_lightpack

runner = CliRunner()


def flat(text: str) -> str:
    """Output with rich's line wrapping undone."""
    return text.replace("\n", "")


@pytest.fixture(scope="session")
def cli_stores(
    lego_dir: Path, dragon_lid: Path, tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Path]:
    """Import both real sets once through the CLI."""
    d = tmp_path_factory.mktemp("cli")
    out = {"lego": d / "lego.lf", "dragon": d / "dragon.lf"}
    for kind, src, name in (("stanford", lego_dir, "lego"), ("lightpack", dragon_lid, "dragon")):
        res = runner.invoke(app, ["import", kind, str(src), "--out", str(out[name])])
        assert res.exit_code == 0, res.output
        assert "images" in res.stdout and str(src) in flat(res.stdout)
    return out


def test_help_on_every_command() -> None:
    for cmd in ("import", "export", "info"):
        res = runner.invoke(app, [cmd, "--help"])
        assert res.exit_code == 0, res.output
        assert "Usage" in res.output and "--help" in res.output


def test_import_makes_verified_stores(cli_stores: dict[str, Path], dragon_lid: Path) -> None:
    lego = LightFieldStore.open(cli_stores["lego"], mode="r")
    assert lego.missing_images() == [] and lego.slabs[0].shape == (17, 17, 256, 256)
    dragon = open_lightfield(cli_stores["dragon"])
    direct = read_lightpack(dragon_lid, progress=False)
    for a, b in zip(dragon.samples, direct.samples, strict=True):
        np.testing.assert_array_equal(a, b)


def test_info_json(cli_stores: dict[str, Path]) -> None:
    res = runner.invoke(app, ["info", str(cli_stores["dragon"]), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert len(info["slabs"]) == 4
    for slab in info["slabs"]:
        assert np.asarray(slab["uv"]).shape == (4, 4)
        assert np.asarray(slab["st"]).shape == (4, 4)
        assert np.asarray(slab["uv_tex"]).shape == (4, 2)
        assert np.asarray(slab["st_tex"]).shape == (4, 2)
        assert slab["uv_samples"] == [4, 4]  # [U, V]
        assert slab["st_samples"] == [128, 128]  # [T, S]
    assert info["slabs"][0]["uv"][1] == [10.0, -10.0, 10.0, 1.0]
    assert info["n_samples"] == 4 * 16 * 128 * 128
    assert info["n_images"] == 64 and info["missing_images"] == 0
    assert info["metadata"]["source"]["format"] == "lightpack"
    assert info["kind"] == "store" and info["disk_bytes"] > 0

    res = runner.invoke(app, ["info", str(cli_stores["lego"]), "--json", "--verify"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["slabs"][0]["uv_samples"] == [17, 17]
    assert info["slabs"][0]["st_samples"] == [256, 256]
    assert info["verified"] is True


def test_info_human(cli_stores: dict[str, Path], dragon_lid: Path) -> None:
    res = runner.invoke(app, ["info", str(cli_stores["dragon"])])
    assert res.exit_code == 0, res.output
    for text in ("W4/dragon", "4 x 4", "128 x 128", "64 images", "lightpack", "MB"):
        assert text in res.stdout
    # A .lid can be summarised without importing it.
    res = runner.invoke(app, ["info", str(dragon_lid), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["kind"] == "lightpack"


def test_info_on_a_stanford_folder(lego_dir: Path) -> None:
    res = runner.invoke(app, ["info", str(lego_dir), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["kind"] == "stanford" and info["n_images"] == 289
    assert info["slabs"][0]["uv"][0] == [-8.0, -8.0, 0.0, 1.0]


def test_export_lightpack_and_stanford_round_trip(
    cli_stores: dict[str, Path], tmp_path: Path
) -> None:
    dragon = open_lightfield(cli_stores["dragon"])
    res = runner.invoke(
        app,
        [
            "export",
            str(cli_stores["dragon"]),
            "--format",
            "lightpack",
            "--out",
            str(tmp_path / "lp"),
        ],
    )
    assert res.exit_code == 0, res.output
    lid = tmp_path / "lp" / "unit4.lid"
    assert lid.is_file() and (tmp_path / "lp" / "E4" / "dragon.3.3.tif").is_file()
    res = runner.invoke(app, ["import", "lightpack", str(lid), "--out", str(tmp_path / "again")])
    assert res.exit_code == 0, res.output
    again = open_lightfield(tmp_path / "again")
    assert [s.to_dict() for s in again.slabs] == [s.to_dict() for s in dragon.slabs]
    for a, b in zip(again.samples, dragon.samples, strict=True):
        np.testing.assert_array_equal(a, b)

    # Stanford holds one slab: without --slab it is a one-line error, with it it works.
    st_out = tmp_path / "st"
    res = runner.invoke(
        app, ["export", str(cli_stores["dragon"]), "-f", "stanford", "-o", str(st_out)]
    )
    assert res.exit_code == 2 and "holds one slab" in flat(res.output)
    res = runner.invoke(
        app,
        ["export", str(cli_stores["dragon"]), "-f", "stanford", "-o", str(st_out), "--slab", "1"],
    )
    assert res.exit_code == 0, res.output
    assert len(list(st_out.glob("out_*_*.png"))) == 16
    res = runner.invoke(app, ["import", "stanford", str(st_out), "--out", str(tmp_path / "st.lf")])
    assert res.exit_code == 0, res.output
    np.testing.assert_array_equal(open_lightfield(tmp_path / "st.lf").samples[0], dragon.samples[1])


def lid_of(stores: dict[str, Path]) -> Path:
    return Path(open_lightfield(stores["dragon"], verify=False).metadata["source"]["path"])


def test_cli_errors_are_one_line(cli_stores: dict[str, Path], tmp_path: Path) -> None:
    res = runner.invoke(
        app, ["import", "lightpack", str(tmp_path / "no.lid"), "--out", str(tmp_path / "x")]
    )
    assert res.exit_code == 2
    assert "no such .lid file" in flat(res.output) and "Traceback" not in res.output
    # An existing store is kept unless --overwrite.
    res = runner.invoke(
        app, ["import", "lightpack", str(lid_of(cli_stores)), "--out", str(cli_stores["dragon"])]
    )
    assert res.exit_code == 2 and "--overwrite" in flat(res.output)
    assert open_lightfield(cli_stores["dragon"]).slabs[0].name == "N4/dragon"
    res = runner.invoke(app, ["info", str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "no such light field" in flat(res.output)
    lid = tmp_path / "t.lid"
    lid.write_text("SLAB 0 x\nBOGUS 1\n")
    res = runner.invoke(app, ["import", "lightpack", str(lid), "--out", str(tmp_path / "y")])
    assert res.exit_code == 2 and "t.lid:2: unknown keyword 'BOGUS'" in flat(res.output)
    res = runner.invoke(app, ["import", "bogus", str(lid), "--out", str(tmp_path / "y")])
    assert res.exit_code != 0


def test_export_into_an_existing_folder_is_staged(cli_stores: dict[str, Path], tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """Exporting into an existing --out: a clash without --overwrite, and a writer that
    fails half-way with it, leave every file there as it was; a whole export replaces only
    the files it writes."""
    from lightslab.cli import _formats

    out = tmp_path / "st"
    args = ["export", str(cli_stores["dragon"]), "-f", "stanford", "-o", str(out), "--slab", "1"]
    assert runner.invoke(app, args).exit_code == 0
    (out / "notes.txt").write_text("mine")
    first = sorted(out.glob("out_*_*.png"))
    before = {p.name: p.read_bytes() for p in first}
    first[0].write_bytes(b"edited")
    # a clash without --overwrite: refused, nothing moved
    res = runner.invoke(app, [*args[:-2], "--slab", "2"])
    assert res.exit_code == 2 and "--overwrite" in flat(res.output), res.output
    assert first[0].read_bytes() == b"edited"
    # --overwrite, but the writer fails after some images: nothing in --out changes
    real = _formats.write_stanford

    def half(field, dest, **kw):
        real(field, dest, **kw)
        raise OSError("disk full")

    monkeypatch.setattr(_formats, "write_stanford", half)
    res = runner.invoke(app, [*args[:-2], "--slab", "2", "--overwrite"])
    assert res.exit_code != 0
    assert first[0].read_bytes() == b"edited" and (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []
    assert not any(p.name.startswith(".st") for p in tmp_path.iterdir()), "staging left behind"
    # --overwrite, whole: every image replaced, the user's own file kept
    monkeypatch.setattr(_formats, "write_stanford", real)
    assert runner.invoke(app, [*args, "--overwrite"]).exit_code == 0
    assert {p.name: p.read_bytes() for p in sorted(out.glob("out_*_*.png"))} == before
    assert (out / "notes.txt").read_text() == "mine"
