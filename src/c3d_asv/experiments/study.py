"""A study: every test x every controller x every seed, run in parallel, resumable.

The paper's study (section III) is :data:`PAPER_TESTS` x :data:`PAPER_CONTROLLERS` x seeds
``0..N-1`` (evaluation seeds; the controllers' tuning uses seeds from 1000 up, so the two
never overlap). One run is one call of :func:`~c3d_asv.experiments.run.run_scenario` on the
simulator.

Layout of the output folder ``DIR``::

    DIR/runs/TEST/CONTROLLER/seed_N/metrics.json   every run (written last: marks it finished)
    DIR/runs/TEST/CONTROLLER/seed_N/log.csv        only for the artefact seeds (default: 0)
    DIR/runs/TEST/CONTROLLER/seed_N/trajectory.png
    DIR/runs/TEST/CONTROLLER/seed_N/error.json     a run that raised (retried on the next call)
    DIR/results.json, DIR/report.md, DIR/figures/*.png

Resuming. Each finished run is stored atomically (temporary file, then rename), its
``metrics.json`` last; ``metrics.json`` carries a key of what was run (scenario contents,
controller, seed, duration, package version). A later call with the same ``DIR`` skips every
run whose ``metrics.json`` is readable and has the matching key, so an interrupted study
(Ctrl-C, a killed process, a power cut) loses only the runs that were in progress. A finished
run of an artefact seed without its ``log.csv`` (the artefact seeds changed) is run again.

Workers return their outputs (metrics, and for artefact seeds the log and figure as bytes) to
the calling process, which is the only writer; a Dask cluster therefore needs no shared file
system.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import math
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from c3d_asv import __version__
from c3d_asv.errors import C3DInputError
from c3d_asv.experiments.executors import Executor, SerialExecutor
from c3d_asv.experiments.scenario import Scenario, load_scenario
from c3d_asv.io import atomic_write, atomic_write_json, source_digest

__all__ = [
    "resolve_factory",
    "make_own_controller",
    "PAPER_TESTS",
    "PAPER_CONTROLLERS",
    "PAPER_GROUPS",
    "TestGroup",
    "StudyConfig",
    "RunSpec",
    "RunOutput",
    "StudyOutcome",
    "quick_config",
    "plan_runs",
    "execute_run",
    "run_study",
    "load_finished",
    "run_dir",
    "build_controller",
]

#: Controllers are tuned on seeds from here up (:mod:`c3d_asv.control.tuning`); evaluation
#: seeds stay below.
FIRST_TUNING_SEED = 1000

#: The paper's simulated tests, then its lake tests re-created in simulation.
PAPER_TESTS: tuple[str, ...] = (
    "nominal", "motor", "motor_rudder", "motor_rudder_load",
    "real_nominal", "real_motor", "real_motor_trim", "real_motor_trim_sandbag",
)

#: The paper's controllers plus the oracle (the same cascade on the true model).
PAPER_CONTROLLERS: tuple[str, ...] = ("pid", "c3d-nominal", "c3d", "oracle")


@dataclass(frozen=True)
class TestGroup:
    """A group of tests reported together (one bar chart, one set of goals).

    Attributes
    ----------
    key : str
        Short identifier (``"simulation"``, ``"lake"``).
    title : str
        Title in figures and the report.
    tests : tuple of str
        Test names (scenario names) in display order.
    """

    key: str
    title: str
    tests: tuple[str, ...]


#: The paper's two groups: the simulated tests and the lake tests.
PAPER_GROUPS: tuple[TestGroup, ...] = (
    TestGroup("simulation", "Simulated tests", PAPER_TESTS[:4]),
    TestGroup("lake", "Lake tests (re-created in simulation)", PAPER_TESTS[4:]),
)


@dataclass(frozen=True)
class StudyConfig:
    """What a study runs.

    Attributes
    ----------
    tests : tuple of str
        Built-in scenario names or paths of scenario files.
    controllers : tuple of str
        Controller names understood by ``controller_factory``.
    seeds : tuple of int
        Evaluation seeds (plant noise; each controller seeds itself from it).
    duration_s : float or None
        Override of every scenario's duration, s (``None``: the scenario's own).
    artefact_seeds : tuple of int
        Seeds whose runs also write ``log.csv`` and ``trajectory.png``.
    groups : tuple of TestGroup
        How tests are grouped in figures and goals; tests in no group form their own.
    detecting_controllers : tuple of str
        Controllers that run a change point detector (a changed test without a detection
        is listed as a missed detection for them).
    controller_factory : str
        ``"package.module:function"`` with signature
        ``function(name, *, scenario, plant, seed, quick) -> Controller``.
    controller_factories : tuple of (str, str)
        Controllers made by another factory than ``controller_factory``: ``(name,
        "package.module:function")`` pairs, the function with the same signature; each name
        must be one of ``controllers``. This is how a user's own controller joins the study
        beside the project's, on the same tests and seeds (``c3d reproduce --add-controller``).
    quick : bool
        Shortened study (CI): passed to the factory, noted in the report.
    """

    tests: tuple[str, ...] = PAPER_TESTS
    controllers: tuple[str, ...] = PAPER_CONTROLLERS
    seeds: tuple[int, ...] = tuple(range(10))
    duration_s: float | None = None
    artefact_seeds: tuple[int, ...] = (0,)
    groups: tuple[TestGroup, ...] = PAPER_GROUPS
    detecting_controllers: tuple[str, ...] = ("c3d",)
    controller_factory: str = "c3d_asv.experiments.study:build_controller"
    controller_factories: tuple[tuple[str, str], ...] = ()
    quick: bool = False

    def __post_init__(self) -> None:
        if not self.tests:
            raise C3DInputError("study: at least one test is needed")
        if not self.controllers:
            raise C3DInputError("study: at least one controller is needed")
        if len(set(self.controllers)) != len(self.controllers):
            raise C3DInputError("study: controllers must be distinct")
        if not self.seeds:
            raise C3DInputError("study: at least one seed is needed")
        for s in (*self.seeds, *self.artefact_seeds):
            if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**32:
                raise C3DInputError(f"study: seeds must be whole numbers in [0, 2^32), got {s!r}")
        if len(set(self.seeds)) != len(self.seeds):
            raise C3DInputError("study: seeds must be distinct")
        if max(self.seeds) >= FIRST_TUNING_SEED:
            raise C3DInputError(
                f"study: evaluation seeds must be below {FIRST_TUNING_SEED} (the controllers are tuned on "
                f"seeds from {FIRST_TUNING_SEED} up), got {max(self.seeds)}"
            )
        if self.duration_s is not None and not (isinstance(self.duration_s, (int, float))
                                                and math.isfinite(self.duration_s) and self.duration_s > 0):
            raise C3DInputError(f"study: duration_s must be a finite number > 0, got {self.duration_s!r}")
        if not _factory_path(self.controller_factory):
            raise C3DInputError("study: controller_factory must be 'package.module:function'")
        for pair in self.controller_factories:
            if not (isinstance(pair, tuple) and len(pair) == 2 and isinstance(pair[0], str) and _factory_path(pair[1])):
                raise C3DInputError(f"study: controller_factories: expected (name, 'package.module:function') "
                                    f"pairs, got {pair!r}")
            if pair[0] not in self.controllers:
                raise C3DInputError(f"study: controller_factories: {pair[0]!r} is not one of the study's controllers")
        names = [name for name, _ in self.controller_factories]
        if len(set(names)) != len(names):
            raise C3DInputError("study: controller_factories: a controller is named twice")

    def factory_of(self, controller: str) -> str:
        """The factory that makes ``controller``."""
        return dict(self.controller_factories).get(controller, self.controller_factory)


def _factory_path(path: object) -> bool:
    """Whether ``path`` reads ``package.module:function`` (dotted Python names, one colon)."""
    if not isinstance(path, str) or path.count(":") != 1:
        return False
    module, _, attr = path.partition(":")
    return attr.isidentifier() and all(part.isidentifier() for part in module.split("."))


def quick_config(*, seeds: int = 1, duration_s: float = 80.0) -> StudyConfig:
    """The paper's study shortened for CI: ``seeds`` seeds, runs of ``duration_s`` s."""
    return StudyConfig(seeds=tuple(range(seeds)), duration_s=duration_s, quick=True)


@dataclass(frozen=True)
class RunSpec:
    """One run to do (picklable; sent to a worker).

    Attributes
    ----------
    test, controller : str
        Scenario name and controller name.
    seed : int
    scenario : Scenario
        The loaded scenario (so workers need no access to its file).
    duration_s : float
        Run length, s.
    artefacts : bool
        Also return the log and the trajectory figure.
    factory : str
        ``StudyConfig.controller_factory``.
    quick : bool
        Passed to the factory.
    key : str
        Fingerprint of what is run (stored in ``metrics.json``).
    """

    test: str
    controller: str
    seed: int
    scenario: Scenario
    duration_s: float
    artefacts: bool
    factory: str
    quick: bool
    key: str


@dataclass
class RunOutput:
    """What a worker returns.

    Attributes
    ----------
    metrics : dict or None
        The run's metrics, or None if it raised.
    files : dict of str to bytes
        Artefacts by file name (``log.csv``, ``trajectory.png``).
    error : str or None
        The traceback, if the run raised.
    wall_s : float
        Wall time in the worker, s.
    """

    metrics: dict[str, Any] | None
    files: dict[str, bytes] = field(default_factory=dict)
    error: str | None = None
    wall_s: float = 0.0


@dataclass
class StudyOutcome:
    """The result of :func:`run_study`.

    Attributes
    ----------
    out_dir : Path
    runs : list of dict
        Metrics of every finished run (reused and new), in plan order.
    failures : list of dict
        Runs that raised: test, controller, seed, error (last line), traceback.
    not_run : list of dict
        Test and controller pairs that the controller's factory declared it cannot run
        (:func:`unavailable`; e.g. the oracle on a plant of the user's own): test, controller,
        seeds, reason. They are neither run nor counted as failed.
    computed, reused : int
        Runs computed in this call, and taken from ``out_dir``.
    wall_s : float
        Wall time of the runs in this call, s (excluding report and figures).
    total_wall_s : float
        Wall time of the whole call, s.
    results, report, figures : Path, Path, list of Path
        Written files.
    """

    out_dir: Path
    runs: list[dict[str, Any]]
    failures: list[dict[str, Any]]
    computed: int
    reused: int
    wall_s: float
    total_wall_s: float = 0.0
    results: Path | None = None
    report: Path | None = None
    figures: list[Path] = field(default_factory=list)
    figure_problems: list[str] = field(default_factory=list)
    not_run: list[dict[str, Any]] = field(default_factory=list)

    @property
    def runs_not_made(self) -> int:
        """Runs of ``not_run``: its pairs times their seeds."""
        return sum(len(x["seeds"]) for x in self.not_run)


def run_dir(out_dir: str | Path, *, test: str, controller: str, seed: int) -> Path:
    """``out_dir/runs/TEST/CONTROLLER/seed_N``."""
    return Path(out_dir) / "runs" / _safe(test) / _safe(controller) / f"seed_{int(seed)}"


def _safe(name: str) -> str:
    out = "".join(ch if (ch.isalnum() or ch in "-_.") else "_" for ch in name)
    if not out or out.startswith("."):
        out = "_" + out
    return out


def _scenario_key(scenario: Scenario) -> str:
    return repr(replace(scenario, source=""))


def _code_digest() -> str:
    """Digest of the source that produces a run (simulator, learning, detection, control,
    scoring), so that a run stored by other code is recomputed, not reused."""
    return source_digest(("vessel", "excitation", "koopman", "detection", "control", "experiments"))


def _run_key(*, scenario: Scenario, controller: str, seed: int, duration_s: float, factory: str, quick: bool) -> str:
    text = "\n".join([__version__, _code_digest(), _scenario_key(scenario), controller, str(seed),
                      repr(float(duration_s)), factory, str(bool(quick))])
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def load_tests(tests: Sequence[str]) -> list[Scenario]:
    """Load every test's scenario; names must be distinct."""
    scenarios = [load_scenario(t) for t in tests]
    names = [s.name for s in scenarios]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise C3DInputError(f"study: two tests share the scenario name {dup[0]!r}")
    return scenarios


def plan_runs(config: StudyConfig, *, scenarios: Sequence[Scenario] | None = None) -> list[RunSpec]:
    """Every run of the study, in report order (test, controller, seed)."""
    scenarios = list(scenarios) if scenarios is not None else load_tests(config.tests)
    specs = []
    artefact = set(config.artefact_seeds)
    for sc in scenarios:
        duration = sc.duration_s if config.duration_s is None else float(config.duration_s)
        for ctrl in config.controllers:
            for seed in config.seeds:
                factory = config.factory_of(ctrl)
                specs.append(RunSpec(
                    test=sc.name, controller=ctrl, seed=int(seed), scenario=sc, duration_s=duration,
                    artefacts=seed in artefact, factory=factory, quick=config.quick,
                    key=_run_key(scenario=sc, controller=ctrl, seed=seed, duration_s=duration,
                                 factory=factory, quick=config.quick),
                ))
    return specs


# -- the worker side -------------------------------------------------------------------------

_FACTORIES: dict[str, Callable[..., Any]] = {}


def resolve_factory(path: str, *, what: str | None = None) -> Callable[..., Any]:
    """The controller factory ``"package.module:function"`` (imported once per process).

    Parameters
    ----------
    path : str
        ``package.module:function``.
    what : str, optional
        How messages name it (e.g. ``"--controller mypkg.ctl:make"``; default
        ``"controller factory 'PATH'"``).

    Raises
    ------
    C3DInputError
        If ``path`` does not read so, the module or the function cannot be found, or the
        function is not callable.
    """
    fn = _FACTORIES.get(path)
    if fn is None:
        what = what or f"controller factory {path!r}"
        if not _factory_path(path):
            raise C3DInputError(f"{what}: expected package.module:function (dotted Python names either side of "
                                f"one ':'), got {path!r}")
        attr = path.partition(":")[2]
        fn = getattr(_factory_module(path, what=what), attr, None)
        if fn is None:
            raise C3DInputError(f"{what}: cannot import (no {attr!r} in its module)")
        if not callable(fn):
            raise C3DInputError(f"{what}: {attr} is {_a(type(fn).__name__)}, not a function (it must be called "
                                f"as {attr}(name, *, scenario, plant, seed, quick))")
        _FACTORIES[path] = fn
    return fn


def _factory_module(path: str, *, what: str | None = None):
    """The module of a factory ``"package.module:function"``."""
    try:
        return importlib.import_module(path.partition(":")[0])
    except ImportError as exc:
        raise C3DInputError(f"{what or f'controller factory {path!r}'}: cannot import ({exc})") from None


def _a(noun: str) -> str:
    """``noun`` with its indefinite article."""
    return f"{'an' if noun[:1].lower() in 'aeiou' else 'a'} {noun}"


def make_own_controller(path: str, name: str, *, scenario: Scenario | None, plant, seed: int, quick: bool,
                        what: str | None = None):
    """Build a user's controller with the factory ``path`` and check it has the contract.

    Calls ``FUNCTION(name, *, scenario=scenario, plant=plant, seed=seed, quick=quick)`` (the
    signature of :class:`StudyConfig`'s ``controller_factory``).

    Parameters
    ----------
    path : str
        ``package.module:function``.
    name : str
        The name the controller is asked to take.
    scenario : Scenario or None
        The test (None where there is none, e.g. a ROS backseat without ``--scenario``).
    plant : Plant
        The plant of the run (its ``control_dt``; the backseat's never steps).
    seed : int
    quick : bool
    what : str, optional
        How messages name the factory (default: ``"--controller PATH"``).

    Raises
    ------
    C3DInputError
        One line: the factory cannot be found, raised (its exception's type and message), or
        returned something without the Controller contract (what is missing).
    """
    what = what or f"--controller {path}"
    factory = resolve_factory(path, what=what)
    function = path.partition(":")[2]
    try:
        controller = factory(name, scenario=scenario, plant=plant, seed=seed, quick=quick)
    except Exception as exc:  # noqa: BLE001 - the user's code: its failure is reported in one line
        message = " ".join(str(exc).split())
        raise C3DInputError(f"{what}: {function} raised {type(exc).__name__}" + (f": {message}" if message else "")
                            ) from None
    from c3d_asv.control.base import contract_problem

    problem = contract_problem(controller)
    if problem is not None:
        raise C3DInputError(f"{what}: {function} returned {problem} (a controller has name, events, "
                            f"reset(*, goal), command(obs), status(): c3d_asv.control.base.Controller)")
    return controller


def build_controller(name: str, *, scenario: Scenario, plant, seed: int, quick: bool = False,
                     detector_weather: str | None = None, velocity_lowpass_s: float = 0.0,
                     detector_logs: str | None = None):
    """The project's controllers by name, for a study run.

    Parameters
    ----------
    name : {"pid", "c3d-nominal", "c3d", "oracle"}
    scenario : Scenario
        The test: its vessel *before* any change is the nominal vessel of the Koopman model.
    plant : Simulator
        The plant of this run (its control period; the oracle reads its true configuration).
    seed : int
        Evaluation seed: also seeds the supervisor's random-walk excitation, so that the
        seeds are independent repetitions of the whole closed loop.
    quick : bool
        Unused: quick studies shorten the runs, not the controllers' settings.
    detector_weather : {"tuning", "operating"}, optional
        ``DetectorCalibration.weather`` of ``c3d`` (where its detector is calibrated); None:
        the scenario file's ``[controller.calibration] weather``, else ``"operating"``.
    velocity_lowpass_s : float
        ``CascadeParams.velocity_lowpass_s`` of the cascade controllers, s (0: off).
    detector_logs : str, optional
        ``DetectorCalibration.logs`` of ``c3d`` (a transition file of the boat's nominal
        operation); None: the scenario file's ``[controller.calibration] logs``.

    Notes
    -----
    The nominal model and the detector calibration are cached on disk by the control layer
    (:func:`c3d_asv.control.supervisor.nominal_model`); :func:`prepare` fills the cache
    before a study fans out, so every worker loads them.
    """
    del quick
    from c3d_asv.control.factory import make_controller

    settings = scenario.controller_settings().with_options(velocity_lowpass_s=velocity_lowpass_s or None)
    if name == "c3d":
        settings = replace(settings, supervisor=replace(settings.supervisor, excitation_seed=int(seed))
                           ).with_options(detector_weather=detector_weather, detector_logs=detector_logs)
    return make_controller(name, plant=plant, vessel=scenario.params, settings=settings,
                           **nominal_plant_of(scenario, controller=name))


def nominal_plant_of(scenario: Scenario, *, controller: str) -> dict[str, Any]:
    """``make_controller``'s ``nominal_plant`` and ``nominal_plant_key`` for ``scenario``.

    A plant of the user's own (``scenario.params`` None) is learnt from its nominal vessel
    (``[vessel] nominal_plant_kwargs``), named by a digest of the scenario so that one
    process drives it for its learning data once; the built-in simulator needs neither.
    """
    if scenario.params is not None or controller not in ("c3d", "c3d-nominal"):
        return {}
    return {"nominal_plant": scenario.make_plant(changes=False, faults=False),
            "nominal_plant_key": hashlib.sha256(repr(scenario).encode("utf-8")).hexdigest()}


def execute_run(spec: RunSpec) -> RunOutput:
    """Do one run (in a worker): build the plant and controller, run, score; never raises.

    Returns
    -------
    RunOutput
        Metrics (with ``study_key``), artefacts as bytes if ``spec.artefacts``, or the
        traceback of what went wrong.
    """
    from c3d_asv.experiments.run import run_scenario, write_run

    t0 = time.perf_counter()
    try:
        plant = spec.scenario.make_plant()
        controller = resolve_factory(spec.factory)(spec.controller, scenario=spec.scenario, plant=plant,
                                            seed=spec.seed, quick=spec.quick)
        result = run_scenario(spec.scenario, controller, seed=spec.seed, duration_s=spec.duration_s, plant=plant)
        metrics = dict(result.metrics)
        metrics.update(test=spec.test, controller=spec.controller, seed=spec.seed, study_key=spec.key)
        files: dict[str, bytes] = {}
        if spec.artefacts:
            with tempfile.TemporaryDirectory(prefix="c3d-run-") as tmp:
                write_run(result, out_dir=tmp, goal=spec.scenario.goal)
                for name in ("log.csv", "trajectory.png"):
                    p = Path(tmp) / name
                    if p.is_file():
                        files[name] = p.read_bytes()
        # JSON round trip here, so a metric that cannot be stored fails this run, not the writer
        metrics = json.loads(json.dumps(metrics, allow_nan=False, default=_json_default))
        return RunOutput(metrics=metrics, files=files, wall_s=time.perf_counter() - t0)
    except Exception:  # noqa: BLE001 - one failed run must not stop a study; it is reported
        return RunOutput(metrics=None, error=traceback.format_exc(), wall_s=time.perf_counter() - t0)


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


# -- the writing side ------------------------------------------------------------------------

def load_finished(path: Path, *, key: str) -> dict[str, Any] | None:
    """The metrics in ``path`` if it is a finished run with this key, else None."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or data.get("study_key") != key:
        return None
    return data


def _clean_stale(folder: Path) -> None:
    # temporary files of a write that was killed before its rename
    if folder.is_dir():
        for p in folder.glob(".*.tmp"):
            try:
                p.unlink()
            except OSError:
                pass


def _store(spec: RunSpec, out: RunOutput, *, out_dir: Path) -> None:
    folder = run_dir(out_dir, test=spec.test, controller=spec.controller, seed=spec.seed)
    folder.mkdir(parents=True, exist_ok=True)
    err = folder / "error.json"
    if out.metrics is None:
        atomic_write_json(err, {"test": spec.test, "controller": spec.controller, "seed": spec.seed,
                                "study_key": spec.key, "error": out.error})
        return
    for name, data in out.files.items():
        atomic_write(folder / name, lambda fh, d=data: fh.write(d))
    atomic_write_json(folder / "metrics.json", out.metrics)  # last: marks the run finished
    if err.exists():
        err.unlink()


def _failure(spec: RunSpec, error: str) -> dict[str, Any]:
    lines = [ln for ln in error.strip().splitlines() if ln.strip()]
    return {"test": spec.test, "controller": spec.controller, "seed": spec.seed,
            "error": lines[-1] if lines else "unknown error", "traceback": error}


def _order(specs: list[RunSpec]) -> list[int]:
    # the slow runs first (learning controllers), so the last runs to finish are short ones
    slow = {"c3d": 0, "c3d-nominal": 1}
    return sorted(range(len(specs)), key=lambda i: (slow.get(specs[i].controller, 2), i))


def run_study(
    config: StudyConfig,
    *,
    out_dir: str | Path,
    executor: Executor | None = None,
    progress: bool = True,
    report: bool = True,
    prepare: bool = True,
) -> StudyOutcome:
    """Run (or resume) a study and write its results, report and figures.

    Parameters
    ----------
    config : StudyConfig
    out_dir : path
        Output folder (created; an existing one is resumed).
    executor : Executor, optional
        Where runs execute; default :class:`~c3d_asv.experiments.executors.SerialExecutor`.
    progress : bool
        Show a progress bar on stderr.
    report : bool
        Write ``results.json``, ``report.md`` and the figures afterwards.
    prepare : bool
        Before fanning out, let the controller factory's module build what its controllers
        share (``prepare(controllers, *, scenarios, quick)`` if it defines one, e.g. the nominal
        Koopman model, trained once and cached), so that workers load it instead of each
        training it.

    Returns
    -------
    StudyOutcome
    """
    from tqdm import tqdm

    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scenarios = load_tests(config.tests)
    specs = plan_runs(config, scenarios=scenarios)
    skipped = _unavailable_pairs(config, scenarios=scenarios)
    if skipped and all((s.test, s.controller) in skipped for s in specs):
        (test, ctrl), why = next(iter(skipped.items()))
        raise C3DInputError(f"study: no run can be made: {ctrl} on {test}: {why}")
    not_run = [{"test": t, "controller": c, "seeds": list(config.seeds), "reason": why}
               for (t, c), why in skipped.items()]
    finished: dict[int, dict[str, Any]] = {}
    todo: list[int] = []
    for i, spec in enumerate(specs):
        if (spec.test, spec.controller) in skipped:
            continue
        folder = run_dir(out, test=spec.test, controller=spec.controller, seed=spec.seed)
        _clean_stale(folder)
        done = load_finished(folder / "metrics.json", key=spec.key)
        if done is not None and spec.artefacts and not (folder / "log.csv").is_file():
            done = None  # asked for its log and figure now: run it again
        if done is not None:
            finished[i] = done
        else:
            todo.append(i)
    reused = len(finished)
    failures: dict[int, dict[str, Any]] = {}
    t_runs = time.perf_counter()
    if todo:
        if prepare:
            _prepare(config, scenarios=scenarios, controllers=sorted({specs[i].controller for i in todo}))
        ordered = [todo[j] for j in _order([specs[i] for i in todo])]
        items = [specs[i] for i in ordered]
        executor = executor if executor is not None else SerialExecutor()
        bar = tqdm(total=len(items), desc="runs", unit="run", file=sys.stderr, disable=not progress,
                   dynamic_ncols=True, initial=0)
        if reused:
            bar.write(f"resuming: {reused} of {len(specs)} runs already finished in {out}", file=sys.stderr)
        try:
            with executor as ex:
                for j, outcome in ex.map_unordered(execute_run, items):
                    i = ordered[j]
                    spec = specs[i]
                    if isinstance(outcome, BaseException):
                        err = "".join(traceback.format_exception(outcome))
                        failures[i] = _failure(spec, f"worker failed: {err}")
                    else:
                        _store(spec, outcome, out_dir=out)
                        if outcome.metrics is None:
                            failures[i] = _failure(spec, outcome.error or "unknown error")
                        else:
                            finished[i] = outcome.metrics
                    bar.update(1)
                    bar.set_postfix(failed=len(failures), refresh=False)
        finally:
            bar.close()
    wall = time.perf_counter() - t_runs
    outcome = StudyOutcome(
        out_dir=out,
        runs=[finished[i] for i in sorted(finished)],
        failures=[failures[i] for i in sorted(failures)],
        computed=len(finished) - reused,
        reused=reused,
        wall_s=wall,
        not_run=not_run,
    )
    if report:
        from c3d_asv.experiments.figures import make_figures
        from c3d_asv.experiments.report import build_results, refresh_assessment, write_report

        workers = getattr(executor, "workers", 1) if executor is not None else 1
        results = build_results(config, outcome, scenarios=scenarios, workers=workers)
        figs = make_figures(config, results=results, out_dir=out, scenarios=scenarios)
        outcome.figures = figs.written
        outcome.figure_problems = figs.problems
        outcome.total_wall_s = time.perf_counter() - t_start
        results["timing"]["total_wall_s"] = outcome.total_wall_s
        results["figures"] = [p.relative_to(out).as_posix() for p in figs.written]
        results["figure_problems"] = list(figs.problems)
        refresh_assessment(results)
        outcome.results = atomic_write_json(out / "results.json", results)
        outcome.report = write_report(results, path=out / "report.md", figures=figs)
    outcome.total_wall_s = time.perf_counter() - t_start
    return outcome


def _unavailable_pairs(config: StudyConfig, *, scenarios: Sequence[Scenario]) -> dict[tuple[str, str], str]:
    """``{(test, controller): reason}`` for the pairs a factory module's ``unavailable`` hook
    declares it cannot run (a module without the hook can run everything)."""
    out: dict[tuple[str, str], str] = {}
    for ctrl in config.controllers:
        hook = getattr(_factory_module(config.factory_of(ctrl)), "unavailable", None)
        if hook is None:
            continue
        for sc in scenarios:
            try:
                why = hook(ctrl, scenario=sc)
            except Exception as exc:  # noqa: BLE001 - the user's code: its failure is reported in one line
                module = config.factory_of(ctrl).partition(":")[0]
                raise C3DInputError(f"study: {module}.unavailable({ctrl!r}, scenario={sc.name!r}) raised "
                                    f"{type(exc).__name__}: {exc}") from None
            if why:
                out[(sc.name, ctrl)] = str(why)
    return out


def unavailable(controller: str, *, scenario: Scenario) -> str | None:
    """Why the project's ``controller`` cannot run ``scenario`` at all, or None.

    The study's hook (a factory module may define its own): such a pair is listed in the
    report as not run, with this reason, instead of failing every seed. Only the oracle has
    such a case: it needs the plant's true parameters, which a plant of the user's own
    (``[vessel] plant``) need not expose (:func:`c3d_asv.control.oracle.oracle_unavailable`).
    A plant that cannot be built is not judged here: its runs fail and report why.
    """
    if controller != "oracle" or scenario.params is not None:
        return None
    from c3d_asv.control.oracle import oracle_unavailable

    try:
        plant = scenario.make_plant(changes=False, faults=False)
    except Exception:  # noqa: BLE001 - the runs themselves report a plant that cannot be built
        return None
    return oracle_unavailable(plant)


def _prepare(config: StudyConfig, *, scenarios: Sequence[Scenario], controllers: Sequence[str]) -> None:
    by_module: dict[str, list[str]] = {}   # each factory module's controllers
    for ctrl in controllers:
        by_module.setdefault(config.factory_of(ctrl).partition(":")[0], []).append(ctrl)
    for ctrls in by_module.values():
        hook = getattr(_factory_module(config.factory_of(ctrls[0])), "prepare", None)
        if hook is not None:
            hook(tuple(ctrls), scenarios=tuple(scenarios), quick=config.quick)


def prepare(controllers: Sequence[str], *, scenarios: Sequence[Scenario], quick: bool = False) -> None:
    """Build what the project's controllers share, once, before a study fans out.

    For each distinct nominal vessel (and control and physics periods) among ``scenarios``,
    building a ``c3d`` controller trains the nominal deep Koopman model and calibrates the
    detector, both cached on disk by the control layer; the workers then load them instead
    of each training its own.
    """
    del quick
    learning = [c for c in ("c3d", "c3d-nominal") if c in controllers]
    if not learning:
        return
    seen = set()
    for sc in scenarios:
        # calibration depends on all of them; a plant of the user's own is learnt from itself
        key = (repr(sc.params), sc.plant_path, repr(sc.plant_kwargs), sc.control_dt, sc.physics_dt, repr(sc.controller))
        if key in seen:
            continue
        seen.add(key)
        plant = sc.make_plant(changes=False, faults=False)
        controller = build_controller(learning[0], scenario=sc, plant=plant, seed=0)
        close = getattr(controller, "close", None)
        if close is not None:
            close()
