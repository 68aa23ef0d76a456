"""Many closed loops at once: sweeps and the studies built on them.

Sweep specs, planning, executors (process pool, Dask), the resumable store, sampling of sets,
feasibility maps and certificates over sets.
"""

from chmpc.studies.maps import DEFAULT_WINDOW, STATUS_CODES, FeasibilityMap, feasibility_map
from chmpc.studies.plan import (
    SweepPlan,
    SweepPoint,
    default_chunk,
    default_workers,
    make_tasks,
    plan_sweep,
)
from chmpc.studies.records import PointResult, PointTiming, TaskRecord
from chmpc.studies.run import SweepInterrupted, SweepReport, results_by_key, run_sweep
from chmpc.studies.sampling import METHODS, SafeSet, grid_states, resolve_coordinates
from chmpc.studies.scenario_ref import ScenarioRef, resolve_scenario
from chmpc.studies.set_certificate import certify_set
from chmpc.studies.spec import (
    SPEC_VERSION,
    ComputeOptions,
    SweepSpec,
    load_sweep_spec,
    sweep_spec_from_dict,
    with_compute,
)
from chmpc.studies.store import (
    COLUMNS,
    FORMAT,
    RESULT_COLUMNS,
    SCHEMA,
    ResultStore,
    StoreError,
    StoreSummary,
    worker_id,
)
from chmpc.studies.worker import SweepController, run_chunk

__all__ = [
    "COLUMNS",
    "ComputeOptions",
    "DEFAULT_WINDOW",
    "FORMAT",
    "FeasibilityMap",
    "METHODS",
    "PointResult",
    "PointTiming",
    "RESULT_COLUMNS",
    "ResultStore",
    "SCHEMA",
    "SPEC_VERSION",
    "STATUS_CODES",
    "SafeSet",
    "ScenarioRef",
    "StoreError",
    "StoreSummary",
    "SweepController",
    "SweepInterrupted",
    "SweepPlan",
    "SweepPoint",
    "SweepReport",
    "SweepSpec",
    "TaskRecord",
    "certify_set",
    "default_chunk",
    "default_workers",
    "feasibility_map",
    "grid_states",
    "load_sweep_spec",
    "make_tasks",
    "plan_sweep",
    "resolve_coordinates",
    "resolve_scenario",
    "results_by_key",
    "run_chunk",
    "run_sweep",
    "sweep_spec_from_dict",
    "with_compute",
    "worker_id",
]
