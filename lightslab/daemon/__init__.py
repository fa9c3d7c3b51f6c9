"""The acquisition daemon: recipes, the frozen plan, the engine (the only code that touches
hardware), the runner (sequence, states, pause points), the SQLite journal, the service and
its REST API.

Units and frames: joints in mm (x, y) and rad as the drivers take them; recipe files in mm and
degrees; slabs and camera poses in mm in the daemon's *world* frame (origin at the object
centre on the turntable axis, z up along the turntable axis, y from the home camera
towards the object), which is the simulation's world frame on the sim rig.
"""

from ._api import DEFAULT_HOST, DEFAULT_PORT, ServerThread, create_app, ensure_token, run_server
from ._engine import PARK_POSE, Engine, RigEngine, Stopped, Unsafe
from ._events import EventLog
from ._export import (
    DATASET_FORMATS,
    MARKER_NAME,
    ExportCamera,
    ExportError,
    ExportResult,
    committed_captures,
    export_scan,
    resolve_scan,
)
from ._journal import Journal
from ._models import (
    TERMINAL_SCAN_STATES,
    DaemonError,
    DaemonState,
    DeviceHealth,
    Event,
    NotFound,
    RecipeError,
    ScanRecord,
    ScanRequest,
    Service,
    StateConflict,
    Status,
)
from ._plan import (
    Plan,
    ScanGeometry,
    Step,
    StepCosts,
    build_plan,
    check_soft_limits,
    estimate_duration,
    grid_order,
    lens_for_rig,
    trapezoid_s,
)
from ._recipe import (
    AimSpec,
    CameraSpec,
    Recipe,
    ReprojectionSpec,
    SettleSpec,
    SlabSpec,
    load_recipe,
    parse_recipe,
    recipe_schema,
    validate_recipe,
)
from ._rigs import DEFAULT_SIM_RIG, TWIN_KINDS, TwinSet, make_plant, open_rig_with_twins, start_twins
from ._runner import Control, DaemonMachine, KeystoneCache, ScanRunner, StepTimes, transitions_table
from ._service import DEFAULT_SCENE, DaemonService, dry_run_report, geometry_for, plan_for

__all__ = [
    "DATASET_FORMATS",
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "DEFAULT_SCENE",
    "DEFAULT_SIM_RIG",
    "MARKER_NAME",
    "PARK_POSE",
    "TERMINAL_SCAN_STATES",
    "TWIN_KINDS",
    "AimSpec",
    "CameraSpec",
    "Control",
    "DaemonError",
    "DaemonMachine",
    "DaemonService",
    "DaemonState",
    "DeviceHealth",
    "Engine",
    "Event",
    "EventLog",
    "ExportCamera",
    "ExportError",
    "ExportResult",
    "Journal",
    "KeystoneCache",
    "NotFound",
    "Plan",
    "Recipe",
    "RecipeError",
    "ReprojectionSpec",
    "RigEngine",
    "ScanGeometry",
    "ScanRecord",
    "ScanRequest",
    "ScanRunner",
    "ServerThread",
    "Service",
    "SettleSpec",
    "SlabSpec",
    "StateConflict",
    "Status",
    "Step",
    "StepCosts",
    "StepTimes",
    "Stopped",
    "TwinSet",
    "Unsafe",
    "build_plan",
    "check_soft_limits",
    "committed_captures",
    "create_app",
    "dry_run_report",
    "ensure_token",
    "estimate_duration",
    "export_scan",
    "geometry_for",
    "grid_order",
    "lens_for_rig",
    "load_recipe",
    "make_plant",
    "open_rig_with_twins",
    "parse_recipe",
    "plan_for",
    "recipe_schema",
    "resolve_scan",
    "run_server",
    "start_twins",
    "transitions_table",
    "trapezoid_s",
    "validate_recipe",
]
