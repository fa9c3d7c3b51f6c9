"""The ``gantry.yaml`` file that ``lightslab calibrate gantry`` writes: the model it is read
through, so a hand-edited file is refused at ``file:line:column`` like every other YAML file.

Frame and units (as written by :meth:`GantryGeometry.save`): the reference frame is the
camera's OpenCV frame at home (x = y = pan = tilt = 0); points in mm, axis directions unit
vectors, ``x_axis_per_mm``/``y_axis_per_mm`` the carriage's displacement per mm of travel.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

Vec3 = tuple[float, float, float]
Mat4 = tuple[tuple[float, float, float, float], ...]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class AxisLine(_Strict):
    """A rotation axis: its direction and a point on it (mm)."""

    direction: Vec3
    point_mm: Vec3

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v: Vec3) -> Vec3:
        if sum(x * x for x in v) <= 0.0:
            raise ValueError("the axis direction must not be zero")
        return v


class GantryFile(_Strict):
    """``gantry.yaml``. ``frame``, ``report`` and ``notes`` are informative."""

    frame: str | None = None
    x_axis_per_mm: Vec3
    y_axis_per_mm: Vec3
    pan_axis: AxisLine
    tilt_axis: AxisLine
    turntable_axis: AxisLine
    T_ref_board0: Mat4 | None = None
    T_gantry_ref: Mat4 | None = None
    sigma: dict[str, float] = Field(default_factory=dict)
    rms_px: float = float("nan")
    n_captures: int = Field(default=0, ge=0)
    report: dict[str, Any] | None = None
    notes: list[str] = Field(default_factory=list)

    @field_validator("T_ref_board0", "T_gantry_ref")
    @classmethod
    def _four_by_four(cls, v: Mat4 | None) -> Mat4 | None:
        if v is not None and len(v) != 4:
            raise ValueError(f"a 4 x 4 matrix has 4 rows, not {len(v)}")
        return v
