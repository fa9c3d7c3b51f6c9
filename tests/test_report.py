"""`lightslab report`: the Pareto front, the noise verdicts, the collation of benchmark
JSON into report.md / report.html, and the runner's handling of a failing benchmark.
Synthetic rows only, except one short run of the command on the drivers benchmark."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import report  # noqa: E402
from report_html import knob_rows, summary  # noqa: E402
from report_model import Knob, Point, front, spread  # noqa: E402

from lightslab.cli import _report  # noqa: E402


def knob(points: list[Point], higher: bool = True, third: bool = False) -> Knob:
    return Knob("k", "render", "ms", "dB", "how", "base", points, higher_is_better=higher,
                third_name="ratio" if third else None)


def test_pareto_marks_exactly_the_dominated_points() -> None:
    k = knob([Point("fast", 1.0, 20.0), Point("mid", 2.0, 25.0), Point("slow bad", 3.0, 24.0),
              Point("same time worse", 2.0, 22.0), Point("best", 10.0, 30.0)])
    never = {p.setting for p in k.points if p.dominated}
    assert never == {"slow bad", "same time worse"}
    assert [p.setting for p in front(k)] == ["fast", "mid", "best"]


def test_pareto_lower_is_better_and_ties() -> None:
    k = knob([Point("a", 1.0, 0.5), Point("b", 2.0, 0.1), Point("c", 2.0, 0.1),
              Point("d", 3.0, 0.2)], higher=False)
    # equal points do not dominate each other; d is slower and less accurate than b
    assert {p.setting for p in k.points if p.dominated} == {"d"}


def test_third_objective_keeps_a_smaller_file_on_the_front() -> None:
    k = knob([Point("big", 1.0, 30.0, third=10.0), Point("small", 2.0, 29.0, third=100.0),
              Point("worse", 2.0, 29.0, third=50.0)], third=True)
    assert {p.setting for p in k.points if p.dominated} == {"worse"}


def test_exact_reference_and_missing_values() -> None:
    k = knob([Point("raw", 5.0, math.inf), Point("lfz", 6.0, 30.0),
              Point("faulted", math.nan, math.nan)])
    assert {p.setting for p in k.points if p.dominated} == {"lfz", "faulted"}
    _, rows = knob_rows(k)
    assert rows[0][2] == "exact" and rows[-1][1] == "-"


def test_noise_verdicts() -> None:
    assert spread([1.0, 1.05, 1.1]) == pytest.approx(0.1 / 1.05)
    assert spread([3.0]) is None
    assert Point("a", 1, 1, runs=1).noisy
    assert Point("a", 1, 1, runs=5, spread=0.2).noisy
    assert "NOISY" in Point("a", 1, 1, runs=5, spread=0.2).noise_note()
    assert not Point("a", 1, 1, runs=5, spread=0.05).noisy


def test_summary_names_the_front_and_what_is_never_worth_it() -> None:
    k = knob([Point("nearest", 1.0, 20.0), Point("uv", 2.0, 19.0), Point("uvst", 3.0, 22.0)])
    head, rows = summary([k])
    assert head[0] == "knob"
    assert "nearest" in rows[0][1] and "uvst" in rows[0][1] and rows[0][2] == "uv"


def synthetic_dir(d: Path) -> None:
    (d / "render.json").write_text(json.dumps({
        "frames": 5, "threads": 2, "frame": [64, 64],
        "modes": {m: {"ms_per_frame": t, "psnr_db": p, "baseline_ms_per_frame": 100.0,
                      "speedup_vs_baseline": 100.0 / t, "spread": 0.02}
                  for m, t, p in (("nearest", 1.0, 20.0), ("uv", 2.0, 19.0),
                                  ("uvst", 3.0, 22.0))},
        "apertures": {"1": {"ms_per_frame": 3.0, "psnr_db": 22.0, "spread": 0.3}}}))
    (d / "report_scan.json").write_text(json.dumps({
        "time_scale": 40, "st": [96, 96], "repeat": 2,
        "uv_density": [{"label": "uv 3x3", "images": 9, "scan_s": 1.0, "psnr_db": 19.0,
                        "runs": 2, "spread": 0.05, "pointing_mm_max": 0.0,
                        "pointing_deg_max": 0.04, "faults": []},
                       {"label": "uv 5x5", "images": 25, "scan_s": None, "psnr_db": None,
                        "runs": 0, "spread": None, "faults": ["pan: timeout"]}],
        "settle_tolerance": []}))
    (d / "sim.json").write_text(json.dumps({
        "effects_ms": {"none": 5.0, "noise": 9.0}, "frames": 5,
        "effects_ratio_vs_none": {"none": 1.0, "noise": 1.8},
        "unlisted_effects": {"render_ms": 5.0, "pinhole_ms": 5.0, "ratio": 1.0,
                             "identical_pixels": True, "no_effect_hooked": True,
                             "only_the_listed_effect_runs": True}}))
    (d / "calibration.json").write_text("{\"poses\": {\"10\": {}}}")  # unreadable: no keys
    (d / "report_runs.json").write_text(json.dumps({
        "machine": {"cpu": "Test CPU", "cores": 2, "load_avg": [1.0, 1.0, 1.0],
                    "platform": "linux", "python": "3.12"},
        "date": "2026-12-18", "command": "lightslab report --out x --quick", "wall_s": 60.0,
        "steps": [{"name": "drivers", "rc": 1, "wall_s": 1.0, "command": "python x",
                   "last_stderr": "OSError: no pty"}]}))


def test_collation_writes_markdown_and_a_self_contained_page(tmp_path: Path) -> None:
    synthetic_dir(tmp_path)
    md, page = report.report(tmp_path)
    text = md.read_text()
    assert "## viewer interpolation" in text and "never worth it" in text
    assert "Test CPU (2 cores)" in text and "2026-12-18" in text
    assert "drivers (failed, see Runs)" in text and "OSError: no pty" in text
    assert "calibration (unreadable" in text
    assert "uv 5x5: pan: timeout" in text  # a fault is reported, not dropped
    assert "costs nothing" in text and "1 run: noise unknown" in text
    assert (tmp_path / "plots" / "viewer-interpolation.png").stat().st_size > 1000
    html = page.read_text()
    assert html.count("data:image/png;base64,") >= 3
    assert "src='http" not in html and "<link" not in html and "<script" not in html


def test_runner_reports_a_failing_benchmark_and_keeps_going(tmp_path: Path) -> None:
    bench = tmp_path / "benchmarks"
    bench.mkdir()
    (bench / "good.py").write_text(
        "import json, sys\njson.dump({'ok': 1}, open(sys.argv[2], 'w'))\n")
    (bench / "bad.py").write_text("import sys\nprint('working')\nsys.exit('bad: it broke')\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "bad.json").write_text("{}")  # stale, from an earlier run
    env = {"PATH": "/usr/bin:/bin"}
    bad = _report.run_step(_report.Step("bad", [], []), bench, out, False, 30, env)
    good = _report.run_step(_report.Step("good", [], []), bench, out, False, 30, env)
    assert bad["rc"] != 0 and bad["last_stderr"] == "bad: it broke"
    assert not (out / "bad.json").exists()
    assert good["rc"] == 0 and json.loads((out / "good.json").read_text()) == {"ok": 1}
    slow = bench / "slow.py"
    slow.write_text("import time\ntime.sleep(30)\n")
    r = _report.run_step(_report.Step("slow", [], []), bench, out, False, 0.5, env)
    assert r["rc"] == 124 and "timed out" in r["last_stderr"]


def test_command_finds_the_checkout_and_runs_one_benchmark(tmp_path: Path) -> None:
    """`lightslab report --only drivers` end to end (the shortest benchmark)."""
    assert _report.find_benchmarks() == REPO / "benchmarks"
    cli = "import sys; from lightslab.cli import main; sys.argv[0] = 'lightslab'; main()"
    p = subprocess.run([sys.executable, "-c", cli, "report", "--out", str(tmp_path),
                        "--only", "drivers"],
                       capture_output=True, text=True, timeout=300, check=False)
    runs = json.loads((tmp_path / "report_runs.json").read_text())
    assert [s["name"] for s in runs["steps"]] == ["drivers"]
    text = (tmp_path / "report.md").read_text()
    assert "Not measured in this run" in text and (tmp_path / "report.html").is_file()
    # on a loaded machine the twins may time out: then the report says so, and exit 1
    if runs["steps"][0]["rc"] == 0:
        assert p.returncode == 0, p.stdout + p.stderr
        assert "driver round trip" in text
    else:
        assert p.returncode == 1, p.stdout + p.stderr
        assert "drivers (failed, see Runs)" in text
        assert runs["steps"][0]["last_stderr"] in text
