"""Change point detection: ``c3d bench detection --json``.

What is measured (all streams from the simulator with the ``nominal`` scenario's vessel,
light breeze and the paper's sensor noise; changes of the ``motor_rudder_load`` scenario,
one at a time):

1. **Data.** Random-walk excitation. Seed sets are disjoint: *prime* (10 x 200 s of nominal
   excitation, the analogue of the data the nominal model is trained on; they prime the
   residual test's reference model), *calibrate* (10 x 200 s nominal, for thresholds and
   the baselines' tuning), *evaluation nominal* (20 x 200 s = 1.1 h) and *evaluation
   changes* (20 seeds per change; each stream 30 s, the change at 10 s, so a detector
   that has not fired 20 s after the change has missed it).
2. **Ours** (default :class:`~c3d_asv.detection.DetectorParams`: residual test + tracking
   test): input delay and scales from the prime data, thresholds from
   :func:`~c3d_asv.detection.calibrate` for 0.1 false alarms per hour.
   ``delays_s`` are medians over the evaluation seeds; ``false_alarms_per_hour`` counts
   alarms on the evaluation nominal streams.
3. **The paper's rule as written** (window test, :math:`\\rho_k \\ge 2`, OR the tracking
   test) and the **window test with a calibrated CUSUM** on its log-ratio (the paper's
   statistic with our false-alarm control), same data.
4. **Baselines**: river's ADWIN, PageHinkley and KSWIN on the standardised one-step
   residual of the same reference model, each tuned on the *calibrate* seeds for the same
   false-alarm target; also on the observer innovations.
5. **Ours with the known thrust curve** as the residual test's input features
   (``input_map``; the vessel's GLF curve is in its parameters), 8 input lags: what a better
   reference model buys (its Python ``input_map`` makes it slower per update).
6. **Reference**: the delay at which a matched filter that knows the nominal and the changed
   vessel reaches SNR 5 (:func:`~c3d_asv.detection.evaluation.matched_filter_delay`).
7. **Station keeping**: the same changes, 10 s into a run in which a cascade on the nominal
   true model drives the vessel to the scenario's goal (about 15 m away) and keeps station
   there (its tracking error goes to the tracking test); thresholds recalibrated on
   station-keeping nominal runs of the calibrate seeds, reference primed on the prime data.
8. ``update_us``: mean wall time of one ``CompositeDetector.update`` (Python call included)
   over a 200-s nominal stream, each 500-update chunk timed 20 times from the same state and
   its fastest pass kept (percentiles in ``ours.update_us_timing``;
   the mean over every evaluation stream, with whatever else ran on the machine, is
   ``ours.update_us_all_evaluation_streams``).

``quick=True`` uses fewer and shorter streams (numbers are then indicative only).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time

import numpy as np

from c3d_asv.detection import CompositeDetector, DetectorParams
from c3d_asv.detection.baselines import BASELINES, RiverBaseline, residual_source, tune_baseline
from c3d_asv.detection.calibration import calibration_report
from c3d_asv.detection.evaluation import (
    CHANGE_KINDS,
    evaluate,
    excited_stream,
    matched_filter_delay,
    station_keeping_stream,
)

__all__ = ["run", "SEEDS"]

TARGET_PER_HOUR = 0.1
CHANGE_TIME_S = 10.0
CHANGE_STREAM_S = 30.0

#: Disjoint seed sets (documented in the module docstring).
SEEDS = {
    "prime": range(1000, 1010),
    "calibrate": range(1010, 1020),
    "eval_nominal": range(0, 20),
    "eval_changes": range(100, 120),
}


def _timing(det, stream, *, repeats: int = 20, chunk: int = 500) -> dict:
    """Wall time of ``update`` on a copy of ``det`` over one stream, microseconds.

    The stream is cut into chunks of ``chunk`` updates; each chunk is timed ``repeats``
    times from the same starting state (a copy), and the smallest mean per update is kept
    (as ``timeit`` does: on a machine shared with other work, interference only adds time).
    ``mean`` is the average of those per-chunk minima over the whole stream; ``p50``,
    ``p99`` and ``max`` are per-update percentiles of the fastest pass of each chunk.
    """
    nu, a, e = stream.nu, stream.a, stream.tracking_error
    clock = time.perf_counter_ns
    state = copy.deepcopy(det)
    means = []
    kept = []
    for start in range(0, a.shape[0], chunk):
        stop = min(start + chunk, a.shape[0])
        best = None
        for _ in range(repeats):
            d = copy.deepcopy(state)
            samples = np.empty(stop - start)
            for i, k in enumerate(range(start, stop)):
                t0 = clock()
                d.update(nu[k], a[k], nu[k + 1], float(e[k]))
                samples[i] = clock() - t0
            if best is None or samples.mean() < best.mean():
                best, best_state = samples, d
        state = best_state
        means.append(best.mean() * (stop - start))
        kept.append(best)
    arr = np.concatenate(kept) / 1000.0
    return {"mean": round(float(np.sum(means) / a.shape[0] / 1000.0), 3),
            "p50": round(float(np.median(arr)), 3), "p99": round(float(np.quantile(arr, 0.99)), 3),
            "max": round(float(arr.max()), 3), "repeats": repeats, "updates": int(a.shape[0])}


def prime_plant_curve():
    """The thrust curve of the scenario's vessel (for the known-curve variant)."""
    from c3d_asv.experiments.scenario import load_scenario

    return load_scenario("nominal").params.curve


def _summary(s) -> dict:
    d = s.to_dict()
    return {"delays_s": d["delays_s"], "false_alarms_per_hour": d["false_alarms_per_hour"],
            "false_alarms": d["false_alarms"], "nominal_hours": d["nominal_hours"],
            "missed": d["missed"], "early_alarms": d["early_alarms"], "delays_all_s": d["delays_all_s"]}


def run(*, quick: bool = False) -> dict:
    """Run the benchmark; returns the JSON-ready dict (see module docstring)."""
    t_start = time.perf_counter()
    n_prime, n_cal, n_nom, n_chg = (4, 4, 6, 6) if quick else (10, 10, 20, 20)
    long_s = 120.0 if quick else 200.0
    seeds = {k: list(v) for k, v in SEEDS.items()}
    prime = [excited_stream(seed=s, duration_s=long_s) for s in seeds["prime"][:n_prime]]
    cal = [excited_stream(seed=s, duration_s=long_s) for s in seeds["calibrate"][:n_cal]]
    nominal = [excited_stream(seed=s, duration_s=long_s) for s in seeds["eval_nominal"][:n_nom]]
    changes = [excited_stream(seed=s, duration_s=CHANGE_STREAM_S, kind=k, change_time_s=CHANGE_TIME_S)
               for k in CHANGE_KINDS for s in seeds["eval_changes"][:n_chg]]
    prime_pairs = [s.as_pair() for s in prime]

    # -- ours ------------------------------------------------------------------------------
    # per-channel thresholds, as the supervisor's calibration (DetectorCalibration.per_channel)
    rep = calibration_report([s.as_triple() for s in cal], TARGET_PER_HOUR, base=DetectorParams(),
                             delay_candidates=range(0, 9), prime_streams=[s.as_triple() for s in prime],
                             per_channel=True)
    params = rep.params
    ours = CompositeDetector(params)
    ours.prime(prime_pairs)
    res = evaluate(ours, change_streams=changes, nominal_streams=nominal)
    # -- ours with one threshold for all channels (the calibration before per-channel) -----
    one_params = calibration_report([s.as_triple() for s in cal], TARGET_PER_HOUR,
                                    base=dataclasses.replace(DetectorParams(),
                                                             input_delay_steps=params.input_delay_steps),
                                    prime_streams=[s.as_triple() for s in prime]).params
    ours_one = CompositeDetector(one_params)
    ours_one.prime(prime_pairs)
    res_one = evaluate(ours_one, change_streams=changes, nominal_streams=nominal)
    timing = _timing(ours, nominal[0])

    # -- ours with the vessel's known thrust curve as input features (an option) ----------
    curve = prime_plant_curve()
    t_max = float(curve.thrust(1.0))

    def thrust_features(a: np.ndarray) -> np.ndarray:
        return curve.thrust(a) / t_max

    curve_base = dataclasses.replace(DetectorParams(), input_map=thrust_features, residual_lags=8,
                                     input_delay_steps=params.input_delay_steps)
    rep_curve = calibration_report([s.as_triple() for s in cal], TARGET_PER_HOUR, base=curve_base,
                                   prime_streams=[s.as_triple() for s in prime])
    ours_curve = CompositeDetector(rep_curve.params)
    ours_curve.prime(prime_pairs)
    res_curve = evaluate(ours_curve, change_streams=changes, nominal_streams=nominal)

    # -- the paper's detector as written, and its statistic with a calibrated CUSUM ----------
    paper = CompositeDetector(DetectorParams.paper())
    res_paper = evaluate(paper, change_streams=changes, nominal_streams=nominal)
    theta_base = DetectorParams(tests=("theta",), rule="cusum", input_delay_steps=params.input_delay_steps,
                                state_scale=params.state_scale, input_scale=params.input_scale)
    rep_theta = calibration_report([s.as_triple() for s in cal], TARGET_PER_HOUR, base=theta_base,
                                   prime_streams=[s.as_triple() for s in prime])
    res_theta = evaluate(CompositeDetector(rep_theta.params), change_streams=changes, nominal_streams=nominal)

    # -- river baselines, tuned on the calibrate seeds ---------------------------------------
    baselines: dict = {}
    for residual in ("one_step",) if quick else ("one_step", "observer"):
        src = residual_source(params, residual=residual)
        src.prime(prime_pairs)
        for kind in BASELINES:
            value, trials = tune_baseline(kind, src, cal, target_per_hour=TARGET_PER_HOUR)
            template = RiverBaseline(kind=kind, value=value, residual=src)
            r = evaluate(template, change_streams=changes, nominal_streams=nominal)
            key = kind if residual == "one_step" else f"{kind}_observer"
            baselines[key] = {**_summary(r), "param": {"name": template.name, "value": value},
                              "update_us": r.update_us, "tuning": trials}

    # -- reference: matched filter that knows the change -------------------------------------
    oracle = {}
    for k in CHANGE_KINDS:
        ds = [matched_filter_delay(seed=s, kind=k, change_time_s=CHANGE_TIME_S, duration_s=CHANGE_STREAM_S)
              for s in seeds["eval_changes"][:n_chg]]
        oracle[k] = round(float(np.median(ds)), 3)

    # -- station keeping ---------------------------------------------------------------------
    sk_nominal_s = 100.0 if quick else 200.0
    sk_cal = [station_keeping_stream(seed=s, duration_s=sk_nominal_s) for s in seeds["calibrate"][:n_cal]]
    sk_nom = [station_keeping_stream(seed=s, duration_s=sk_nominal_s) for s in seeds["eval_nominal"][:n_nom]]
    sk_change_time = CHANGE_TIME_S
    sk_chg = [station_keeping_stream(seed=s, duration_s=CHANGE_STREAM_S, kind=k, change_time_s=sk_change_time)
              for k in CHANGE_KINDS for s in seeds["eval_changes"][:n_chg]]
    sk_base = dataclasses.replace(params, residual_h=DetectorParams().residual_h, c2=DetectorParams().c2)
    rep_sk = calibration_report([s.as_triple() for s in sk_cal], TARGET_PER_HOUR, base=sk_base,
                                prime_streams=[s.as_triple() for s in prime], set_scales=False, per_channel=True)
    ours_sk = CompositeDetector(rep_sk.params)
    ours_sk.prime(prime_pairs)
    res_sk = evaluate(ours_sk, change_streams=sk_chg, nominal_streams=sk_nom)

    out = {
        "delays_s": res.delays_s,
        "false_alarms_per_hour": res.false_alarms_per_hour,
        "nominal_hours": res.nominal_hours,
        "update_us": timing["mean"],
        "baselines": baselines,
        "ours": {**_summary(res), "update_us_timing": timing,
                 "update_us_all_evaluation_streams": res.update_us},
        "ours_one_threshold": {**_summary(res_one), "residual_h": one_params.residual_h,
                               "settings": "one residual threshold for every channel"},
        "ours_known_thrust_curve": {**_summary(res_curve), "update_us": res_curve.update_us,
                                    "residual_h": rep_curve.params.residual_h,
                                    "settings": "input_map = thrust curve / T_max, residual_lags = 8"},
        "paper_rule_as_written": {**_summary(res_paper), "settings": "window test rho >= 2 OR tracking"},
        "paper_statistic_calibrated_cusum": {**_summary(res_theta), "cusum_h": rep_theta.params.cusum_h},
        "matched_filter_reference_delays_s": oracle,
        "station_keeping": {**_summary(res_sk), "change_time_s": sk_change_time,
                            "residual_h": rep_sk.params.residual_h, "c2": rep_sk.params.c2},
        "paper_delays_s": {"motor_efficiency": 3.6, "rudder": 1.8, "load": 2.8},
        "goals": {"delay_median_s_max": 1.5, "false_alarms_per_hour": 0.0, "nominal_hours_min": 1.0,
                  "update_us_max": 20.0},
        "calibration": rep.to_dict(),
        "setup": {"target_per_hour": TARGET_PER_HOUR, "change_time_s": CHANGE_TIME_S,
                  "change_stream_s": CHANGE_STREAM_S, "nominal_stream_s": long_s,
                  "seeds": {k: [v[0], v[-1]] for k, v in seeds.items()},
                  "counts": {"prime": n_prime, "calibrate": n_cal, "eval_nominal": n_nom,
                             "eval_changes_per_kind": n_chg},
                  "quick": bool(quick)},
        "wall_s": None,
    }
    out["wall_s"] = round(time.perf_counter() - t_start, 1)
    return _json_safe(out)


def _json_safe(v):
    if isinstance(v, float):
        if math.isinf(v):
            return "inf"
        if math.isnan(v):
            return None
        return v
    if isinstance(v, dict):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, (np.floating, np.integer)):
        return _json_safe(v.item())
    return v
