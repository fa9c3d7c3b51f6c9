"""``lightslab compress`` / ``decompress`` on a store."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from test_compression import synthetic_lf
from typer.testing import CliRunner

from lightslab.cli import app
from lightslab.compression import load_lfz, psnr
from lightslab.lightfield import open_lightfield, save_lightfield


def test_cli_round_trip(tmp_path: Path) -> None:
    lf = synthetic_lf(nv=4, nu=4, nt=16, ns=16)
    save_lightfield(lf, tmp_path / "lf", progress=False)
    runner = CliRunner()
    r = runner.invoke(app, ["compress", str(tmp_path / "lf"), "--out", str(tmp_path / "x.lfz"),
                            "--codebook", "32", "--mode", "paper", "--entropy", "gzip",
                            "--niter", "3"])
    assert r.exit_code == 0, r.output
    assert "ratio" in r.output and "PSNR" in r.output and "train" in r.output
    assert "buy rate with fetch time" not in r.output  # said of predictive files only
    src = load_lfz(tmp_path / "x.lfz")
    assert src.stages[0].n_codewords == 32
    r = runner.invoke(app, ["decompress", str(tmp_path / "x.lfz"), "--out",
                            str(tmp_path / "back"), "--reference", str(tmp_path / "lf")])
    assert r.exit_code == 0, r.output
    back = open_lightfield(tmp_path / "back")
    assert np.array_equal(back.samples[0], src.decode_slab(0))
    assert f"{psnr(lf, back):.2f} dB" in r.output


def test_cli_predictive_ppmd(tmp_path: Path) -> None:
    lf = synthetic_lf(nv=4, nu=4, nt=16, ns=16)
    save_lightfield(lf, tmp_path / "lf", progress=False)
    r = CliRunner().invoke(app, [
        "compress", str(tmp_path / "lf"), "--out", str(tmp_path / "p.lfz"), "--mode",
        "predictive", "--codebook", "16", "--ref-spacing", "2", "--ref-quality", "101",
        "--pred-block", "8", "--entropy", "ppmd", "--rd-lambda", "100", "--niter", "3"])
    assert r.exit_code == 0, r.output
    assert "predict" in r.output and "mode predictive" in r.output
    assert "buy rate with fetch time" in r.output  # the speed trade-off is said
    src = load_lfz(tmp_path / "p.lfz")
    assert src.prediction is not None and src.prediction.block_st == 8
    assert len(src.prediction.refs[0]) == 5  # one per 2 x 2 views, plus the flat one
    assert psnr(lf, src) > 25.0
    r = CliRunner().invoke(app, ["compress", str(tmp_path / "lf"), "--out",
                                 str(tmp_path / "q.lfz"), "--mode", "predictive",
                                 "--pred-block", "3"])
    assert r.exit_code == 2 and "power of two" in r.output
    assert not (tmp_path / "q.lfz").exists()


def test_cli_warp(tmp_path: Path) -> None:
    lf = synthetic_lf(nv=4, nu=4, nt=16, ns=16)
    save_lightfield(lf, tmp_path / "lf", progress=False)
    r = CliRunner().invoke(app, [
        "compress", str(tmp_path / "lf"), "--out", str(tmp_path / "w.lfz"), "--mode", "warp",
        "--ref-spacing", "2", "--ref-quality", "95", "--max-disparity", "1"])
    assert r.exit_code == 0, r.output
    assert "mode warp" in r.output and "no residual" in r.output and "phase" not in r.output
    assert "buy rate with fetch time" not in r.output  # warp files fetch fast
    src = load_lfz(tmp_path / "w.lfz")
    assert src.prediction is not None and src.prediction.phase_step == 2
    assert src.packed_fetch.py_func.__name__ == "fetch_pw"
    r = CliRunner().invoke(app, [
        "compress", str(tmp_path / "lf"), "--out", str(tmp_path / "x.lfz"), "--mode", "warp",
        "--phase-step", "3"])
    assert r.exit_code == 2 and "--phase-step must be 1, 2 or 4" in r.output
    assert not (tmp_path / "x.lfz").exists()


def test_cli_errors_are_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    (tmp_path / "bad.lfz").write_bytes(b"LFZ\x1a garbage")
    r = runner.invoke(app, ["decompress", str(tmp_path / "bad.lfz"), "--out",
                            str(tmp_path / "o")])
    assert r.exit_code == 2
    assert "bad.lfz" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["compress", str(tmp_path / "missing"), "--out",
                            str(tmp_path / "y.lfz")])
    assert r.exit_code == 2


def test_cli_targets(tmp_path: Path) -> None:
    """--target-ratio and --target-psnr: every trial printed with its time, then the search
    and the chosen file's figures (landing itself: tests/test_ratecontrol.py)."""
    lf = synthetic_lf(nv=8, nu=8, nt=32, ns=32)
    save_lightfield(lf, tmp_path / "lf", progress=False)
    r = CliRunner().invoke(app, ["compress", str(tmp_path / "lf"), "--out",
                                 str(tmp_path / "r.lfz"), "--target-ratio", "4",
                                 "--budget-s", "10", "--niter", "3"])
    assert r.exit_code == 0, r.output
    assert "scout" in r.output and " s)" in r.output and "search for 4:1" in r.output
    assert float(r.output.split("ratio ")[1].split(":1")[0]) >= 4.0
    r = CliRunner().invoke(app, ["compress", str(tmp_path / "lf"), "--out",
                                 str(tmp_path / "p.lfz"), "--target-psnr", "25",
                                 "--budget-s", "10", "--niter", "3"])
    assert r.exit_code == 0, r.output
    assert "search for 25 dB" in r.output
    assert psnr(lf, load_lfz(tmp_path / "p.lfz")) >= 25.0
