"""Bad YAML input through the CLI: exit code 2, one line naming ``file:line:column``, no
traceback, nothing written; one rig-file schema whichever command reads it; the recipe's
typos refused and the command line winning over it; one error base; OSErrors in words;
anything else shown as a bug."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import pytest
import typer
from pydantic import BaseModel, ConfigDict, model_validator
from typer.testing import CliRunner

import lightslab
from lightslab.cli import app
from lightslab.cli._errors import user_errors
from lightslab.lightfield import (
    FieldError,
    LightslabError,
    RigFile,
    RigFileError,
    YamlError,
    load_yaml_model,
    parse_yaml_model,
)

REPO = Path(__file__).resolve().parents[1]
SIM_RIG = REPO / "configs" / "rigs" / "sim.yaml"
SCENE = REPO / "configs" / "scenes" / "default.yaml"


def _run(args: Sequence[str | Path]) -> tuple[int, str]:
    res = CliRunner().invoke(app, [str(a) for a in args])
    return res.exit_code, res.output


def _refused(args: Sequence[str | Path], where: str, message: str, written: Path | None = None) -> None:
    """The command exits 2 with one line ``error: <where>: ...<message>...``."""
    code, out = _run(args)
    assert code == 2, out
    assert "Traceback" not in out and "internal error" not in out, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1, out
    assert lines[0].startswith(f"error: {where}"), out
    assert message in lines[0], out
    if written is not None:
        assert not written.exists(), f"{written} was written"


def _rig_with(tmp_path: Path, old: str, new: str) -> Path:
    text = SIM_RIG.read_text()
    assert text.count(old) == 1, old
    p = tmp_path / "rig.yaml"
    p.write_text(text.replace(old, new))
    return p


def _line(path: Path, needle: str) -> int:
    return next(i + 1 for i, ln in enumerate(path.read_text().splitlines()) if needle in ln)


# -- one rig-file schema, whichever command reads it ---------------------------------------
RIG_CASES = [
    ("misspelt-section", "gantry:\n  standoff_mm: 500", "gantyr:\n  standoff_mm: 500",
     "gantyr:", 1, "gantyr: unknown key (did you mean 'gantry'?)"),
    ("negative-width", "  width: 256\n", "  width: -256\n", "width: -256", 10,
     "camera.width: Input should be greater than or equal to 8"),
    ("negative-standoff", "standoff_mm: 500 ", "standoff_mm: -500 ", "standoff_mm: -500", 16,
     "gantry.standoff_mm: Input should be greater than 0"),
    ("unknown-device-key", "      axis: X\n", "      axis: X\n      axsi: Y\n", "axsi:", 7,
     "devices.joints.x.axsi: unknown key"),
    ("syntax", "  width: 256\n", "  width: [256\n", None, None, "YAML syntax error"),
]


@pytest.mark.parametrize(("old", "new", "needle", "col", "message"),
                         [c[1:] for c in RIG_CASES], ids=[c[0] for c in RIG_CASES])
def test_rig_file_refused_alike_by_rig_check_and_the_simulator(
        tmp_path: Path, old: str, new: str, needle: str | None, col: int | None,
        message: str) -> None:
    rig = _rig_with(tmp_path, old, new)
    where = f"{rig}:{_line(rig, needle)}:{col}: " if needle else f"{rig}:"
    report = tmp_path / "check.json"
    _refused(["rig", "check", rig, "--json", report], where, message, report)
    out = tmp_path / "lf"
    _refused(["sim", "render-slab", SCENE, "--rig", rig, "--uv-samples", "2", "2",
              "--st-samples", "8", "8", "--out", out], where, message, out)
    # ... and the library raises the same one line for every reader.
    from lightslab.drivers import load_rig_devices
    from lightslab.simulation import load_rig

    msgs = set()
    for load in (load_rig_devices, load_rig):
        with pytest.raises(RigFileError) as err:
            load(rig)
        msgs.add(str(err.value))
    assert len(msgs) == 1 and "\n" not in msgs.pop()


def test_rig_file_devices_cross_checks_land_on_their_field(tmp_path: Path) -> None:
    rig = _rig_with(tmp_path, "      id: 2\n", "      id: 1\n")  # tilt takes pan's id
    tilt_id = [i + 1 for i, ln in enumerate(rig.read_text().splitlines())
               if ln == "      id: 1"][1]
    _refused(["rig", "check", rig], f"{rig}:{tilt_id}:11: devices.joints.tilt.id: ",
             "overlaps joint pan")


# -- scenes --------------------------------------------------------------------------------
def test_negative_scene_size_names_the_scene_line(tmp_path: Path) -> None:
    scene = tmp_path / "scene.yaml"
    scene.write_text("name: s\nobjects:\n  - kind: box\n    size_mm: [40, -40, 40]\n")
    out = tmp_path / "lf"
    _refused(["sim", "render-slab", scene, "--uv-samples", "2", "2", "--st-samples", "8",
              "8", "--out", out], f"{scene}:4:14: objects.0.size_mm: ",
             "sizes must be positive", out)
    scene.write_text("name: s\nobjects:\n  - kind: sphere\n    size_mm: [-5]\n")
    from lightslab.lightfield import PinholeCamera, look_at

    PinholeCamera(60.0, 60.0, 31.5, 23.5, 64, 48, look_at([0.0, -450.0, 0.0], [0, 0, 0],
                  up=[0.0, 0.0, 1.0])).save(tmp_path / "cam.json")
    _refused(["sim", "render-view", scene, "--camera", tmp_path / "cam.json", "--out",
              tmp_path / "v.png"], f"{scene}:4:14: objects.0.size_mm: ",
             "sizes must be positive", tmp_path / "v.png")


def test_scene_effect_typo_and_syntax_error_one_line(tmp_path: Path) -> None:
    scene = tmp_path / "scene.yaml"
    scene.write_text("name: s\neffects:\n  - name: noise\n    read_sigma: 2\n")
    out = tmp_path / "lf"
    _refused(["sim", "render-slab", scene, "--out", out], f"{scene}:4:5: effects.0.read_sigma: ",
             "unknown parameter of effect 'noise'", out)
    scene.write_text("name: s\nobjects: [\n  {kind: box\n")
    _refused(["sim", "render-slab", scene, "--out", out], f"{scene}:", "YAML syntax error", out)


# -- recipes -------------------------------------------------------------------------------
def test_recipe_typo_refused_at_its_line(tmp_path: Path) -> None:
    recipe = tmp_path / "r.yaml"
    recipe.write_text("name: r\nuv_sampels: [2, 2]\nst_samples: [8, 8]\n")
    out = tmp_path / "lf"
    _refused(["sim", "render-slab", SCENE, "--recipe", recipe, "--out", out],
             f"{recipe}:2:1: uv_sampels: ", "unknown key (did you mean 'uv_samples'?)", out)
    recipe.write_text("name: r\nslab:\n  uv_x_mm: [-100, 100]\n  st_size: [10, 10]\n")
    _refused(["sim", "render-slab", SCENE, "--recipe", recipe, "--out", out],
             f"{recipe}:4:3: slab.st_size: ", "unknown key", out)


def test_command_line_wins_over_the_recipe(tmp_path: Path) -> None:
    from lightslab.lightfield import open_lightfield

    recipe = tmp_path / "r.yaml"
    recipe.write_text("name: r\nuv_samples: [2, 2]\nst_samples: [8, 8]\nturntable_deg: [0]\n")
    out = tmp_path / "lf"
    code, text = _run(["sim", "render-slab", SCENE, "--recipe", recipe, "--uv-samples", "3",
                       "2", "--out", out])
    assert code == 0, text
    lf = open_lightfield(out)
    assert lf.slabs[0].shape == (2, 3, 8, 8)  # NV, NU from the option; NT, NS the recipe's


# -- boards and observation files ----------------------------------------------------------
def test_board_and_observation_files_name_their_line(tmp_path: Path) -> None:
    board = tmp_path / "board.yaml"
    board.write_text("dictionary: DICT_APRILTAG_36h11\nsquares: [10, 7]\nsquare_mm: 30\n"
                     "marker_mm: 40\n")
    _refused(["calibrate", "plan", "--board", board, "--lens", "--out", tmp_path / "p.yaml"],
             f"{board}:4:12: marker_mm: ", "marker_mm < square_mm", tmp_path / "p.yaml")
    good = REPO / "configs" / "boards" / "sim-board.yaml"
    obs = tmp_path / "obs.yaml"
    obs.write_text("captures:\n  - {image: a.png, x_mm: 0, y_mm: 0, pan_deg: 0, tilt: 0}\n")
    _refused(["calibrate", "gantry", obs, "--board", good, "--camera", tmp_path / "c.cm",
              "--out", tmp_path / "g.yaml"], f"{obs}:2:", "unknown key", tmp_path / "g.yaml")


# -- the helper ----------------------------------------------------------------------------
class Pair(BaseModel):
    model_config = ConfigDict(extra="forbid")
    low: float
    high: float

    @model_validator(mode="after")
    def _order(self) -> Pair:
        if self.low >= self.high:
            raise FieldError((("high",), "must exceed low"))
        return self


class Doc(BaseModel):
    model_config = ConfigDict(extra="forbid")
    pairs: dict[str, Pair]


def test_yaml_helper_lines_columns_and_cross_field_errors(tmp_path: Path) -> None:
    text = "pairs:\n  a: {low: 1, high: 2}\n  b:\n    low: 3\n    high: 1\n"
    with pytest.raises(YamlError) as err:
        parse_yaml_model(text, Doc, "doc.yaml")
    assert str(err.value) == "doc.yaml:5:11: pairs.b.high: must exceed low"
    assert err.value.problems == [(5, 11, "pairs.b.high", "must exceed low")]
    assert isinstance(err.value, LightslabError) and isinstance(err.value, ValueError)
    # Several problems: one line, in file order of the fields.
    with pytest.raises(YamlError, match=r"^doc.yaml:2:12: pairs.a.low: Input should be a valid "
                       r"number.*; doc.yaml:2:15: pairs.a.hihg: unknown key \(did you mean "
                       r"'high'\?\)"):
        parse_yaml_model("pairs:\n  a: {low: x, hihg: 2, high: 3}\n", Doc, "doc.yaml")
    p = tmp_path / "d.yaml"
    p.write_bytes(b"pairs: {a: {low: 1, high: 2}}\n\xff\n")
    with pytest.raises(YamlError, match=rf"^{p}:1:1: YAML syntax error: not UTF-8"):
        load_yaml_model(p, Doc)
    with pytest.raises(FileNotFoundError):
        load_yaml_model(tmp_path / "missing.yaml", Doc)
    assert load_yaml_model(REPO / "configs" / "rigs" / "example-lab.yaml", RigFile).devices


# -- errors --------------------------------------------------------------------------------
def test_every_error_class_derives_from_lightslab_error() -> None:
    import importlib
    import inspect
    import pkgutil

    assert lightslab.LightslabError is LightslabError
    found = []
    for info in pkgutil.walk_packages(lightslab.__path__, "lightslab."):
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if (inspect.isclass(obj) and issubclass(obj, Exception) and name.endswith("Error")
                    and obj.__module__.startswith("lightslab.")):
                found.append(obj)
    assert len(found) >= 25
    bad = sorted({f"{c.__module__}.{c.__qualname__}" for c in found
                  if not issubclass(c, LightslabError) and c.__name__ != "FieldError"})
    assert bad == [], bad
    from lightslab.drivers import DeviceError, SoftLimitError

    assert issubclass(DeviceError, OSError) and issubclass(SoftLimitError, ValueError)


def _user_errors_output(exc: BaseException, capsys: pytest.CaptureFixture[str]) -> tuple[
        BaseException | None, str]:
    caught: BaseException | None = None
    try:
        with user_errors():
            raise exc
    except BaseException as e:  # what user_errors lets through is the point
        caught = e
    return caught, capsys.readouterr().err


def test_user_errors_os_errors_in_words_and_bugs_shown(capsys: pytest.CaptureFixture[str]) -> None:
    caught, err = _user_errors_output(FileNotFoundError(2, "No such file or directory", "x"),
                                      capsys)
    assert isinstance(caught, typer.Exit) and caught.exit_code == 2
    assert err.strip() == "error: x: no such file or directory"
    caught, err = _user_errors_output(PermissionError(13, "Permission denied", "/a/b"), capsys)
    assert err.strip() == "error: /a/b: permission denied"
    caught, err = _user_errors_output(YamlError("f.yaml:1:2: k: [low, high] wrong"), capsys)
    assert isinstance(caught, typer.Exit) and err.strip() == "error: f.yaml:1:2: k: [low, high] wrong"
    # Anything else is a bug: it is re-raised (traceback) after one line saying so.
    for bug in (KeyError("k"), ValueError("v"), TypeError("t"), ZeroDivisionError()):
        caught, err = _user_errors_output(bug, capsys)
        assert caught is bug
        assert re.match(r"internal error \(a bug\): please report it", err.strip()), err
    # click's own exceptions pass through untouched.
    ex = typer.BadParameter("bad", param_hint="--x")
    caught, err = _user_errors_output(ex, capsys)
    assert caught is ex and err == ""


def test_missing_scene_file_is_one_line_in_words(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yaml"
    _refused(["sim", "render-slab", missing, "--out", tmp_path / "lf"], f"{missing}: no such ",
             "", tmp_path / "lf")
