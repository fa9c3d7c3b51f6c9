"""A full sim scan through the wire-protocol twins (GRBL, Dynamixel, Modbus, the camera):
the scanned slabs against the ideal slabs of the same recipe, raw captures and their
sidecars, the journal, keystone maps built once per uv sample; recipes (YAML round trip,
JSON Schema, precise ``file:line:column`` errors), ``dry_run_report`` and the soft-limit
refusal before anything moves, and a recipe's own ``scene:``.

PSNR is over the uint8 samples of a whole slab (peak 255). The ideal slab is
``render_ideal_slab`` (sheared pinhole cameras) at the recipe's sample counts; at 128 x 128
st the scan's area-filtered keystone reprojection of a 256 x 256 capture and the ideal
point-sampled render agree to 34-45 dB on the default scene (at 64 x 64 st the ideal render
aliases the fine textures and the first orientation drops to ~30 dB, so 128 is used here).
"""

from __future__ import annotations

import itertools
import json
import math
import re
import shutil
import sqlite3
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

from lightslab.daemon import (
    DaemonService,
    DaemonState,
    Recipe,
    RecipeError,
    RigEngine,
    ScanRecord,
    ScanRequest,
    dry_run_report,
    geometry_for,
    grid_order,
    load_recipe,
    parse_recipe,
    recipe_schema,
)
from lightslab.drivers import SoftLimitError, load_rig_devices
from lightslab.lightfield import LightField, LightFieldStore, open_lightfield
from lightslab.simulation import SimRig, SlabPlacement, render_ideal_slab

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "configs" / "rigs" / "sim.yaml"
SCENE = REPO / "configs" / "scenes" / "default.yaml"
TIME_SCALE = 30.0
NU, NV, NS, NT = 3, 3, 128, 128
TURNTABLE_DEG = [0.0, 90.0, 180.0, 270.0]
N_IMAGES = len(TURNTABLE_DEG) * NU * NV
UV_X_MM, UV_Y_MM, ST_SIZE_MM = (-250.0, 250.0), (-125.0, 125.0), (250.0, 250.0)
EXPOSURE_S, GAIN_DB = 0.02, 6.0  # not the rig file's defaults: the recipe's reach the camera
RECIPE = f"""\
# a small scan: four orientations of the default scene
name: scan-test
uv_samples: [{NU}, {NV}]
st_samples: [{NS}, {NT}]
turntable_deg: {TURNTABLE_DEG}
slab:
  uv_x_mm: {list(UV_X_MM)}
  uv_y_mm: {list(UV_Y_MM)}
  st_size_mm: {list(ST_SIZE_MM)}
aim: {{policy: object_centre, target_mm: [0, 0, 0]}}
camera: {{exposure_s: {EXPOSURE_S}, gain_db: {GAIN_DB}}}
reprojection: {{filter: area, workers: 2}}
scene: {SCENE}
"""
MIN_PSNR_DB = 32.0
TOLERANCE = {name: j.tolerance for name, j in load_rig_devices(RIG).joints.items()}


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(255.0 ** 2 / mse)


def ideal_slabs(scene: Path, recipe: Recipe) -> LightField:
    s = recipe.slab
    return render_ideal_slab(SimRig(scene), recipe.uv_samples, recipe.st_samples,
                             recipe.turntable_deg,
                             SlabPlacement(uv_x_mm=s.uv_x_mm, uv_y_mm=s.uv_y_mm,
                                           st_size_mm=s.st_size_mm, st_centre_mm=s.st_centre_mm))


def wait_done(svc: DaemonService, timeout_s: float = 120.0) -> float:
    t0 = time.monotonic()
    while svc.state != DaemonState.DONE:
        st = svc.status()
        assert st.state not in (DaemonState.FAULTED, DaemonState.ESTOPPED,
                                DaemonState.ABORTED), st.last_error or st.message
        assert time.monotonic() - t0 < timeout_s, f"scan not done in {timeout_s} s: {st}"
        time.sleep(0.02)
    return time.monotonic() - t0


@dataclass
class Scanned:
    record: ScanRecord
    recipe: Recipe
    recipe_path: Path
    state_dir: Path
    store: Path
    wall_s: float
    commits: Counter[int]  # step index -> commit_step calls
    frame_sequences: list[int]


@pytest.fixture(scope="module")
def scanned(tmp_path_factory: pytest.TempPathFactory) -> Scanned:
    tmp = tmp_path_factory.mktemp("scan")
    recipe_path = tmp / "scan-test.yaml"
    recipe_path.write_text(RECIPE)
    sequences: list[int] = []

    def engine(scene: str | None) -> RigEngine:
        eng = RigEngine(RIG, time_scale=TIME_SCALE, scene=scene)
        capture = eng.capture

        def counted(not_before_s: float, timeout_s: float) -> Any:
            frame = capture(not_before_s, timeout_s)
            sequences.append(frame.sequence)
            return frame
        eng.capture = counted  # type: ignore[method-assign]
        return eng

    svc = DaemonService(RIG, tmp / "state", time_scale=TIME_SCALE, engine_factory=engine)
    svc.start()
    try:
        assert svc.journal is not None
        commits: Counter[int] = Counter()
        commit_step = svc.journal.commit_step

        def counting_commit(scan_id: str, idx: int, timings: dict[str, float]) -> int:
            commits[idx] += 1
            return commit_step(scan_id, idx, timings)
        svc.journal.commit_step = counting_commit  # type: ignore[method-assign]
        record = svc.start_scan(ScanRequest(recipe_path=str(recipe_path),
                                            out=str(tmp / "scan.lf")))
        wall_s = wait_done(svc)
        record = svc.get_scan(record.id)
    finally:
        svc.close()
    print(f"scan of {N_IMAGES} images at time scale {TIME_SCALE:g}: {wall_s:.1f} s")
    return Scanned(record, load_recipe(recipe_path), recipe_path, tmp / "state",
                   Path(record.output), wall_s, commits, sequences)


# -- the scan ------------------------------------------------------------------------------
def test_scanned_slabs_match_the_ideal_slabs(scanned: Scanned) -> None:
    lf = open_lightfield(scanned.store)  # verifies every image's checksum
    ideal = ideal_slabs(SCENE, scanned.recipe)
    assert len(lf.slabs) == len(ideal.slabs) == len(TURNTABLE_DEG)
    scores = []
    for k, (slab, want) in enumerate(zip(lf.slabs, ideal.slabs, strict=True)):
        # the same slab geometry (object frame of each orientation, mm) as the ideal one
        assert slab.shape == want.shape == (NV, NU, NT, NS)
        np.testing.assert_allclose(slab.uv.corners_xyzw, want.uv.corners_xyzw, atol=1e-6)
        np.testing.assert_allclose(slab.st.corners_xyzw, want.st.corners_xyzw, atol=1e-6)
        scores.append(psnr_db(lf.samples[k], ideal.samples[k]))
    print("PSNR per slab (dB): " + ", ".join(f"{s:.1f}" for s in scores))
    assert min(scores) >= MIN_PSNR_DB, scores
    # and the match is not trivial: a slab against another orientation's ideal is far off
    assert psnr_db(lf.samples[0], ideal.samples[2]) < min(scores) - 8.0


def test_raw_captures_and_sidecars(scanned: Scanned) -> None:
    raw = scanned.store / "raw"
    pngs, sides = sorted(raw.glob("*.png")), sorted(raw.glob("*.json"))
    assert len(pngs) == len(sides) == N_IMAGES
    assert not [p for p in raw.iterdir() if p.name.startswith(".")], "temporary files left"
    geometry = geometry_for(RIG, None)
    by_step: dict[int, dict[str, Any]] = {}
    for side_path in sides:
        side = json.loads(side_path.read_text())
        by_step[side["step"]] = side
        name = f"k{side['k']}_v{side['iv']:03d}_u{side['iu']:03d}"
        assert side_path.stem == name and side["image"] == f"{name}.png"
        img = cv2.imread(str(raw / side["image"]), cv2.IMREAD_UNCHANGED)
        assert img is not None and img.shape == (256, 256, 3) and img.dtype == np.uint8
        assert img.std() > 5  # a picture of the scene, not a blank frame
        cmd, back = side["joints_commanded"], side["joints_read_back"]
        assert set(cmd) == set(back) == {"x", "y", "pan", "tilt", "turntable"}
        for joint in cmd:  # settled within the rig file's tolerance of the target
            assert abs(back[joint] - cmd[joint]) <= TOLERANCE[joint], (name, joint)
        assert math.isclose(cmd["turntable"], math.radians(TURNTABLE_DEG[side["k"]]))
        # the pose comes from the joints read back (not the commanded ones)
        np.testing.assert_allclose(side["T_world_cam"], geometry.T_world_cam(back), atol=1e-9)
        assert side["timestamp_s"] >= side["not_before_s"]  # exposure after the settle
        assert side["exposure_s"] == pytest.approx(EXPOSURE_S, rel=1e-3)
        assert side["gain_db"] == pytest.approx(GAIN_DB, abs=1e-3)
        assert side["dropped_before"] == 0
    assert sorted(by_step) == list(range(N_IMAGES))
    # captured in plan order, each from its own frame of the camera
    stamps = [by_step[i]["timestamp_s"] for i in range(N_IMAGES)]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    seqs = [by_step[i]["sequence"] for i in range(N_IMAGES)]
    assert len(set(seqs)) == N_IMAGES
    assert scanned.frame_sequences == seqs  # every frame taken was used, none twice


def test_journal_has_every_step_committed_exactly_once(scanned: Scanned) -> None:
    assert scanned.commits == Counter(range(N_IMAGES)), scanned.commits
    db = sqlite3.connect(f"file:{scanned.state_dir / 'journal.sqlite'}?mode=ro", uri=True)
    try:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        scan = db.execute("SELECT id, state, images_total, images_done, recipe_hash, output, "
                          "started_at, finished_at FROM scans").fetchall()
        steps = db.execute("SELECT idx, k, iv, iu, committed, committed_at, timings_json "
                           "FROM steps ORDER BY idx").fetchall()
        events = db.execute("SELECT data_json FROM events WHERE kind = 'transition' "
                            "ORDER BY id").fetchall()
    finally:
        db.close()
    assert len(scan) == 1
    sid, state, total, done, digest, output, started, finished = scan[0]
    assert (sid, state, total, done) == (scanned.record.id, "done", N_IMAGES, N_IMAGES)
    assert digest == scanned.recipe.digest() and output == str(scanned.store)
    assert started is not None and finished is not None and finished >= started
    # the frozen plan: serpentine, one row per image, every one committed once
    order = grid_order(NU, NV, len(TURNTABLE_DEG), "serpentine")
    assert [(k, iv, iu) for _, k, iv, iu, *_ in steps] == order
    assert [row[0] for row in steps] == list(range(N_IMAGES))
    sides = {json.loads(p.read_text())["step"]: json.loads(p.read_text())
             for p in (scanned.store / "raw").glob("*.json")}
    for idx, _, _, _, committed, committed_at, timings in steps:
        assert committed == 1 and committed_at is not None
        assert set(json.loads(timings)) >= {"move_s", "settle_s", "capture_s",
                                            "reprojection_s", "store_s", "step_s"}
        assert sides[idx]["captured_at"] <= committed_at  # on disk before the commit
    targets = [json.loads(e[0])["target"] for e in events]
    assert targets[-3:] == ["scanning", "completing", "done"]
    assert scanned.record.state == DaemonState.DONE
    assert scanned.record.images_done == scanned.record.images_total == N_IMAGES


def test_keystone_maps_built_once_per_uv_sample(scanned: Scanned) -> None:
    store = LightFieldStore.open(scanned.store, "r")
    assert store.is_complete and store.metadata["complete"] is True
    # the st plane is fixed in the world: each uv sample's maps serve all orientations
    assert store.metadata["keystone_maps_built"] == NU * NV
    assert store.metadata["scan_id"] == scanned.record.id


# -- recipes ---------------------------------------------------------------------------------
RECIPES = sorted((REPO / "configs" / "recipes").glob("*.yaml"))


@pytest.mark.parametrize("path", RECIPES, ids=[p.stem for p in RECIPES])
def test_recipe_round_trip(path: Path) -> None:
    recipe = load_recipe(path)
    text = recipe.to_yaml()
    again = Recipe.from_yaml(text, "round trip")
    assert again == recipe and again.digest() == recipe.digest()
    assert again.to_yaml() == text
    assert yaml.safe_load(text) == json.loads(recipe.model_dump_json())
    # what the file says survives (a relative scene becomes absolute, next to the file)
    raw = yaml.safe_load(path.read_text())
    if "uv_samples" in raw:
        assert tuple(raw["uv_samples"]) == recipe.uv_samples
    if "turntable_deg" in raw:
        assert list(map(float, raw["turntable_deg"])) == recipe.turntable_deg
    if raw.get("kind") == "calibration":  # its board file resolves next to the recipe
        assert recipe.calibration is not None
        assert Path(recipe.calibration.board) == (path.parent / raw["calibration"]["board"]).resolve()
        assert Path(recipe.calibration.board).is_file()
    if raw.get("scene"):
        assert Path(recipe.scene or "") == (path.parent / raw["scene"]).resolve()
        assert Path(recipe.scene or "").is_file()


def test_recipe_round_trip_of_every_field(scanned: Scanned) -> None:
    recipe = scanned.recipe.model_copy(update={
        "description": "all: fields", "order": "raster", "keep_raw": False,
        "output": "out/{name}-{id}.lf"})
    assert Recipe.from_yaml(recipe.to_yaml()) == recipe
    assert Recipe.from_yaml(recipe.to_yaml()).digest() != scanned.recipe.digest()


def _validate(schema: dict[str, Any], node: dict[str, Any], value: Any, where: str) -> list[str]:
    """The subset of JSON Schema 2020-12 pydantic emits for recipes (no jsonschema package
    in the environment): type, properties/additionalProperties, $ref, anyOf, enum,
    prefixItems/items/minItems/maxItems, numeric bounds, string pattern/length."""
    if "$ref" in node:
        node = schema["$defs"][node["$ref"].rsplit("/", 1)[1]]
    if "anyOf" in node:
        results = [_validate(schema, n, value, where) for n in node["anyOf"]]
        return [] if any(not r for r in results) else [f"{where}: matches no anyOf branch"]
    errors: list[str] = []
    kinds = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}
    t = node.get("type")
    if t in ("integer", "number"):
        ok = isinstance(value, int | float) and not isinstance(value, bool) and (
            t == "number" or float(value).is_integer())
        if not ok:
            return [f"{where}: not a {t}"]
        for key, bad in (("minimum", value < node.get("minimum", -math.inf)),
                         ("maximum", value > node.get("maximum", math.inf)),
                         ("exclusiveMinimum", value <= node.get("exclusiveMinimum", -math.inf)),
                         ("exclusiveMaximum", value >= node.get("exclusiveMaximum", math.inf))):
            if bad:
                errors.append(f"{where}: {key}")
    elif t is not None and not isinstance(value, kinds[t]):
        return [f"{where}: not a {t}"]
    if "enum" in node and value not in node["enum"]:
        errors.append(f"{where}: not one of {node['enum']}")
    if isinstance(value, str):
        if "pattern" in node and not re.search(node["pattern"], value):
            errors.append(f"{where}: pattern")
        if len(value) > node.get("maxLength", math.inf):
            errors.append(f"{where}: maxLength")
    if isinstance(value, list):
        if not node.get("minItems", 0) <= len(value) <= node.get("maxItems", math.inf):
            errors.append(f"{where}: item count")
        items = node.get("prefixItems", [])
        for i, v in enumerate(value):
            sub = items[i] if i < len(items) else node.get("items")
            if sub is not None:
                errors += _validate(schema, sub, v, f"{where}.{i}")
    if isinstance(value, dict):
        props = node.get("properties", {})
        for key, v in value.items():
            if key in props:
                errors += _validate(schema, props[key], v, f"{where}.{key}")
            elif node.get("additionalProperties") is False:
                errors.append(f"{where}.{key}: unknown key")
    return errors


def test_recipe_json_schema_agrees_with_the_models() -> None:
    schema = recipe_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["title"] and schema["type"] == "object"
    assert set(schema["properties"]) == set(Recipe.model_fields)
    assert schema["additionalProperties"] is False
    assert all(d.get("additionalProperties") is False for d in schema["$defs"].values())
    assert json.loads(json.dumps(schema)) == schema  # plain JSON
    for path in RECIPES:  # every shipped recipe, as written and as loaded, is valid
        assert _validate(schema, schema, yaml.safe_load(path.read_text()), path.name) == []
        assert _validate(schema, schema, load_recipe(path).model_dump(mode="json"), "") == []
    # and what the models refuse, the schema refuses too
    for bad in ({"uv_sample": [3, 3]}, {"uv_samples": [3, "three"]},
                {"camera": {"exposure_s": -1}}, {"order": "spiral"}, {"slab": {"uv_z_mm": [0, 1]}},
                {"name": "no spaces"}, {"turntable_deg": []}):
        assert _validate(schema, schema, bad, "bad"), bad
        with pytest.raises(RecipeError):
            parse_recipe(json.dumps(bad))


# (name, text, expected message after "PATH:"); line and column are 1-based.
BAD_RECIPES = [
    ("unknown-key", "name: bad\nuv_sample: [3, 3]\n", "2:1: uv_sample: unknown key"),
    ("unknown-nested-key", "name: bad\nslab:\n  uv_x_mm: [-250, 250]\n  uv_z_mm: [0, 1]\n",
     "4:3: slab.uv_z_mm: unknown key"),
    ("wrong-type-item", "name: bad\nuv_samples: [3, three]\n",
     "2:17: uv_samples.1: Input should be a valid integer"),
    ("wrong-type-nested", "camera:\n  exposure_s: fast\n",
     "2:15: camera.exposure_s: Input should be a valid number"),
    ("bad-range-order", "slab: {uv_x_mm: [250, -250]}\n",
     "1:17: slab.uv_x_mm: range must be [low, high]"),
    ("bad-range-bound", "name: bad\ncamera:\n  gain_db: 96\n",
     "3:12: camera.gain_db: Input should be less than or equal to 48"),
    ("bad-enum", "order: spiral\n", "1:8: order: Input should be 'serpentine' or 'raster'"),
    ("bad-yaml", "name: bad\nslab: {uv_x_mm: [1, 2}\n", "2:22: YAML syntax error"),
    ("not-a-mapping", "- name: bad\n- uv_samples: [3, 3]\n",
     "1:1: expected a mapping of keys, got list"),
]


@pytest.mark.parametrize(("text", "expected"), [(t, e) for _, t, e in BAD_RECIPES],
                         ids=[n for n, _, _ in BAD_RECIPES])
def test_bad_recipe_error_names_file_line_column_and_field(
        tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(RecipeError) as err:
        load_recipe(path)
    assert str(err.value).startswith(f"{path}:{expected}"), str(err.value)
    assert "\n" not in str(err.value)  # one line


def test_bad_recipe_reports_every_error(tmp_path: Path) -> None:
    path = tmp_path / "two.yaml"
    path.write_text("name: bad\nuv_sample: [3, 3]\nsettle:\n  dwell_s: -1\n")
    with pytest.raises(RecipeError) as err:
        load_recipe(path)
    assert sorted(str(err.value).split("; ")) == [  # in the models' field order
        f"{path}:2:1: uv_sample: unknown key (did you mean 'uv_samples'?)",
        f"{path}:4:12: settle.dwell_s: Input should be greater than or equal to 0"]
    with pytest.raises(RecipeError, match="no such recipe file"):
        load_recipe(tmp_path / "missing.yaml")


# -- dry run and soft limits -------------------------------------------------------------------
def test_dry_run_report(scanned: Scanned) -> None:
    lines = dry_run_report(scanned.recipe_path, RIG, scanned.store, time_scale=TIME_SCALE)
    assert lines[0] == (f"recipe {scanned.recipe_path} (scan-test): 4 orientation(s) x 3 x 3 uv "
                        f"x 128 x 128 st = {N_IMAGES} images, serpentine order")
    assert lines[1].startswith(f"rig {RIG} (simulated, time scale {TIME_SCALE:g})")
    assert f"output {scanned.store}" in lines
    _, iv, iu = grid_order(NU, NV, len(TURNTABLE_DEG), "serpentine")[-1]
    first = next(line for line in lines if line.startswith("first "))
    last = next(line for line in lines if line.startswith("last "))
    assert first.startswith("first step 0: orientation 1 (0 deg), iv 0, iu 0: x -250.0 mm, "
                            "y -125.0 mm")
    assert last.startswith(f"last  step {N_IMAGES - 1}: orientation 4 (270 deg), iv {iv}, "
                           f"iu {iu}")
    assert f"soft limits: all {N_IMAGES} poses inside the rig's limits" in lines
    est = next(line for line in lines if line.startswith("estimate_duration: "))
    total_s = float(re.search(r"total ([0-9.]+) s", est).group(1))  # type: ignore[union-attr]
    assert 0 < total_s < 600
    print("\n".join(lines) + f"\nmeasured {scanned.wall_s:.1f} s")


@pytest.mark.parametrize(("slab", "turntable", "joint"), [
    ("{uv_x_mm: [-495, 495], uv_y_mm: [-100, 100]}", "[0, 90]", "x"),
    ("{uv_x_mm: [-100, 100], uv_y_mm: [-100, 100]}", "[0, 400]", "turntable"),
], ids=["x", "turntable"])
def test_soft_limit_refused_before_anything_moves(
        tmp_path: Path, slab: str, turntable: str, joint: str) -> None:
    path = tmp_path / "far.yaml"
    path.write_text(f"name: far\nuv_samples: [2, 2]\nst_samples: [16, 16]\n"
                    f"turntable_deg: {turntable}\nslab: {slab}\nscene: {SCENE}\n")
    with pytest.raises(SoftLimitError) as err:
        dry_run_report(path, RIG)
    assert err.value.device == joint and "outside [" in str(err.value)
    assert "step " in str(err.value) and "step(s) out of range" in str(err.value)
    engines: list[RigEngine] = []

    def engine(scene: str | None) -> RigEngine:
        engines.append(RigEngine(RIG, time_scale=TIME_SCALE, scene=scene))
        return engines[-1]

    svc = DaemonService(RIG, tmp_path / "state", time_scale=TIME_SCALE, engine_factory=engine)
    svc.start()
    try:
        plant = engines[0].twins.plant
        moves: list[tuple[str, float]] = []
        plant_move = plant.move

        def recorded(name: str, target: float, *args: Any) -> float:
            moves.append((name, target))
            return plant_move(name, target, *args)
        plant.move = recorded  # every twin moves its joints through the plant
        out = tmp_path / "far.lf"
        with pytest.raises(RecipeError, match=rf"^{joint}: soft_limit \("):
            svc.start_scan(ScanRequest(recipe_path=str(path), out=str(out)))
        assert moves == [] and not out.exists() and svc.list_scans() == []
        assert svc.state == DaemonState.READY
    finally:
        svc.close()


# -- a recipe's own scene ---------------------------------------------------------------------
OTHER_SCENE = """\
# not the default scene: two smooth balls on a blue background
name: two-balls
background_rgb: [0.15, 0.25, 0.5]
ambient: 0.3
surround: false
platter_z_mm: null
lights:
  - {pos_mm: [300, -600, 400], target_mm: [0, 0, 0], diffuse: 0.6}
objects:
  - {name: red, kind: sphere, pos_mm: [-40, 0, 0], size_mm: [45],
     texture: {kind: checker, cells: 3, rgb1: [0.9, 0.2, 0.2], rgb2: [0.9, 0.7, 0.2]}}
  - {name: green, kind: sphere, pos_mm: [45, 30, 20], size_mm: [35], rgba: [0.2, 0.8, 0.3, 1]}
effects: []
"""


def test_recipe_scene_is_the_scene_scanned(tmp_path: Path) -> None:
    (tmp_path / "scenes").mkdir()
    (tmp_path / "recipes").mkdir()
    scene = tmp_path / "scenes" / "two-balls.yaml"
    scene.write_text(OTHER_SCENE)
    recipe_path = tmp_path / "recipes" / "balls.yaml"
    recipe_path.write_text(
        "name: balls\nuv_samples: [2, 2]\nst_samples: [128, 128]\nturntable_deg: [0, 90]\n"
        "slab: {uv_x_mm: [-250, 250], uv_y_mm: [-125, 125], st_size_mm: [250, 250]}\n"
        "scene: ../scenes/two-balls.yaml\n")  # relative to the recipe file
    svc = DaemonService(RIG, tmp_path / "state", time_scale=TIME_SCALE)
    svc.start()  # the twins show the default scene until a scan asks for another
    try:
        rec = svc.start_scan(ScanRequest(recipe_path=str(recipe_path),
                                         out=str(tmp_path / "balls.lf")))
        assert rec.recipe["scene"] == str(scene.resolve())
        wait_done(svc)
    finally:
        svc.close()
    shutil.rmtree(tmp_path / "balls.lf" / "raw")  # not needed here
    lf = open_lightfield(tmp_path / "balls.lf")
    recipe = load_recipe(recipe_path)
    mine = ideal_slabs(scene, recipe)
    default = ideal_slabs(SCENE, recipe)
    scores = [psnr_db(a, b) for a, b in zip(lf.samples, mine.samples, strict=True)]
    others = [psnr_db(a, b) for a, b in zip(lf.samples, default.samples, strict=True)]
    print("PSNR vs the recipe's scene (dB): " + ", ".join(f"{s:.1f}" for s in scores)
          + "; vs the default scene: " + ", ".join(f"{s:.1f}" for s in others))
    assert min(scores) >= MIN_PSNR_DB, scores
    assert max(others) < min(scores) - 10.0, others
