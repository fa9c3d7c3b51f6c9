"""Pose and observation files (``captures:`` lists): what ``lightslab calibrate plan``
writes (poses to visit) and what a calibration scan writes (poses read back, each with
its image). Joints in files are mm (``x_mm``, ``y_mm``) and degrees (``pan_deg``,
``tilt_deg``, ``turntable_deg``); :meth:`PoseFile.poses` gives the API's mm and radians.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict

from lightslab.lightfield import YamlError, load_yaml_model


class CapturePose(BaseModel):
    """One capture: the joint pose and, in observation files, its image (relative to the
    file)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    image: str | None = None
    x_mm: float
    y_mm: float
    pan_deg: float
    tilt_deg: float
    turntable_deg: float = 0.0


class PoseFile(BaseModel):
    """A ``captures:`` file; ``kind`` (lens, gantry), ``units`` and ``predicted_sigma`` are
    informative."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    kind: str | None = None
    units: str | None = None
    predicted_sigma: dict[str, float] | None = None
    captures: list[CapturePose]

    def poses(self) -> NDArray[np.float64]:
        """``(N, 5)`` poses: x_mm, y_mm, pan_rad, tilt_rad, turntable_rad."""
        return np.array([[c.x_mm, c.y_mm, np.radians(c.pan_deg), np.radians(c.tilt_deg),
                          np.radians(c.turntable_deg)] for c in self.captures],
                        dtype=np.float64).reshape(-1, 5)


def load_pose_file(path: str | Path, error: type[Exception] = YamlError) -> PoseFile:
    """Read a pose or observation file; problems name ``file:line:column`` and the key;
    relative images are made relative to the file."""
    p = Path(path)
    f = load_yaml_model(p, PoseFile, error=error)
    caps = [c if c.image is None or Path(c.image).is_absolute() else
            c.model_copy(update={"image": str((p.parent / c.image).resolve())})
            for c in f.captures]
    return f.model_copy(update={"captures": caps})
