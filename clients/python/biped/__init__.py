"""The biped running model's simulation core, in-process.

The same core as ``biped-sim`` and ``biped-server``, on the same run driver: a run here equals
the same request there, bit for bit (its trajectory, its per-step metrics, its summary). Every
loop runs in C++ with the GIL released, so threads run simulations side by side.

Units are SI throughout: s, m, m/s, rad, N, N m, J. Vectors are in the world frame, x forward
and z up. Bad input raises :class:`InvalidParameter` (a ``ValueError``) whose message names the
key and its allowed range and whose ``key`` attribute is the key.

>>> import biped
>>> r = biped.run("steady", duration=30, controller="regulated")
>>> r.outcome, round(r.summary["stats"]["mean_vx"], 2)    # mean CM speed over the last 10 s, m/s
('running', 3.0)
>>> len(r.trajectory["vx"]), float(r.trajectory["t"][-1])  # a row per 1 ms tick, t in s
(30001, 30.0)
"""
import json as _json
import os as _os


def _find_core():
    # the source tree's biped/ (clients/python, on PYTHONPATH for biped_client) has no compiled
    # core: take it from a built copy of the package further along sys.path
    import glob
    import sys
    here = _os.path.dirname(_os.path.abspath(__file__))
    for entry in sys.path:
        there = _os.path.join(_os.path.abspath(entry or "."), "biped")
        if there != here and glob.glob(_os.path.join(there, "_core*.so")):
            __path__.append(there)
            return
    raise ImportError(
        "biped's compiled core (biped._core) is not built: build the CMake target biped_python "
        "(cmake --build build --target biped_python) and put build/clients/python/package on "
        "PYTHONPATH, or pip install clients/python")


try:
    from . import _core
except ImportError:
    _find_core()
    from . import _core

__version__ = _core.__version__
__all__ = ["InvalidParameter", "Result", "Simulation", "Table", "TICK_SECONDS", "apex_variables", "basin",
           "continue_branch", "orbit", "params", "run", "scenarios", "step_fields", "sweep"]

#: Raised for bad input: a ValueError naming the key (``.key``) and its allowed range.
InvalidParameter = _core.InvalidParameter
#: The output tick, s: trajectories have a row every tick; changes and advances are whole ticks.
TICK_SECONDS = _core.TICK_SECONDS


def scenarios():
    """The paper's experiments, as a list of dicts: ``name``, ``description``, ``duration`` (s),
    ``study_key`` and ``study_values`` (a study over one parameter, or None and []) and ``config``
    (every parameter's value in the scenario, numbers in their units, choices as text)."""
    return _core.scenarios()


def params():
    """Every parameter a run takes, in the registry's order, as a dict keyed by name. Each entry:
    ``key``, ``unit`` (SI, "" when dimensionless), ``kind`` ("number" or "choice"), ``range``
    ((min, max) for a number, None for a choice) with ``min_exclusive``, ``choices`` (a choice's
    names, else None), ``default`` (as text), ``live`` (may change while a run goes) and
    ``description``. New parameters of the core appear here without a change to this module."""
    return {p["key"]: p for p in _core.params()}


def step_fields():
    """The per-step metrics (``Result.steps``' columns): a list of dicts ``name``, ``unit``,
    ``description``."""
    return _core.step_fields()


def apex_variables():
    """The variables of the stride map's state at the flight apex (``basin`` grids take them):
    a list of dicts ``name``, ``unit``, ``description``."""
    return _core.apex_variables()


class Result:
    """A finished run.

    ``trajectory``: the CSV's columns (``biped-sim run --csv``), each a NumPy array with a row per
    1 ms tick from t = 0 to the end: t (s), x, z (CM position, m), vx, vz (CM velocity, m/s),
    pitch (torso, rad, positive leans back), phase ("flight" or "stance"), stance_leg (0, 1, -1 in
    flight), leg_angle (rad from the vertical, positive ahead of the hip) and leg_length (m) of the
    stance leg (the landing leg in flight), grf_x, grf_z (ground force on the stance foot, N), eri
    (of the latest touchdown), hip_x, hip_z (m), angle_0, angle_1 (rad), length_0, length_1 (m),
    slide (the stance foot slides: +1 forward, -1 backward, 0 when it sticks or in flight), and
    for a model with knees (model=articulated) knee_x_0, knee_z_0, knee_x_1, knee_z_1 (m).
    stance_leg and slide are integer arrays.
    Empty when the run was made with ``trajectory=False``.

    ``steps``: the per-step metrics, one array per field of :func:`step_fields` (t_touchdown s,
    vx_i m/s, vz_i m/s downward, theta_o rad, l_o m, R N, eri, t_contact s, ...), a row per stance.

    ``summary``: the dict ``biped-sim run --summary`` writes (outcome, fall, energy, configuration,
    changes, statistics, every step), from the same code.

    ``events``: every event in order, each a dict ``t`` (s), ``type`` (touchdown, liftoff,
    step (a stance and its flight complete), apex, scuff, fall, param_change, finished,
    slip_start, slip_end), ``leg`` (or None), and ``reason`` (fall), ``key`` and ``value``
    (param_change), ``direction`` (slip_start: +1 forward, -1 backward), ``distance`` (slip_end,
    m), ``step`` (the step's metrics as known then: touchdown, liftoff and step).
    """

    def __init__(self, raw):
        self._columns = list(raw["columns"])
        self.trajectory = {}
        for name, values in zip(raw["columns"], raw["arrays"]):
            self.trajectory[name] = values
        if "phase" in self.trajectory:
            import numpy as np
            codes = self.trajectory["phase"]
            self._phase_codes = codes
            self.trajectory["phase"] = np.where(codes == 0, "flight", "stance")
            for name in raw["integer_columns"]:
                self.trajectory[name] = self.trajectory[name].astype(np.int8)
        self.steps = raw["steps"]
        self.summary = raw["summary"]
        self.events = raw["events"]

    @property
    def outcome(self):
        """"running" (reached its duration) or "fell"."""
        return self.summary["outcome"]

    def to_pandas(self):
        """The trajectory as a pandas DataFrame (needs pandas), a column per CSV column."""
        import pandas as pd
        return pd.DataFrame(self.trajectory)

    def steps_to_pandas(self):
        """The per-step metrics as a pandas DataFrame (needs pandas), a row per stance."""
        import pandas as pd
        return pd.DataFrame(self.steps)

    def to_csv(self, path=None):
        """The trajectory as the CSV ``biped-sim run --csv`` writes, byte for byte (the same
        formatting code); written to ``path`` when given, else returned as text."""
        if not self._columns:
            raise _invalid("trajectory", "this run was made with trajectory=False")
        cols = [self._phase_codes if name == "phase" else self.trajectory[name] for name in self._columns]
        text = _core.trajectory_csv(cols)
        if path is None:
            return text
        with open(path, "w", encoding="ascii") as f:
            f.write(text)
        return None

    def __repr__(self):
        s = self.summary
        return (f"<biped.Result {s['scenario']}: {s['outcome']} at t={s['sim_time']:.3f} s, "
                f"{s['step_count']} steps, mean vx {s['stats']['mean_vx']} m/s>")


def _model_kind(model, overrides):
    """A model kind's name given as ``model`` (``model="articulated"``) is the ``model`` parameter,
    not a model file: (the model for the core, the parameter overrides)."""
    if isinstance(model, str):
        kinds = next(p["choices"] for p in _core.params() if p["key"] == "model")
        if model in kinds:
            return None, {**overrides, "model": model}
    return model, overrides


def run(scenario="steady", duration=None, changes=(), *, model=None, trajectory=True, **params):
    """Runs a scenario to its end and returns a :class:`Result`.

    scenario: a name of :func:`scenarios` (a study such as "robustness" is a sweep: see
        :func:`sweep`). duration: simulated seconds (> 0); None takes the scenario's own (30 s for
        "steady"). changes: live changes ``(t, key, value)`` at simulated times t (s, on the 1 ms
        grid, before the end), as ``biped-sim run --change T:KEY=VALUE`` and a client's setParams
        make them. model: None (Table I), a dict of model parameters, the path of a model file
        (``biped-sim --model``), or a model kind's name ("telescoping", "articulated": the
        ``model`` parameter, ``--set model=articulated``). trajectory: False keeps no trajectory (faster, for fits and large
        studies). params: parameter overrides by key (:func:`params`), numbers in their units or a
        choice's name, e.g. ``controller="regulated", stance_force=1500, integrator="dopri5"``.
        ``terrain`` takes a kind's name ("flat", "grade", "step", "rough") or a profile: its
        vertices ``[(x, z), ...]`` in m (a list or an N x 2 array), or the path of a profile file
        (``biped-sim --terrain FILE``: a JSON array of [x, z], or {"vertices": [...]}).

    Raises :class:`InvalidParameter` naming the key and its range for an unknown scenario or key,
    a value out of range, a change off the grid or after the end, a bad terrain vertex.
    """
    model, params = _model_kind(model, params)
    return Result(_core.run(scenario, duration, list(changes or ()), params, model, trajectory))


class Simulation:
    """A run stepped by hand, on the same run driver as :func:`run`: advancing it to t gives
    the state :func:`run` has at t, bit for bit.

    ``Simulation(scenario="steady", duration=0.0, model=None, **params)``: the scenario with
    parameter overrides (as :func:`run`'s); duration 0 (s) is open-ended: the run goes on until it
    falls. The GIL is released while it advances; one advance at a time per simulation.
    """

    def __init__(self, scenario="steady", duration=0.0, *, model=None, **params):
        model, params = _model_kind(model, params)
        self._sim = _core.Simulation(scenario, duration, params, model)

    def advance(self, dt):
        """Advances ``dt`` seconds (a whole number of 1 ms ticks) with the GIL released.
        Returns False once the run has ended (fallen, or its duration reached), True while it goes
        on. :attr:`events` then holds what happened during the advance."""
        return self._sim.advance(dt)

    def set(self, key, value):
        """A live change now, between two ticks, as a client's setParams: ``key`` one with
        live=True in :func:`params`, ``value`` a number in its unit or a choice's name. Returns the
        simulated time it took effect, s; its param_change event is in :attr:`events`. A refused
        change (unknown key, out of range, fixed at start) raises InvalidParameter and changes
        nothing."""
        return self._sim.set(key, value)

    def push(self, force_x, force_z, duration):
        """A push: a force (force_x forward, force_z up, N) on the torso's CM for ``duration`` s
        (whole ticks, up to 10 s) from now, as two live changes (on, and off when it ends).
        Returns (start, end), simulated times in s."""
        return self._sim.push(force_x, force_z, duration)

    def reset(self):
        """Back to the start: t = 0, no changes, no steps."""
        self._sim.reset()

    def fork(self):
        """A copy of this simulation as it is now, which goes on exactly as this one would."""
        copy = Simulation.__new__(Simulation)
        copy._sim = self._sim.fork()
        return copy

    @property
    def state(self):
        """The state now, a dict: t (s); q, the 7 coordinates [hip x (m), hip z (m), torso pitch
        (rad, positive leans back), leg 0 angle, leg 1 angle (rad from the vertical, positive
        ahead of the hip), leg 0 length, leg 1 length (m)]; qd, their rates (m/s, rad/s); phase
        ("flight" or "stance"); stance_leg (-1 in flight); landing_leg (the leg that lands next);
        anchor (the stance foot's pin, m); cm, cm_velocity (whole-body CM, m and m/s); hip (m);
        pitch (rad); leg_angle, leg_length (per leg, rad and m); foot (2x2: a row per leg, m);
        knee (2x2, a row per leg, m, for model=articulated; None for the telescoping model);
        grf (ground force on the stance foot, N); eri (of the latest touchdown); steps
        (touchdowns); energy, actuator_work, impact_loss, external_work, friction_loss (J);
        slide (the stance foot slides: +1 forward, -1 backward, 0 when it sticks or in flight);
        ground_height (the ground under the CM, m); fallen, fall_reason (or None), finished."""
        return self._sim.state

    @property
    def events(self):
        """Events of the last advance, set or push, oldest first (as :attr:`Result.events`)."""
        return self._sim.events

    @property
    def t(self):
        """Simulated time, s."""
        return self._sim.t

    @property
    def tick(self):
        """Ticks (of 1 ms) so far."""
        return self._sim.tick

    @property
    def done(self):
        """True once the run has ended (fallen, or its duration reached)."""
        return self._sim.done

    @property
    def config(self):
        """Every parameter's value now (after scheduled and live changes), by key."""
        return self._sim.config

    @property
    def steps(self):
        """The per-step metrics so far, as :attr:`Result.steps`."""
        return self._sim.steps

    @property
    def changes(self):
        """The live changes so far, as (t s, key, value) tuples."""
        return self._sim.changes

    @property
    def summary(self):
        """The summary dict of the run so far (as :attr:`Result.summary`)."""
        return self._sim.summary

    def __repr__(self):
        s = self.state
        fallen = ", fallen" if s["fallen"] else ""
        return f"<biped.Simulation t={s['t']:.3f} s, {s['phase']}, {s['steps']} steps{fallen}>"


def _invalid(key, message):
    err = InvalidParameter(f"{key}: {message}")
    err.key = key
    return err


class Table:
    """A sweep's results table (``biped-sim sweep``'s CSV): ``columns`` (the header's names),
    ``table[name]`` a NumPy array per column (numbers as float, or int where every value is a whole
    number in the CSV, text as str; an empty cell is NaN), ``len(table)`` rows, ``csv`` the CSV
    text itself (the same bytes ``biped-sim sweep`` writes), ``to_pandas()``."""

    def __init__(self, csv_text):
        import csv as _csv
        import io as _io
        import numpy as np
        self.csv = csv_text
        rows = list(_csv.reader(_io.StringIO(csv_text)))
        self.columns = rows[0] if rows else []
        body = rows[1:]
        self._data = {}
        for i, name in enumerate(self.columns):
            cells = [r[i] for r in body]
            self._data[name] = _column(np, cells)

    def __getitem__(self, name):
        return self._data[name]

    def __contains__(self, name):
        return name in self._data

    def __iter__(self):
        return iter(self.columns)

    def __len__(self):
        return len(next(iter(self._data.values()))) if self._data else 0

    def keys(self):
        return list(self.columns)

    def items(self):
        return [(c, self._data[c]) for c in self.columns]

    def to_pandas(self):
        """The table as a pandas DataFrame (needs pandas)."""
        import pandas as pd
        return pd.DataFrame({c: self._data[c] for c in self.columns})

    def __repr__(self):
        return f"<biped.Table {len(self)} rows: {', '.join(self.columns)}>"


def _column(np, cells):
    try:
        values = [float(c) if c != "" else float("nan") for c in cells]
    except ValueError:
        return np.array(cells, dtype=str)
    if all(c != "" and c.lstrip("-").isdigit() for c in cells):
        return np.array([int(c) for c in cells], dtype=np.int64)
    return np.array(values, dtype=np.float64)


def _plain(value):
    # NumPy scalars and arrays in a spec, as JSON numbers and lists
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{value!r} is not a number, text, list or dict")


def _spec_text(spec):
    if isinstance(spec, dict):
        try:
            return _json.dumps(spec, default=_plain)
        except (TypeError, ValueError) as e:
            raise _invalid("sweep", f"the spec is not JSON: {e}") from e
    if isinstance(spec, (str, bytes, _os.PathLike)):
        path = _os.fspath(spec)
        try:
            with open(path, encoding="utf-8") as f:
                return f.read()
        except OSError as e:
            raise _invalid("sweep", f"cannot read '{path}': {e.strerror}") from e
    raise _invalid("sweep", f"the spec must be a dict or the path of a sweep file, got {spec!r}")


def sweep(spec, jobs=1, *, model=None):
    """Runs every point of a sweep and returns its :class:`Table`, equal to ``biped-sim sweep``'s.

    spec: a sweep as a dict (the sweep file's JSON, docs/sweeps.md: scenario, set, grid or points,
        duration, speed_window, settle_steps, changes, analysis) or the path of a sweep file.
    jobs: threads computing points at once (1 to 256); the GIL is released while they run.
    model: as :func:`run`'s.
    Raises :class:`InvalidParameter` naming the field (e.g. "grid[1].values[2]").
    """
    return Table(_core.sweep(_spec_text(spec), jobs, model))


def orbit(scenario="steady", *, period=1, tolerance=1e-9, warmup=20, jacobian_step=1e-6, model=None, **params):
    """The periodic gait of a configuration: a fixed point of the stride map at the flight apex
    and its Floquet multipliers (``biped-sim orbit --json``'s dict, docs/stability.md): converged
    (and why not), period, residual, iterations, state (named apex variables with units), speed
    (m/s), stride_time (s), eri per step, multipliers ({re, im, abs}, largest first),
    max_abs_multiplier, stable, wall_seconds.

    period: steps per period (1 to 16; 2 for a limp). tolerance: max |P(s) - s| accepted (1e-14
    to 1). warmup: steps of a plain run that make the starting guess (0 to 10000). jacobian_step:
    relative finite-difference step (1e-10 to 1e-2). params: overrides as in :func:`run`.
    Not converging is an answer (converged False), not an error.
    """
    return _core.orbit(scenario, params, model, period, tolerance, warmup, jacobian_step)


def continue_branch(key, start, stop, scenario="steady", *, steps=20, period=1, warmup=20, model=None, **params):
    """Follows the periodic gait as the number parameter ``key`` goes from ``start`` to ``stop``
    in ``steps`` intervals (1 to 1000), with the period doublings and folds located between
    nodes (``biped-sim continue --json``'s dict): key, complete (and why not), points ([{value,
    ...orbit}]), bifurcations ([{kind, value, lo, hi, inside, outside}]), wall_seconds."""
    return _core.continue_branch(scenario, key, float(start), float(stop), steps, params, model, period, warmup)


def basin(grid, scenario="steady", *, period=1, warmup=20, max_steps=300, jobs=1, model=None, **params):
    """Where starts around the periodic gait go (``biped-sim basin``'s table, a sweep with
    analysis "basin"): each grid point is the orbit's apex with the grid's variables replaced,
    run until it reaches the orbit, another periodic gait, or falls.

    grid: {variable: values} over :func:`apex_variables` (e.g. {"hip_vx": [2.8, 3.0, 3.2]}); a
    value list, or (from, to, n) for n evenly spaced values. A product grid in the given order.
    max_steps: steps before a point is "undecided" (1 to 100000). Returns a :class:`Table`.
    """
    axes = []
    for name, values in grid.items():
        if isinstance(values, tuple) and len(values) == 3:
            lo, hi, n = values
            if not isinstance(n, int) or n < 1:
                raise _invalid("grid", f"{name}: n must be a whole number >= 1, got {n!r}")
            values = [lo if n == 1 else lo + (hi - lo) * k / (n - 1) for k in range(n)]
        axes.append({"key": name, "values": list(values)})
    spec = {"scenario": scenario, "analysis": "basin", "period": period, "warmup": warmup,
            "max_steps": max_steps, "grid": axes}
    if params:
        spec["set"] = params
    return sweep(spec, jobs, model=model)
