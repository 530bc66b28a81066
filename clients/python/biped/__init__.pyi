# Type stubs of the biped package (the in-process core). Units: SI (s, m, m/s, rad, N, J).
import os
from typing import Any, Iterator, Mapping, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str
#: The output tick, s.
TICK_SECONDS: float

class InvalidParameter(ValueError):
    #: The key (or field) refused, e.g. "stance_force", "change", "grid[1].values[2]".
    key: str

Number = Union[int, float]
#: A parameter value: a number in the key's unit, or a choice's name.
Value = Union[Number, str]
# terrain=: a kind's name, a profile's vertices [(x, z), ...] in m, or a profile file's path
TerrainArg = Union[str, Sequence[Sequence[Number]], os.PathLike[str]]
#: A model: None (Table I), a dict of model parameters, or the path of a model file.
ModelArg = Union[None, Mapping[str, Number], str, os.PathLike[str]]
#: A live change: (t s on the 1 ms grid, key, value).
Change = Tuple[Number, str, Value]

class Param(TypedDict, total=False):
    key: str
    unit: str
    kind: str  # "number" or "choice"
    range: Tuple[float, float] | None
    min_exclusive: bool
    choices: list[str] | None
    default: str
    live: bool
    description: str

class ScenarioInfo(TypedDict):
    name: str
    description: str
    duration: float  # s
    study_key: str | None
    study_values: list[float]
    config: dict[str, Value]

class Field(TypedDict):
    name: str
    unit: str
    description: str

def scenarios() -> list[ScenarioInfo]: ...
def params() -> dict[str, Param]: ...
def step_fields() -> list[Field]: ...
def apex_variables() -> list[Field]: ...

class Result:
    #: The CSV's columns (t s, x m, z m, vx m/s, vz m/s, pitch rad, phase, stance_leg, leg_angle
    #: rad, leg_length m, grf_x N, grf_z N, eri, hip_x m, hip_z m, angle_0 rad, angle_1 rad,
    #: length_0 m, length_1 m, slide), a row per 1 ms tick; empty with trajectory=False.
    trajectory: dict[str, npt.NDArray[Any]]
    #: The per-step metrics (step_fields()), an array each, a row per stance.
    steps: dict[str, npt.NDArray[Any]]
    #: The dict biped-sim run --summary writes.
    summary: dict[str, Any]
    #: Every event: t (s), type, leg, and reason / key, value / step.
    events: list[dict[str, Any]]
    @property
    def outcome(self) -> str: ...
    def to_pandas(self) -> Any: ...
    def steps_to_pandas(self) -> Any: ...
    def to_csv(self, path: str | os.PathLike[str] | None = ...) -> str | None: ...

def run(scenario: str = ..., duration: Number | None = ..., changes: Sequence[Change] = ..., *,
        model: ModelArg = ..., trajectory: bool = ..., terrain: TerrainArg = ...,
        **params: Value) -> Result: ...

class Simulation:
    def __init__(self, scenario: str = ..., duration: Number = ..., *, model: ModelArg = ...,
                 **params: Value) -> None: ...
    def advance(self, dt: Number) -> bool: ...
    def set(self, key: str, value: Value) -> float: ...
    def push(self, force_x: Number, force_z: Number, duration: Number) -> Tuple[float, float]: ...
    def reset(self) -> None: ...
    def fork(self) -> Simulation: ...
    #: t s, q [x m, z m, pitch rad, angle_0 rad, angle_1 rad, length_0 m, length_1 m], qd, phase,
    #: stance_leg, landing_leg, anchor m, cm m, cm_velocity m/s, hip m, pitch rad, leg_angle rad,
    #: leg_length m, foot (2x2) m, grf N, eri, steps, energy J, actuator_work J, impact_loss J,
    #: external_work J, friction_loss J, slide, ground_height m, fallen, fall_reason, finished.
    @property
    def state(self) -> dict[str, Any]: ...
    @property
    def events(self) -> list[dict[str, Any]]: ...
    @property
    def t(self) -> float: ...
    @property
    def tick(self) -> int: ...
    @property
    def done(self) -> bool: ...
    @property
    def config(self) -> dict[str, Value]: ...
    @property
    def steps(self) -> dict[str, npt.NDArray[Any]]: ...
    @property
    def changes(self) -> list[Tuple[float, str, Value]]: ...
    @property
    def summary(self) -> dict[str, Any]: ...

class Table:
    columns: list[str]
    #: The CSV text, the bytes biped-sim sweep writes.
    csv: str
    def __getitem__(self, name: str) -> npt.NDArray[Any]: ...
    def __contains__(self, name: object) -> bool: ...
    def __iter__(self) -> Iterator[str]: ...
    def __len__(self) -> int: ...
    def keys(self) -> list[str]: ...
    def items(self) -> list[Tuple[str, npt.NDArray[Any]]]: ...
    def to_pandas(self) -> Any: ...

def sweep(spec: Mapping[str, Any] | str | os.PathLike[str], jobs: int = ..., *, model: ModelArg = ...) -> Table: ...
def orbit(scenario: str = ..., *, period: int = ..., tolerance: float = ..., warmup: int = ...,
          jacobian_step: float = ..., model: ModelArg = ..., **params: Value) -> dict[str, Any]: ...
def continue_branch(key: str, start: Number, stop: Number, scenario: str = ..., *, steps: int = ...,
                    period: int = ..., warmup: int = ..., model: ModelArg = ...,
                    **params: Value) -> dict[str, Any]: ...
def basin(grid: Mapping[str, Sequence[Number] | Tuple[Number, Number, int]], scenario: str = ..., *,
          period: int = ..., warmup: int = ..., max_steps: int = ..., jobs: int = ...,
          model: ModelArg = ..., **params: Value) -> Table: ...
