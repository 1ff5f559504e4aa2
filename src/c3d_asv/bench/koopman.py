"""Deep Koopman learning: ``c3d bench koopman --json``.

Set-up (all on the nominal WAM-V 16 of the built-in ``nominal`` scenario, its light wind and
the paper's sensor noise, changes and faults left out):

- training data: 120 s of 10 Hz random-walk excitation (default :class:`RandomWalkParams`);
- held-out data: another 300 s (``--quick``: 120 s) random walk with a different seed;
- each model is fitted on the same training data: the DKR with default :class:`DKRParams`
  (which include the affine term ``d``), the standard DMDc and EDMDc (no ``d``), and, for a
  like-for-like reading, the DKR without ``d`` (``dkr_linear``, eq. (3) exactly) and DMDc /
  EDMDc with ``d`` (``dmdc_affine``, ``edmdc_affine``); EDMDc's polynomial degree (2 or 3) is
  chosen on the last 20 % of the training data, never on the held-out set;
- headline keys (``rmse_10s.dkr``, ``train_wall_s``, ``retrain_wall_s``, ``lift_us``) describe
  the DKR that C3D deploys, ``dkr_monotone_delay`` below; the paper's eq. (3) with default
  :class:`DKRParams` is ``rmse_10s.dkr_eq3`` and ``dkr_eq3_*``;
- ``rmse_10s``: normalised 100-step open-loop RMSE on the held-out data
  (:func:`~c3d_asv.koopman.metrics.prediction_rmse`), averaged over three training seeds
  (``--quick``: one);
- ``train_wall_s``: wall time of ``DeepKoopman.fit`` on the 120 s (one torch thread), median;
- ``retrain_wall_s``: wall time of ``retrain`` (warm start) on 60 s of data recorded after the
  ``motor`` scenario's change (right motor efficiency 0.8), median;
- ``lift_us``: ``FastKoopman.lift`` of one velocity, per call, microseconds: the best of 7
  timing runs (the usual estimate of the intrinsic cost on a shared machine; the median is
  reported as ``lift_us_median``);
- ``relearning``: for the changed scenarios ``motor``, ``motor_rudder`` and
  ``motor_rudder_load``, ``rmse_10s`` on the changed vessel of the nominal model and of the
  model adapted from 15 s and 60 s of random walk after the change, by the closed-form refit
  (C3D's default) and by warm-start retraining (the paper's), with wall times;
- ``floor_10s``: the error floor of *any* model linear in the inputs
  (:func:`~c3d_asv.koopman.metrics.linear_input_floor`, fitted on 3000 s of data), for
  reading the goal "dkr 30 % below the better baseline" against what eq. (3) allows.

Extensions of eq. (3) (:mod:`c3d_asv.koopman.dkr`), each with the other defaults unchanged:

- ``dkr_monotone``: the learned monotone input map (Hammerstein form, ``B h(a)``);
- ``dkr_delay``: linear inputs, the last ``k`` commands in the lifted state, ``k`` the
  vessel's input delay in control periods (``round(input_delay_s / control_dt)``);
- ``dkr_monotone_delay``: both; ``dkr_monotone_delay_nolift``: the same without learned
  features (``n_lift = 0``: the state, the map and the shift register only), which shows
  what the neural lifting adds;
- like-for-like closed-form baselines with the same affine term and shift register:
  ``dmdc_affine_delay``, ``edmdc_affine_delay``;
- for ``dkr_monotone_delay``: ``hammerstein`` holds its training wall and CPU time (the CPU
  time is the better reading on a shared machine), warm retraining time,
  ``lift_with_history`` time, and ``map_vs_thrust_curve``: the largest difference between
  the learned ``h`` and the simulator's thrust curve normalised the same way (``h(0) = 0``,
  ``h(1) - h(-1) = 2``), a check that the map learned the physics, not used in training.
"""

from __future__ import annotations

import statistics
import time
import timeit
from dataclasses import replace

import numpy as np
import torch

from c3d_asv.control.supervisor import delay_periods
from c3d_asv.excitation import RandomWalk
from c3d_asv.experiments.scenario import load_scenario
from c3d_asv.koopman import DeepKoopman, DKRParams, DMDc, EDMDc, EDMDcParams, collect, prediction_rmse
from c3d_asv.koopman.metrics import linear_input_floor

__all__ = ["run"]

_HORIZONS = (1, 10, 50, 100)


def _record(scenario_name: str, *, seconds: float, seed: int, changes: bool = False):
    sc = load_scenario(scenario_name)
    plant = sc.make_plant(changes=changes, faults=False)
    n = int(round(seconds / plant.control_dt))
    cmds = RandomWalk().generate(n_steps=n, control_dt=plant.control_dt, seed=seed)
    return collect(plant, cmds, seed=seed, initial_pose=sc.initial_pose)


def _edmdc_selected(train, *, affine: bool = False, delay: int = 0) -> EDMDc:
    fit_part, val_part = train.split(fraction=0.8)
    scores = {}
    for degree in (2, 3):
        params = EDMDcParams(degree=degree, affine=affine, input_delay_steps=delay)
        try:
            scores[degree] = prediction_rmse(EDMDc(params).fit(fit_part), val_part, horizons=(50,))[50]
        except (ValueError, np.linalg.LinAlgError):
            continue
    degree = min(scores, key=scores.get) if scores else 2
    return EDMDc(EDMDcParams(degree=degree, affine=affine, input_delay_steps=delay)).fit(train)


def _changed_data(seconds: float, seed: int, scenario: str = "motor"):
    sc = load_scenario(scenario)
    plant = sc.make_plant(changes=True, faults=False)
    t_change = max(sc.change_times_s, default=0.0)
    n_pre = int(round((t_change + 1.0) / plant.control_dt))
    n = n_pre + int(round(seconds / plant.control_dt))
    cmds = RandomWalk().generate(n_steps=n, control_dt=plant.control_dt, seed=seed)
    data = collect(plant, cmds, seed=seed, initial_pose=sc.initial_pose)
    return data.subset(data.t >= t_change + 1.0)


def _relearning(model: DeepKoopman, nominal_train, *, quick: bool) -> dict:
    """Prediction error on a changed vessel after relearning from a little of its data.

    For each built-in changed scenario (``motor``, ``motor_rudder``, ``motor_rudder_load``):
    random-walk data recorded after the change (``seconds`` of it, seed 77) adapt the deployed
    nominal DKR by the closed-form refit (``DeepKoopman.refit``, nominal training data as a
    prior of weight 0.3, the supervisor's default) or by warm-start retraining
    (``DeepKoopman.retrain``, the paper's); ``rmse_10s`` on 120 s of other data of the changed
    vessel (seed 78), with the unadapted nominal model as the reference, and the wall time.
    """
    out: dict = {}
    for name in ("motor", "motor_rudder", "motor_rudder_load"):
        test = _changed_data(120.0, seed=78, scenario=name)
        row = {"nominal": round(prediction_rmse(model, test, horizons=(100,))[100], 4)}
        for seconds in ((15.0,) if quick else (15.0, 60.0)):
            data = _changed_data(seconds, seed=77, scenario=name)
            t0 = time.perf_counter()
            refit = model.refit(data, prior=nominal_train, prior_weight=0.3)
            wall_refit = time.perf_counter() - t0
            t0 = time.perf_counter()
            retrained = model.retrain(data)
            wall_retrain = time.perf_counter() - t0
            key = f"{seconds:g}s"
            row[f"refit_{key}"] = round(prediction_rmse(refit, test, horizons=(100,))[100], 4)
            row[f"retrain_{key}"] = round(prediction_rmse(retrained, test, horizons=(100,))[100], 4)
            row[f"refit_{key}_wall_s"] = round(wall_refit, 4)
            row[f"retrain_{key}_wall_s"] = round(wall_retrain, 3)
        out[name] = row
    return out


def run(*, quick: bool = False) -> dict:
    """Measure and return the benchmark dictionary (see the module docstring)."""
    old_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run(quick=quick)
    finally:
        torch.set_num_threads(old_threads)


def _timed_fit(params: DKRParams, train) -> tuple[DeepKoopman, float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    model = DeepKoopman(params).fit(train)
    return model, time.perf_counter() - t0, time.process_time() - c0


def _map_vs_curve(model: DeepKoopman, vessel) -> float:
    """Largest |h(a) - T(a) / T_half| over both thrusters, T normalised like h."""
    a = np.linspace(-1.0, 1.0, 401)
    thrust = np.asarray(vessel.curve.thrust(a), dtype=float)
    t0 = float(np.asarray(vessel.curve.thrust(0.0)))
    ref = 2.0 * (thrust - t0) / (thrust[-1] - thrust[0])
    h = model.input_map(np.stack([a, a], axis=1))
    return float(np.max(np.abs(h - ref[:, None])))


def _run(*, quick: bool) -> dict:
    seeds = (1,) if quick else (1, 3, 5)
    test = _record("nominal", seconds=120.0 if quick else 300.0, seed=1001)
    nominal = load_scenario("nominal")
    vessel = nominal.params
    delay = delay_periods(vessel=vessel, control_dt=nominal.make_plant(changes=False, faults=False).control_dt)
    names = ("dkr", "dmdc", "edmdc", "dkr_linear", "dmdc_affine", "edmdc_affine", "dkr_monotone", "dkr_delay",
             "dkr_monotone_delay", "dkr_monotone_delay_nolift", "dmdc_affine_delay", "edmdc_affine_delay")
    ham_params = DKRParams(input_map="monotone", input_delay_steps=delay)
    results: dict[str, list[dict[int, float]]] = {name: [] for name in names}
    train_walls, models = [], []
    ham_walls, ham_cpus, ham_models, map_err = [], [], [], []
    edmdc_degrees = []
    for seed in seeds:
        train = _record("nominal", seconds=120.0, seed=seed)
        dkr, wall, _ = _timed_fit(DKRParams(), train)
        train_walls.append(wall)
        models.append(dkr)
        ham, wall, cpu = _timed_fit(ham_params, train)
        ham_walls.append(wall)
        ham_cpus.append(cpu)
        ham_models.append(ham)
        map_err.append(_map_vs_curve(ham, vessel))
        edmdc = _edmdc_selected(train)
        edmdc_degrees.append(edmdc.params.degree)
        fitted = {
            "dkr": dkr, "dmdc": DMDc().fit(train), "edmdc": edmdc,
            "dkr_linear": DeepKoopman(DKRParams(affine=False)).fit(train),
            "dmdc_affine": DMDc(affine=True).fit(train), "edmdc_affine": _edmdc_selected(train, affine=True),
            "dkr_monotone": DeepKoopman(DKRParams(input_map="monotone")).fit(train),
            "dkr_delay": DeepKoopman(DKRParams(input_delay_steps=delay)).fit(train),
            "dkr_monotone_delay": ham,
            "dkr_monotone_delay_nolift": DeepKoopman(replace(ham_params, n_lift=0)).fit(train),
            "dmdc_affine_delay": DMDc(affine=True, input_delay_steps=delay).fit(train),
            "edmdc_affine_delay": _edmdc_selected(train, affine=True, delay=delay),
        }
        for name, model in fitted.items():
            results[name].append(prediction_rmse(model, test, horizons=_HORIZONS))

    retrain_data = _changed_data(60.0, seed=77)
    retrain_walls, ham_retrain_walls = [], []
    for model in models[: 1 if quick else 3]:
        t0 = time.perf_counter()
        model.retrain(retrain_data)
        retrain_walls.append(time.perf_counter() - t0)
    for model in ham_models[: 1 if quick else 3]:
        t0 = time.perf_counter()
        model.retrain(retrain_data)
        ham_retrain_walls.append(time.perf_counter() - t0)

    relearning = _relearning(ham_models[0], train, quick=quick)

    fast = models[0].to_fast()
    nu = test.nu[len(test) // 2].copy()
    fast.lift(nu)
    number = 2000 if quick else 20000
    lift_runs = [t / number * 1e6 for t in timeit.repeat(lambda: fast.lift(nu), number=number, repeat=7)]
    step_runs = [t / number * 1e6 for t in
                 timeit.repeat(lambda: fast.step(fast.lift(nu), np.zeros(2)), number=number, repeat=7)]
    lift_us, step_us = min(lift_runs), min(step_runs)
    ham_fast = ham_models[0].to_fast()
    past = test.a[len(test) // 2 - delay:len(test) // 2].copy()
    ham_fast.lift_with_history(nu, past)
    hist_runs = [t / number * 1e6 for t in
                 timeit.repeat(lambda: ham_fast.lift_with_history(nu, past), number=number, repeat=7)]
    inv_w = ham_fast.input_map(np.array([0.3, -0.2]))
    inv_runs = [t / number * 1e6 for t in
                timeit.repeat(lambda: ham_fast.input_inverse(inv_w), number=number, repeat=7)]

    mean = {name: {h: float(np.mean([r[h] for r in runs])) for h in _HORIZONS} for name, runs in results.items()}
    all_10s = {name: round(v[100], 4) for name, v in mean.items()}
    rmse_10s = {name: all_10s[name] for name in ("dkr", "dmdc", "edmdc")}
    best_baseline = min(rmse_10s["dmdc"], rmse_10s["edmdc"])
    improvement = 1.0 - rmse_10s["dkr"] / best_baseline
    improvement_affine = 1.0 - all_10s["dkr"] / min(all_10s["dmdc_affine"], all_10s["edmdc_affine"])
    improvement_linear = 1.0 - all_10s["dkr_linear"] / best_baseline
    ham_10s = all_10s["dkr_monotone_delay"]
    improvement_ham = 1.0 - ham_10s / best_baseline
    improvement_ham_like = 1.0 - ham_10s / min(all_10s["dmdc_affine_delay"], all_10s["edmdc_affine_delay"])

    floor_train = _record("nominal", seconds=600.0 if quick else 3000.0, seed=4242)
    floor = linear_input_floor(floor_train, test, horizon=100)

    # The headline reports the DKR that C3D deploys (learned monotone input map and the
    # input-delay shift register, the supervisor's nominal settings); the paper's eq. (3) with
    # default DKRParams stays beside it as ``dkr_eq3``.
    out = {
        "train_wall_s": round(statistics.median(ham_walls), 3),
        "retrain_wall_s": round(statistics.median(ham_retrain_walls), 3),
        "lift_us": round(min(hist_runs), 2),
        "rmse_10s": {"dkr": ham_10s, "dmdc": rmse_10s["dmdc"], "edmdc": rmse_10s["edmdc"],
                     "dkr_eq3": rmse_10s["dkr"]},
        "dkr_eq3_train_wall_s": round(statistics.median(train_walls), 3),
        "dkr_eq3_retrain_wall_s": round(statistics.median(retrain_walls), 3),
        "dkr_eq3_lift_us": round(lift_us, 2),
        "lift_us_median": round(statistics.median(lift_runs), 2),
        "lift_and_step_us": round(step_us, 2),
        "rmse": {name: {str(h): round(v, 4) for h, v in hs.items()} for name, hs in mean.items()},
        "rmse_10s_per_seed": {name: [round(r[100], 4) for r in runs] for name, runs in results.items()},
        "rmse_10s_all": all_10s,
        "dkr_improvement_10s": round(improvement, 4),
        "dkr_improvement_10s_vs_affine_baselines": round(improvement_affine, 4),
        "dkr_linear_improvement_10s": round(improvement_linear, 4),
        "floor_10s": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in floor.items()},
        "hammerstein": {
            "params": {"input_map": "monotone", "input_delay_steps": delay},
            "rmse_10s": ham_10s,
            "improvement_10s_vs_best_baseline": round(improvement_ham, 4),
            "improvement_10s_vs_affine_delay_baselines": round(improvement_ham_like, 4),
            "train_wall_s": round(statistics.median(ham_walls), 3),
            "train_cpu_s": round(statistics.median(ham_cpus), 3),
            "retrain_wall_s": round(statistics.median(ham_retrain_walls), 3),
            "lift_with_history_us": round(min(hist_runs), 2),
            "input_inverse_us": round(min(inv_runs), 2),
            "map_vs_thrust_curve": [round(v, 4) for v in map_err],
            "input_bounds": [np.round(b, 4).tolist() for b in ham_models[0].input_bounds],
            "epochs": [len(m.history.train_loss) for m in ham_models],
            "best_epoch": [m.history.best_epoch for m in ham_models],
            "r": ham_models[0].r,
        },
        "relearning": relearning,
        "input_delay_steps": delay,
        "edmdc_degree": edmdc_degrees,
        "dkr_epochs": [len(m.history.train_loss) for m in models],
        "dkr_best_epoch": [m.history.best_epoch for m in models],
        "r": models[0].r,
        "train_s": 120.0,
        "test_s": 120.0 if quick else 300.0,
        "seeds": list(seeds),
        "goals": {
            "dkr_30pct_below_best_baseline": bool(improvement_ham >= 0.30),
            "train_wall_le_5s": bool(statistics.median(ham_walls) <= 5.0),
            "retrain_wall_le_2s": bool(statistics.median(ham_retrain_walls) <= 2.0),
            "lift_le_10us": bool(min(hist_runs) <= 10.0),
            "dkr_eq3_30pct_below_best_baseline": bool(improvement >= 0.30),
            "hammerstein_30pct_below_best_baseline": bool(improvement_ham >= 0.30),
            "hammerstein_train_le_5s": bool(statistics.median(ham_walls) <= 5.0),
            "hammerstein_retrain_le_2s": bool(statistics.median(ham_retrain_walls) <= 2.0),
            "hammerstein_lift_le_10us": bool(min(hist_runs) <= 10.0),
        },
    }
    return out
