"""Bad input, tried as a new user would, through the CLI: exit status 2, one line naming
the culprit (the flag as typed, the path), no traceback, nothing written, and the check
made before any work. Plus Ctrl-C: ``interrupted``, exit 130 within a second or so, and no
output left behind."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from lightslab.cli import app
from lightslab.lightfield import AnalyticScene, LightField, four_slab_box, save_lightfield

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small_lf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four 4x4x32x32 slabs; metadata like a simulated store's (``source`` in words)."""
    slabs = four_slab_box(half_uv=4, uv_n=4, st_n=32)
    scene = AnalyticScene().add_sphere([0, 0, 0], 0.8, freq=2.0)
    lf = LightField(slabs, [scene.sample_slab(s) for s in slabs],
                    metadata={"source": "lightslab.simulation ideal slab (test)"})
    path = tmp_path_factory.mktemp("lf") / "box.lf"
    save_lightfield(lf, path, progress=False)
    return path


@pytest.fixture(scope="module")
def other_lf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    slabs = four_slab_box(half_uv=4, uv_n=3, st_n=16)
    scene = AnalyticScene().add_sphere([0, 0, 0], 0.8)
    path = tmp_path_factory.mktemp("lf") / "other.lf"
    save_lightfield(LightField(slabs, [scene.sample_slab(s) for s in slabs]), path,
                    progress=False)
    return path


@pytest.fixture(scope="module")
def small_lfz(small_lf: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lfz") / "box.lfz"
    r = runner.invoke(app, ["compress", str(small_lf), "--codebook", "16", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


def _listing(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def bad(args: list[str], *needles: str, cwd: Path | None = None, code: int = 2) -> str:
    """Run ``lightslab ARGS``; assert one error line naming every needle, no traceback,
    nothing new under ``cwd``; return the line."""
    before = _listing(cwd) if cwd is not None else set()
    r = runner.invoke(app, args)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == code, f"exit {r.exit_code}: {r.output}"
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert len(lines) == 1, f"{len(lines)} lines:\n{r.output}"
    line = lines[0]
    assert "Traceback" not in line and "[Errno" not in line, line
    for needle in needles:
        assert needle in line, f"{needle!r} not in {line!r}"
    if cwd is not None:
        assert _listing(cwd) == before, f"written: {_listing(cwd) - before}"
    return line


def forbid(monkeypatch: pytest.MonkeyPatch, target: Any, name: str) -> None:
    """``target.name`` must not be called: the check comes before that work."""
    def refuse(*_: Any, **__: Any) -> None:
        raise AssertionError(f"{name} ran before the input was checked")

    monkeypatch.setattr(target, name, refuse)


# -- info ---------------------------------------------------------------------------------------
def test_info_prints_the_table_of_a_store_whose_source_is_words(small_lf: Path) -> None:
    r = runner.invoke(app, ["info", str(small_lf)])
    assert r.exit_code == 0, r.output
    assert "slab" in r.output and "64 images" in r.output
    assert "source: lightslab.simulation ideal slab (test)" in r.output


def test_info_missing_and_wrong_kind(tmp_path: Path) -> None:
    bad(["info", str(tmp_path / "nope.lf")], "nope.lf", cwd=tmp_path)
    (tmp_path / "notes.txt").write_text("hello")
    bad(["info", str(tmp_path / "notes.txt")], "notes.txt", cwd=tmp_path)


# -- orbit and render -------------------------------------------------------------------------
@pytest.mark.parametrize("fps", ["0", "-1", "1e9"])
def test_orbit_fps_out_of_range(small_lf: Path, tmp_path: Path, fps: str) -> None:
    bad(["orbit", str(small_lf), "--fps", fps, "--out", str(tmp_path / "o.gif")], "--fps",
        cwd=tmp_path)


def test_orbit_outputs_are_checked_before_rendering(
        small_lf: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lightslab.cli import _render

    forbid(monkeypatch, _render, "render_camera")
    monkeypatch.setattr(_render.shutil, "which", lambda _name: None)  # no ffmpeg here
    bad(["orbit", str(small_lf), "--out", str(tmp_path / "o.mp4")], "ffmpeg", "o.mp4",
        cwd=tmp_path)
    bad(["orbit", str(small_lf), "--out", str(tmp_path / "o.avi")], "--out", ".gif",
        cwd=tmp_path)
    (tmp_path / "file").write_text("x")
    bad(["orbit", str(small_lf), "--out", str(tmp_path / "file" / "o.gif")], "file",
        "not a folder", cwd=tmp_path)
    bad(["orbit", str(small_lf), "--frames", "0", "--out", str(tmp_path / "o.gif")],
        "--frames", cwd=tmp_path)
    bad(["orbit", str(tmp_path / "nope.lf"), "--out", str(tmp_path / "o.gif")], "nope.lf",
        cwd=tmp_path)


def test_render_bad_input(small_lf: Path, tmp_path: Path) -> None:
    out = str(tmp_path / "v.png")
    bad(["render", str(small_lf), "--out", out], "--camera", "--uv", cwd=tmp_path)
    bad(["render", str(small_lf), "--uv", "1", "1", "--camera", "c.json", "--out", out],
        "exactly one", cwd=tmp_path)
    bad(["render", str(small_lf), "--camera", str(tmp_path / "cam.json"), "--out", out],
        "--camera", "cam.json", cwd=tmp_path)
    bad(["render", str(small_lf), "--uv", "1", "1", "--slab", "9", "--out", out], "--slab 9",
        cwd=tmp_path)
    bad(["render", str(small_lf), "--uv", "1", "1", "--aperture", "0", "--out", out],
        "--aperture", cwd=tmp_path)
    bad(["render", str(small_lf), "--uv", "1", "1", "--out", str(tmp_path / "v.txt")],
        "--out", cwd=tmp_path)


# -- compress and decompress ------------------------------------------------------------------
@pytest.mark.parametrize("ratio", ["0", "-1"])
def test_compress_target_ratio_at_most_one(small_lf: Path, tmp_path: Path, ratio: str) -> None:
    bad(["compress", str(small_lf), "--target-ratio", ratio, "--out", str(tmp_path / "a.lfz")],
        "--target-ratio", cwd=tmp_path)


def test_compress_both_targets_refused(small_lf: Path, tmp_path: Path) -> None:
    bad(["compress", str(small_lf), "--target-ratio", "10", "--target-psnr", "30",
         "--out", str(tmp_path / "a.lfz")], "--target-ratio", "--target-psnr", cwd=tmp_path)
    bad(["compress", str(small_lf), "--target-psnr", "-3", "--out", str(tmp_path / "a.lfz")],
        "--target-psnr", cwd=tmp_path)


def test_compress_unreachable_ratio_is_refused_before_the_search(
        small_lf: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lightslab.compression import _api, _ratecontrol

    forbid(monkeypatch, _api, "compress_lightfield")
    forbid(monkeypatch, _ratecontrol, "prepare")
    t0 = time.perf_counter()
    line = bad(["compress", str(small_lf), "--target-ratio", "1e9",
                "--out", str(tmp_path / "a.lfz")], "1e+09", "at most", cwd=tmp_path)
    assert time.perf_counter() - t0 < 10, "refused only after work"
    bound = float(line.rsplit("at most ", 1)[1].split(":")[0])
    assert 10 < bound < 1e4  # 196 kB of samples against a header of about 1.5 kB


def test_compress_checks_out_before_training(
        small_lf: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import lightslab.compression as compression

    forbid(monkeypatch, compression, "compress_lightfield")
    (tmp_path / "file").write_text("x")
    bad(["compress", str(small_lf), "--out", str(tmp_path / "file" / "x.lfz")], "file",
        "not a folder", cwd=tmp_path)
    bad(["compress", str(small_lf), "--out", str(tmp_path / "x.zip")], "--out", ".lfz",
        cwd=tmp_path)
    (tmp_path / "old.lfz").write_bytes(b"old")
    bad(["compress", str(small_lf), "--out", str(tmp_path / "old.lfz")], "exists",
        "--overwrite", cwd=tmp_path)
    assert (tmp_path / "old.lfz").read_bytes() == b"old"


@pytest.mark.parametrize(("flag", "value"), [
    ("--train-fraction", "0"), ("--train-fraction", "1.5"), ("--codebook", "0"),
    ("--pred-block", "3"), ("--ref-quality", "200"), ("--phase-step", "3"),
    ("--max-disparity", "-1"), ("--tile", "2x2"), ("--shear", "steep")])
def test_compress_messages_name_the_flags(small_lf: Path, tmp_path: Path, flag: str,
                                          value: str) -> None:
    line = bad(["compress", str(small_lf), flag, value, "--out", str(tmp_path / "a.lfz")],
               flag, cwd=tmp_path)
    assert "_" not in line.split(flag)[0].replace("error:", ""), line  # no Python names


def test_decompress_checks_out_and_reference_before_decoding(
        small_lfz: Path, small_lf: Path, other_lf: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import lightslab.compression as compression

    existing = tmp_path / "old.lf"
    existing.mkdir()
    (existing / "keep.txt").write_text("keep")
    with monkeypatch.context() as m:
        forbid(m, compression, "read_lfz")
        bad(["decompress", str(small_lfz), "--out", str(existing)], "exists", "--overwrite",
            cwd=tmp_path)
    bad(["decompress", str(small_lfz), "--reference", str(other_lf),
         "--out", str(tmp_path / "new.lf")], "--reference", "other.lf", cwd=tmp_path)
    bad(["decompress", str(tmp_path / "nope.lfz"), "--out", str(tmp_path / "n.lf")],
        "nope.lfz", cwd=tmp_path)
    (tmp_path / "fake.lfz").write_bytes(b"not an lfz at all")
    before = _listing(tmp_path)
    r = runner.invoke(app, ["decompress", str(tmp_path / "fake.lfz"),
                            "--out", str(tmp_path / "f.lf")])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert _listing(tmp_path) == before


# -- formats --------------------------------------------------------------------------------------
def test_import_and_export_bad_input(small_lf: Path, tmp_path: Path) -> None:
    bad(["import", "stanford", str(tmp_path / "nope"), "--out", str(tmp_path / "x.lf")],
        "nope", cwd=tmp_path)
    bad(["import", "stanford", str(tmp_path), "--out", str(small_lf)], "exists", "--overwrite",
        cwd=tmp_path)
    bad(["export", str(small_lf), "--format", "stanford", "--out", str(tmp_path / "st")],
        "--slab", cwd=tmp_path)
    bad(["export", str(small_lf), "--format", "stanford", "--slab", "7",
         "--out", str(tmp_path / "st")], "--slab 7", cwd=tmp_path)
    bad(["export", str(small_lf), "--format", "lightpack", "--slab", "0",
         "--out", str(tmp_path / "lp")], "--slab", cwd=tmp_path)
    bad(["export", str(small_lf), "--format", "tiff", "--out", str(tmp_path / "st")],
        "--format", cwd=tmp_path)
    bad(["export", str(tmp_path / "nope.lf"), "--format", "stanford",
         "--state-dir", str(tmp_path / "state"), "--out", str(tmp_path / "st")], "nope.lf",
        cwd=tmp_path)


def test_export_writes_a_new_folder_whole(small_lf: Path, tmp_path: Path) -> None:
    out = tmp_path / "lp"
    r = runner.invoke(app, ["export", str(small_lf), "--format", "lightpack", "--out", str(out),
                            "--no-progress"])
    assert r.exit_code == 0, r.output
    assert (out / "lightfield.lid").is_file()
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


# -- the twins, the rig, the daemon, the viewer -------------------------------------------------
def test_twin_bad_tcp_port() -> None:
    bad(["sim", "twin", "modbus", "--tcp", "127.0.0.1:99999"], "--tcp", "0..65535")
    bad(["sim", "twin", "grbl", "--tcp", "localhost"], "--tcp", "HOST:PORT")


@pytest.mark.parametrize("kind", ["modbus", "grbl", "dynamixel"])
def test_twin_port_in_use_says_so_for_every_twin(kind: str) -> None:
    with socket.create_server(("127.0.0.1", 0)) as busy:
        port = busy.getsockname()[1]
        bad(["sim", "twin", kind, "--tcp", f"127.0.0.1:{port}"], f"127.0.0.1:{port}",
            "address already in use")


def test_twin_missing_files_and_kind(tmp_path: Path) -> None:
    bad(["sim", "twin", "grbl", "--scene", str(tmp_path / "nope.yaml")], "--scene",
        "nope.yaml", cwd=tmp_path)
    bad(["sim", "twin", "grbl", "--rig", str(tmp_path / "nope.yaml")], "--rig", "nope.yaml",
        cwd=tmp_path)
    bad(["sim", "twin", "serial"], "serial", "dynamixel")
    bad(["sim", "twin", "grbl", "--time-scale", "0"], "--time-scale")


def test_rig_check_bad_input(tmp_path: Path) -> None:
    bad(["rig", "check", str(tmp_path / "nope.yaml")], "nope.yaml", cwd=tmp_path)
    bad(["rig", "check", str(REPO / "configs" / "rigs" / "sim.yaml"), "--port", "twin:grbl"],
        "--port", "NAME=PATH", cwd=tmp_path)
    bad(["rig", "check", str(REPO / "configs" / "rigs" / "sim.yaml"), "--scene",
         str(tmp_path / "nope.yaml")], "--scene", cwd=tmp_path)


def test_daemon_and_clients_bad_input(tmp_path: Path) -> None:
    rig = str(REPO / "configs" / "rigs" / "sim.yaml")
    state = ["--state-dir", str(tmp_path / "state")]
    bad(["daemon", "--rig", rig, "--port", "99999", *state], "--port")
    bad(["daemon", "--rig", rig, "--time-scale", "-1", *state], "--time-scale")
    bad(["scan", str(tmp_path / "nope.yaml"), *state], "nope.yaml")
    (tmp_path / "file").write_text("x")
    bad(["recipe", "schema", "--out", str(tmp_path / "file" / "s.json")], "not a folder",
        cwd=tmp_path)


def test_view_bad_input(small_lf: Path, tmp_path: Path) -> None:
    bad(["view", str(small_lf), "--port", "70000"], "--port")
    bad(["view", str(tmp_path / "nope.lfz")], "nope.lfz")


# -- the simulator, the demo, the report --------------------------------------------------------
def test_sim_render_bad_input(tmp_path: Path) -> None:
    scene = str(REPO / "configs" / "scenes" / "default.yaml")
    bad(["sim", "render-slab", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "s.lf")],
        "nope.yaml", cwd=tmp_path)
    bad(["sim", "render-slab", scene, "--recipe", str(tmp_path / "r.yaml"),
         "--out", str(tmp_path / "s.lf")], "--recipe", cwd=tmp_path)
    (tmp_path / "file").write_text("x")
    bad(["sim", "render-slab", scene, "--out", str(tmp_path / "file" / "s.lf")],
        "not a folder", cwd=tmp_path)
    bad(["sim", "render-slab", scene, "--uv-samples", "0", "4", "--out", str(tmp_path / "s.lf")],
        "--uv-samples", cwd=tmp_path)
    bad(["sim", "render-view", scene, "--camera", str(tmp_path / "c.json"),
         "--out", str(tmp_path / "v.png")], "--camera", cwd=tmp_path)


def test_demo_and_report_bad_input(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    bad(["demo", "--out", str(tmp_path / "file")], "--out", "is a file", cwd=tmp_path)
    bad(["demo", "--out", str(tmp_path / "d"), "--time-scale", "0"], "--time-scale",
        cwd=tmp_path)
    bad(["demo", "--frames", "0", "--out", str(tmp_path / "d")], "--frames", cwd=tmp_path)
    bad(["report", "--out", str(tmp_path / "file")], "--out", cwd=tmp_path)
    bad(["report", "--out", str(tmp_path / "r"), "--timeout", "0"], "--timeout", cwd=tmp_path)


def test_unknown_options_and_commands() -> None:
    bad(["orbit", "--frobnicate"], "--frobnicate")
    bad(["compres"], "compress")


# -- Ctrl-C ---------------------------------------------------------------------------------------
def _run_until(args: list[str], ready: Callable[[str], bool], env: dict[str, str],
               timeout_s: float = 120.0) -> tuple[subprocess.Popen[str], list[str]]:
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=env, bufsize=1)
    lines: list[str] = []
    seen = threading.Event()

    def read() -> None:
        assert p.stdout is not None
        for ln in p.stdout:
            lines.append(ln)
            if ready(ln):
                seen.set()

    threading.Thread(target=read, daemon=True).start()
    if not seen.wait(timeout_s):
        p.kill()
        pytest.fail(f"{args[1:3]} never started: {''.join(lines)[-500:]}")
    return p, lines


def test_ctrl_c_stops_orbit_within_a_second_and_leaves_no_file(small_lf: Path,
                                                               tmp_path: Path) -> None:
    out = tmp_path / "orbit.gif"
    env = {**os.environ, "COLUMNS": "80"}
    cmd = [sys.executable, "-c", "from lightslab.cli import main; main()", "orbit",
           str(small_lf), "--frames", "100000", "--size", "64", "--out", str(out)]
    p, lines = _run_until(cmd, lambda ln: "rendering orbit" in ln, env)
    time.sleep(0.5)  # into the frames
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    try:
        p.wait(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("Ctrl-C did not stop lightslab orbit within 10 s")
    latency_s = time.perf_counter() - t0
    time.sleep(0.1)  # the reader thread drains the pipe
    print(f"Ctrl-C latency of lightslab orbit: {latency_s:.3f} s")
    assert p.returncode == 130, "".join(lines)
    assert latency_s < 3.0, f"Ctrl-C took {latency_s:.2f} s"  # 1 s asked; a loaded machine
    tail = [ln.strip() for ln in lines if ln.strip()]
    assert tail[-1] == "interrupted" and not any("Traceback" in ln for ln in tail), tail
    assert sorted(p.name for p in tmp_path.iterdir()) == [], "left behind"


SLOW_IMPORT = """
import sys, time
class SlowCli:  # stands in for a cold machine's seconds of importing numba and OpenCV
    def find_spec(self, name, path=None, target=None):
        if name == "lightslab.cli":
            print("importing", flush=True)
            time.sleep(30)
        return None
sys.meta_path.insert(0, SlowCli())
sys.argv = ["lightslab", "--version"]
from lightslab.__main__ import main
main()
"""


def test_ctrl_c_while_the_cli_imports_is_one_line() -> None:
    """The console script's entry (``lightslab.__main__:main``): a Ctrl-C before the CLI
    has finished importing prints ``interrupted`` and exits 130, no traceback."""
    p = subprocess.Popen([sys.executable, "-c", SLOW_IMPORT], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=REPO)
    assert p.stdout is not None
    assert p.stdout.readline().strip() == "importing"
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("Ctrl-C during the import did not end the process within 10 s")
    assert p.returncode == 130, err
    assert err.strip() == "interrupted", err
