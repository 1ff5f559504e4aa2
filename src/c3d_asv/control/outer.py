"""The switched Lyapunov outer loop of the cascade (paper section II.B.3, eqs. (outer1), (outer2)).

The outer loop turns the pose error into a reference surge speed and yaw rate
``(u_ref, r_ref)`` for the inner loop, using only the kinematics

.. math:: \\dot x = u\\cos\\psi - v\\sin\\psi,\\quad \\dot y = u\\sin\\psi + v\\cos\\psi,
          \\quad \\dot\\psi = r

(paper eq. (1) in this project's frames: world ENU, heading counter-clockwise from east,
body y to port). Far from the goal (:math:`d_g \\ge \\bar d_g`) it drives the distance and the
bearing error to zero (Lyapunov function :math:`V_1`); near the goal it drives the along-track
distance :math:`l` to the virtual line through the goal perpendicular to the heading, and the
heading error to the goal heading (:math:`V_2`).

Notation: :math:`e_x = x - x_g`, :math:`e_y = y - y_g`, :math:`d_g = \\sqrt{e_x^2 + e_y^2}`,
and the body-frame components of the offset from the goal

.. math:: a_u = e_x\\cos\\psi + e_y\\sin\\psi, \\qquad a_v = -e_x\\sin\\psi + e_y\\cos\\psi,

so that :math:`\\tfrac{d}{dt}\\tfrac12 d_g^2 = a_u u + a_v v`.

Corrections to the paper's formulas (all needed for :math:`\\dot V < 0` to hold; each is
checked by ``tests/test_outer.py``):

1. *Kinematics.* The paper's expansions of :math:`\\dot V_1` and :math:`\\dot V_2` are written
   with two different, mutually inconsistent rotation conventions (and, in the expansion of
   :math:`\\dot V_2`, with :math:`\\rho_u` and :math:`\\rho_v` swapped in two places and one sign
   flipped). Everything here is derived again from the kinematics above.
2. *Bearing* :math:`\\psi_c`. The paper defines :math:`\\psi_c = \\arctan((y - y_g)/(x - x_g))`,
   which points from the goal to the vessel, while the text calls it "the direction of the
   target position from the vehicle". Both make :math:`\\dot V_1 < 0` (with the former the
   vessel turns its stern to the goal and reverses onto it); the text's meaning is used,
   :math:`\\psi_c = \\operatorname{atan2}(y_g - y, x_g - x)`, so the vessel approaches bow first
   where its thrusters are strongest. The rate of the bearing is
   :math:`\\dot\\psi_c = \\rho_u u + \\rho_v v` with :math:`\\rho_u = -a_v/d_g^2`,
   :math:`\\rho_v = a_u/d_g^2` (either choice of :math:`\\psi_c`).
3. *Bearing rate in V1.* The paper's :math:`\\dot V_1` omits the :math:`-(\\psi - \\psi_c)\\dot\\psi_c`
   term (it differentiates :math:`\\psi_c` in :math:`V_2` but not in :math:`V_1`). With
   ``heading_feedforward=True`` (default) the law adds :math:`\\dot\\psi_c` to :math:`r_d` so that
   :math:`\\dot V_1 = -k_x d_g^2 - k_\\psi (\\psi - \\psi_c)^2` holds exactly; with ``False`` it is
   the paper's literal :math:`r_d = -k_\\psi(\\psi - \\psi_c)`.
4. *Along-track distance.* The paper's printed
   :math:`l = e_x\\cos(\\psi - \\psi_c) + e_y\\sin(\\psi - \\psi_c)` equals
   :math:`d_g\\cos(2\\psi_c - \\psi)`, not the distance to the virtual line it describes. The
   distance to that line is :math:`l = a_u = d_g\\cos(\\psi - \\psi_c')` with
   :math:`\\psi_c' = \\operatorname{atan2}(e_y, e_x)`, used here. Differentiating it with the
   paper's own polar route gives :math:`\\dot l = D u + N` with

   .. math:: D = \\tfrac{a_u}{d_g}\\cos(\\psi - \\psi_c') + d_g \\sin(\\psi - \\psi_c')\\rho_u,
   .. math:: N = v\\,[\\tfrac{a_v}{d_g}\\cos(\\psi - \\psi_c') + d_g\\sin(\\psi - \\psi_c')\\rho_v]
             - r\\, d_g\\sin(\\psi - \\psi_c'),

   which reduce identically to :math:`D = 1`, :math:`N = a_v r` (:func:`near_terms` evaluates
   the expanded form; the tests check the identity). The law uses the reduced form, so it has
   no singularity at :math:`d_g \\to 0`, and :math:`u_d = -k_x l - N/D = -k_x l - a_v r_d`.

Guards at singular points:

- V1 divides by :math:`a_u`, which vanishes when the goal is abeam. The division is
  regularised, :math:`1/a_u \\to a_u / (a_u^2 + (\\epsilon d_g)^2)` with
  ``epsilon = singular_eps``, so the surge demand fades to zero abeam (the vessel turns on the
  spot) instead of jumping between the speed limits. Outside the band
  :math:`|\\cos(\\psi - \\psi_c)| \\lesssim \\epsilon` the law is the paper's to within a relative
  :math:`\\epsilon^2 / \\cos^2(\\psi - \\psi_c)`.
- V1 needs the bearing, undefined at :math:`d_g = 0`; :func:`far_law` returns zero surge and the
  V2 heading law below ``d_eps`` (the switched loop never reaches this: it is in the near
  mode there).
- Terms that use the commanded rate or speed (the feedforward :math:`\\dot\\psi_c` in V1, the
  :math:`a_v r_d` term in V2) use the *saturated* value, the one the vessel is asked to follow;
  when no limit is active this is the exact law.

Speed limit while turning (additions to the saturation, on by default): in the far mode the
forward limit is :math:`u_{max}\\max(0, \\cos(\\psi - \\psi_c))^p` and at most
:math:`a_{lat}/|r_{ref}|`; in the near mode the yaw-rate limit is at most
:math:`a_{lat}/|u|`. The V1 law asks for :math:`u_d = k_x d_g^2/|a_u|`, which grows
without bound as the goal comes abeam; saturated at :math:`u_{max}` with a bounded yaw rate,
the vessel then circles the goal instead of turning toward it, and a hull with little sway
damping skids sideways in the turn (sway speed about :math:`m u r / Y_v`), which keeps it
circling (both observed on the simulator). Scaling the limit with the bearing error and the
yaw rate makes the vessel slow down and turn first; when it faces the goal the limit is
:math:`u_{max}` and the law is unchanged.

The switch has a hysteresis band: the loop enters the near mode when :math:`d_g < \\bar d_g`
and returns to the far mode only when :math:`d_g \\ge \\bar d_g + h`.

Near-field additions (``near_line``, ``lateral_*``, ``zigzag_*``; the paper's near law is
``near_line="heading"`` with ``lateral_gain=0`` and ``zigzag_lateral_m=inf``):

5. *Goal line* (``near_line="goal"``, default). The paper's virtual line is perpendicular to
   the *current* heading, so it turns with the vessel: :math:`\\dot l = u + a_v r`, and the
   law :math:`u_d = -k_x l - a_v r` drives the vessel ahead or astern at :math:`a_v r` while
   it turns (0.75 m/s for a 1.5 m lateral offset at 0.5 rad/s). A hull with little sway
   damping skids in such a turn, and with a thruster that pushes sideways (a bent rudder) the
   vessel leaves the near region, the far mode turns it toward the goal and it loops around
   it (observed on the simulator, also with the true model). The goal line is fixed: the
   line through the goal perpendicular to the goal heading, with the along-track distance
   :math:`l_g = e_x\\cos\\psi_g + e_y\\sin\\psi_g` and
   :math:`\\dot l_g = u\\cos(\\psi - \\psi_g) - v\\sin(\\psi - \\psi_g)`. The law

   .. math:: r_d = -k_\\psi\\,\\mathrm{wrap}(\\psi - \\psi_g), \\qquad
             u_d = -k_x\\, l_g \\cos(\\psi - \\psi_g)

   gives, for :math:`V_{2g} = \\tfrac12(l_g^2 + \\mathrm{wrap}(\\psi - \\psi_g)^2)` and
   exact tracking, :math:`\\dot V_{2g} = -k_x l_g^2\\cos^2(\\psi - \\psi_g)
   - k_\\psi\\,\\mathrm{wrap}(\\psi - \\psi_g)^2 - l_g v \\sin(\\psi - \\psi_g)`, negative
   for :math:`v = 0` away from the equilibrium (the first term vanishes only abeam, where the
   second does not), with no singular point: the surge demand fades while the heading error
   is large (turn first, then move) and the vessel does not chase a turning line. Like the
   paper's V2 it leaves the lateral offset to the goal uncorrected.
6. *Lateral line of sight* (``lateral_gain`` > 0, off by default): the near-mode heading
   reference becomes :math:`\\psi_g - \\sigma(u)\\,\\mathrm{sat}(k_{lat} e_{lat})`
   (:func:`near_heading_reference`), so that motion along the heading also closes the lateral
   offset :math:`e_{lat}`: :math:`\\dot e_{lat} = u\\sin(\\psi - \\psi_g) + v\\cos(\\psi - \\psi_g)`,
   which with :math:`\\psi = \\psi_{ref}` and v = 0 is :math:`-|u|\\sin\\mathrm{sat}(k_{lat}|e_{lat}|)
   \\operatorname{sign} e_{lat}` for :math:`|u| \\ge u_\\sigma`, so :math:`|e_{lat}|` does not grow.
7. *Zig-zag* (``zigzag_lateral_m`` finite, off by default; goal line only): when the lateral
   offset exceeds ``zigzag_lateral_m`` the goal line is moved ``zigzag_step_m`` ahead or
   astern of the goal, alternately each time the vessel gets within 80 % of it, until the
   offset is below half the threshold; with the line of sight each leg closes the offset by
   about :math:`2 b \\sin\\delta` (the paper's "parallel parking"). With the zig-zag enabled
   the line of sight acts only during the manoeuvre, so ordinary along-track corrections
   keep the goal heading. Verified on the kinematics (``tests/test_outer.py``).
8. *Braking on the approach* (``approach_decel`` finite, off by default): the far-mode
   forward limit is at most :math:`\\sqrt{2 a (d_g - 0.5)}`, so the vessel arrives slowly
   (it then skids less in the turn to the goal heading).
9. *Skid-aware approach speed* (``skid_gain`` > 0, default 1): the far-mode forward limit is
   at most :math:`\\max(u_{floor}, u_{max} - k_{skid}|v|)`. A thruster that pushes sideways
   (a bent rudder) makes the hull crab toward the goal at a sway speed of up to half the
   surge speed; the V1 law compensates the sway in the distance (:math:`-a_v v/a_u`) but the
   vessel then arrives fast and skidding and overshoots into a loop. With the measured sway
   in the limit it arrives slowly exactly when it skids; on a vessel that does not skid the
   limit is inactive (:math:`|v|` of a few cm/s). The limit acts only within
   ``skid_within_m`` (25 m) of the goal, the range of goal distances it was tuned on
   (:func:`~c3d_asv.control.tuning.tuning_case`, 8-25 m, so nothing changes there): farther
   out, a hull that drifts sideways in waves or wind (0.8 m/s under 8 cm waves on the
   WAM-V 16, whose sway damping is linear and small) was held at the floor speed while it
   drifted and could take minutes to reach a far goal or never reach it. Measured on far-goal
   problems (:func:`~c3d_asv.control.tuning.far_tuning_case`, seeds 3000-3047, goals 30-90 m
   away, breezes of 0-4 m/s, waves of 0-8 cm from about the wind direction, 400 s;
   ``benchmarks/far_goals.py``; mean distance m + mean heading rad over the paper's window,
   a problem never reached counted as 10 m and 180 deg): C3D nominal 2.50 -> 1.60
   and 2.31 -> 1.87 on the two halves (3 -> 0 problems never reached), the oracle 2.50 ->
   1.53 and C3D 2.48 -> 1.53 on the first half. A gain that fades as 25 m / d beyond 25 m
   instead of the cut-off gave 1.61 and 1.90.

10. *Approach along the goal line* (``approach_lookahead_m`` finite, default 3 m, with
    ``approach_direct_m`` = 8 m; :func:`approach_aim`): a vessel more than
    ``approach_direct_m`` behind the goal (along the goal heading) steers the far law to
    the point ``approach_lookahead_m`` ahead of its projection on the line through the
    goal along the goal heading (line-of-sight guidance), and only over the last
    ``approach_direct_m`` to the goal itself. It then arrives close to the goal heading and
    need not turn on the spot at the goal, where a hull with little sway damping (and a bent
    thruster that pushes sideways) skids out of the near region and loops round the goal.
    The V1 law and its :math:`\\dot V_1 < 0` hold with respect to the aim point; once
    within ``approach_direct_m`` the aim is the goal and the law is the one above. Tuned
    with C3D nominal on tuning problems (:mod:`c3d_asv.control.tuning`; mean distance m +
    mean heading rad over the paper's window): on seeds 1000-1015 nominal and changed
    (32 problems) 1.597 without it, 1.472 with (3 m, 5 m), 1.562 with (3 m, 8 m); on
    seeds 1016-1047 (64 problems) 2.072, 1.767 and 1.773; on seeds 1048-1079 1.804,
    1.680, 1.684 with (3 m, 6.5 m) and 1.708; lookahead 2 m / 4.5 m with 6.5 m: 1.698 /
    1.742; on seeds 1000-1047 (96 problems) 1.709 (6.5 m), 1.703 (8 m), 1.802 (10 m). Pooled
    over the 160 problems 6.5 m and 8 m are equal within the noise (1.699 and 1.705); the
    larger (the smaller change of the paper's law) is the default. The whole-run VRX score
    gets slightly worse on the tuning problems (3.37 -> 3.60 on seeds 1048-1079): the longer
    path arrives later. The PID baseline
    (:mod:`c3d_asv.control.pid`) steers to the same aim point (tuning objective 3.14 ->
    2.76 on seeds 1048-1079).

11. *Detour to the goal line* (``approach_detour_m`` finite, off by default;
    :func:`approach_aim`): a far mode that starts at least ``approach_direct_m`` from the goal
    and not behind it goes first to the point ``approach_detour_m`` abeam of the goal on its
    own side (if it is ahead of the goal), then to the goal line
    ``approach_direct_m + approach_lookahead_m`` behind the goal, and on as in addition 10.
    Without it such a vessel arrives facing away from the goal heading and turns on the spot
    at the goal, where the hull skids and is often left 1-1.5 m abeam of the goal (traced on
    tuning seed 1100: 1.4-1.6 m lateral offset for the last 90 s). Measured with 6 m (mean
    distance m + mean heading rad over the paper's window, nominal and changed tuning
    problems, 64 per seed set): C3D nominal 1.800 -> 1.610 (seeds 1100-1131), 1.891 -> 1.545
    (1200-1231), 1.678 -> 1.500 (1000-1031), the heading error about halved on the nominal
    problems (18 -> 9 deg); the PID baseline (``PIDParams.approach_detour_m``) 3.163 -> 2.006
    and 2.754 -> 1.863. But C3D itself gained little on the changed problems (1100-1131:
    1.700 m / 40.1 deg -> 1.719 / 40.5, 6 -> 15 false alarms; objective 1.840 -> 1.765 with
    the nominal ones), the whole-run VRX score got worse everywhere (3.46 -> 4.36: the longer
    path), and on the nine held-out scenario files (``benchmarks/held_out``, seeds 0-9;
    summed objective) C3D went from 13.99 to 15.04 (the 900 kg catamaran 1 -> 12 false
    alarms, ``long_transit`` 1.14 -> 1.52 m), C3D nominal 14.64 -> 14.69, the oracle 11.52 ->
    11.42, PID 15.01 -> 13.92. The built-in tests never start ahead of their goals and do not
    change. Hence off for every controller, so that all keep the same guidance.

12. *Upwind hold point* (``upwind_time_s`` > 0, default 30 s, with ``upwind_max_m`` = 0.75 m;
    :class:`DriftHold`). Holding the goal heading with two stern thrusters, the vessel cannot
    push sideways, so a beam wind, waves or a current make it drift abeam (about 4 cm/s in
    the built-in tests' 2 m/s breeze) until it leaves the near band and re-approaches; each
    approach ended where the drift started, so it drifted across the whole band again. The
    loop measures the drift while it holds station (the low-pass of the measured sway in the
    near mode, at the goal heading and not turning) and steers every later approach to the
    hold point the drift speed times ``upwind_time_s`` upwind of the goal (at most
    ``upwind_max_m``), abeam of it on the goal line's normal; the near and far modes and their
    switch then use that point, the along-track law is unchanged (the point moves abeam, not
    along the goal heading), and the point is kept while the near mode lasts. The drift
    then carries the vessel across the goal instead of away from it. Samples during the
    approach are not used: at speed and after the turn onto the goal line the sway is the
    hull's skid, not the drift at rest (measured: an estimate from the approach put the
    built-in nominal test's hold point downwind, C3D nominal 0.98 -> 1.38 m). Tuned with C3D
    nominal on tuning problems (nominal, changed and launch-changed, seeds 1000-1031, 96
    problems; objective mean distance m + mean heading rad over the paper's window / over the
    last 60 s of 150 s runs), summed over the three kinds: off 4.718 / 4.622; 15 s 4.628 /
    4.255; 30 s 4.581 / 4.145; 30 s with at most 1 m 4.594 / 4.203; 45 s, 1 m 4.599 / 4.271.
    Held out (seeds 1032-1095, 192 problems), paired differences with 30 s: nominal -0.067
    +- 0.026 / -0.252 +- 0.051, changed +0.010 +- 0.029 / -0.104 +- 0.076, launch-changed
    -0.060 +- 0.021 / -0.234 +- 0.045. In the study (seeds 0-9) the paper's window is about
    the same (C3D's summed objective 8.22 -> 8.35, the oracle's 7.54 -> 7.54; C3D nominal's
    ``nominal`` test 0.98 m / 2.2 deg -> 0.91 m / 7.2 deg: a re-approach inside the window
    turns the vessel) and the last 60 s are much better (C3D 13.75 -> 9.79, the oracle 12.99
    -> 9.12, VRX score 22.55 -> 20.95); on the eleven held-out files C3D 17.13 -> 17.16 over
    the paper's window, 20.14 -> 17.81 over the last 60 s, the oracle 15.39 -> 13.31.
    The supervisor's restart of the loops after an excitation keeps the drift estimate and the
    hold point (:meth:`LyapunovOuterLoop.restart`; a new run forgets them): with a reset there
    the hold point went back to the goal after every retrain. Measured (seeds 0-9): the study
    the same (one run's last window), the eleven held-out files C3D 13.02 -> 12.58 m summed
    (``start_on_goal_motor`` 1.10 -> 0.88, ``trim_and_motor`` 0.83 -> 0.70,
    ``port_thruster_bent`` 1.09 -> 0.98; ``three_changes_late`` 1.50 -> 1.60), false alarms 13
    both ways.
    The PID baseline has the same hold point (``PIDParams.upwind_time_s``) but keeps it off:
    on its tuning objective (the paper's window) it got worse with it, 6.93 -> 7.03 summed
    over the same 96 problems (last 60 s 5.32 -> 5.01).
    In the ``nominal`` test (seed 0) the re-approach inside the window was started by position
    noise: the measured distance (GPS noise 0.19 m per axis) reached ``d_bar + hysteresis``
    at 78.5 s while the true one was 1.64 m, the hold point moved upwind, and the far mode
    turned the vessel through 95 deg, where with the goal as hold point it was back in the
    near mode 1.6 s later and turned only after 96 s, outside the window. A low-pass on the
    distance that decides the near-to-far switch (time constant 0.25-2 s) was tried against
    it: on the tuning seeds above 4.581 / 4.145 ->
    4.476 / 4.198 (0.25 s), 4.493 / 4.345 (0.5 s), 4.521 / 4.458 (1 s), but on seeds
    1032-1095 4.367 / 4.271 -> 4.452 / 4.609 (0.25 s); not adopted. Nor was keeping the old
    hold point until the far mode has lasted 2, 4 or 8 s (so that a blip of noise does not
    move it): 4.638 / 4.411, 4.685 / 4.443, 4.751 / 4.630 on the tuning seeds. Nor a wider
    hysteresis band: ``hysteresis`` 0.75 m 4.472 / 4.186, with ``upwind_max_m`` 1 m 4.515 /
    4.079 on the tuning seeds, but 4.452 / 4.465 and 4.495 / 4.490 on seeds 1032-1095
    (4.367 / 4.271 with the defaults); 1 m 4.547 / 4.424 and ``d_bar`` 1.25 m with 0.75 m
    4.609 / 4.424 on the tuning seeds.

13. *A vessel driven ahead only* (``reverse_ratio_min``, default 0.08, with ``turn_speed``
    0.4 m/s). Motors that give no thrust astern (outboards or jets without reverse, a failed
    gearbox): the far mode's V1 law asks for full astern when the goal lies behind (its
    :math:`u_d = -k_x d\\cos e_c` is negative there), the LQR saturates both thrusters at -1,
    which gives no thrust, and the yaw demand is lost with it: the WAM-V 16 on such motors
    never moved when its goal lay behind it, and reached the goal in 5 of 12 tuning problems
    (seeds 1000-1011, 200 s; the PID in 12). The cascade now reads the astern authority of
    its model (:attr:`~c3d_asv.control.lqr.KoopmanLQR.reverse_ratio`: the learnt input map
    gives 0.44-0.47 for the WAM-V's 100 N astern and 250 N ahead, 0.05-0.06 with none, 0.12-0.14
    with 25 N; the oracle reads its thrust curve) and, below ``reverse_ratio_min``, drives
    ahead only: the far mode asks at least ``turn_speed`` ahead (it cannot turn on the spot,
    so it turns while making way), and the near mode never asks astern, points the bow at the
    goal while it is more than ``VANE_WITHIN_M`` (1 m) away and within that at where the goal
    has lain over the last ``WEATHERVANE_S`` (20 s; pushed off by wind or current, the vessel
    sits down-drift of the goal with its bow into the drift, which its thrust meets), with
    the along-track surge law, and is left only ``FORWARD_ONLY_EXIT_M`` (4.5 m) from the goal
    (its turning circle on one motor is 3-4 m across). Measured with C3D nominal (objective m
    + rad over the paper's window; mean distance over the last 60 s of 200 s; reached), seeds
    1000-1011: before 9.85 / 15.35 m / 5 of 12; ahead only in the far mode 7.90 / 5.81 m / 12;
    with the bow toward the goal's mean direction near it 6.89 / 5.48 m; with the bow on the
    goal beyond 1 m and the wider exit 6.24 / 5.87 m (the oracle 6.81 / 5.47 m). Held out
    (seeds 1012-1023): 7.16 / 5.35 m for the second, 6.44 / 5.71 m for the third (kept: the
    lower sum of the two). All with ``turn_speed`` 0.2 m/s; then the floor, seeds 1000-1011:
    0.1 m/s 6.76 / 8.35 m (11 of 12 reached), 0.3 m/s 6.32 / 5.39 m, 0.4 m/s 5.83 / 4.16 m,
    0.5 m/s 6.24 / 3.34 m (11 reached), 0.6 m/s 6.16 / 4.02 m (11 reached); held out, 0.4 m/s
    6.03 / 4.16 m (the oracle 6.45 / 4.32 m). With it, ``WEATHERVANE_S`` 10 / 40 s gave
    5.91 / 4.38 and 5.67 / 4.11 m, ``FORWARD_ONLY_EXIT_M`` 3 / 6 m 5.63 / 4.02 and 5.90 /
    4.59 m, ``VANE_WITHIN_M`` 0.5 / 2 m 5.90 / 4.21 and 5.89 / 4.74 m: within the noise of
    12 problems, left as they were. Against the PID (5.85 / 4.85 m; held out 5.71 / 4.26 m)
    C3D nominal is level over the paper's window and a little better over the last 60 s; none
    holds such a vessel within 2 m. The goal heading is given up near
    the goal; a vessel that cannot back can hold it only with the goal heading into the
    drift. With 25 N astern (learnt 0.12-0.14) the usual laws are better (last 60 s 1.63 m
    against 2.76 m ahead only), hence the threshold between the two; the threshold was
    chosen on these two vessels.

Measured (oracle inner loop, which isolates the outer loop; random tuning problems of
:mod:`c3d_asv.control.tuning`, mean distance m / heading deg). On held-out tuning seeds
(12 nominal problems from seed 2000, 12 changed ones from 2100; the defaults were tuned on
seeds 1000-1011) the goal line gave 1.23 / 31 (nominal) and 1.94 / 58 (changed) against
1.43 / 39 and 2.41 / 69 for the paper's line. On the built-in tests (seeds 0-2) the oracle
went from 1.93 / 84 to 1.66 / 58 (motor_rudder) and from 2.73 / 106 to 1.94 / 79
(motor_rudder_load), nominal 0.45 / 1.6 to 0.46 / 1.6. The line of sight alone (k_lat = 0.3,
0.25 rad: 1.28 / 35 and 2.06 / 65), with the zig-zag (1.0 m, 0.8 m: 1.21 / 41 and 2.04 / 63)
and a larger near region (d_bar = 3, h = 1: 1.70 / 14 and 2.85 / 33, less heading error but
more distance error) were not better overall: on the simulator the heading offsets and turns
they need make the hull skid, and a beam wind pushes it sideways faster than they close the
offset. They are off by default. The braking (a = 0.03 m/s^2) gave 1.15 / 30 and 1.50 / 44 on
the held-out problems and on the built-in changed tests 1.58 / 39 and 1.61 / 57 (oracle), but
it raised the nominal test's error (oracle 0.46 -> 0.61 m, C3D nominal 0.55 -> 0.59 m: the
slower arrival counts in the score window), so it is off by default too. The skid-aware
limit (with the goal line) gave 1.07 / 26 and 1.44 / 34 on the held-out problems with
``skid_gain = 1`` and 1.06 / 25 and 1.43 / 28 with 2 (1.37 / 36 and 2.41 / 62, 1.35 / 37 and
2.09 / 52 on seeds 1000-1011 / 1100-1111, against 1.45 / 40 and 3.72 / 81 without); on the
built-in tests (seeds 0-2) with 1 the oracle went to 0.47 / 1.5 (nominal), 0.92 / 24
(motor_rudder) and 1.32 / 34 (motor_rudder_load), C3D nominal to 0.55 / 1.3, 1.21 / 27 and
1.40 / 31. With 2 C3D nominal's nominal test got worse (0.58 m, motor 0.63 m), so the default
is 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from c3d_asv.errors import ScenarioError

__all__ = [
    "OuterLoopParams",
    "LyapunovOuterLoop",
    "far_law",
    "near_law",
    "near_terms",
    "near_heading_reference",
    "approach_aim",
    "detour_active",
    "DriftHold",
    "lyapunov_v1",
    "lyapunov_v2",
    "lyapunov_v1_dot",
    "lyapunov_v2_dot",
    "lyapunov_v2_goal",
    "lyapunov_v2_goal_dot",
    "wrap_angle",
    "FAR",
    "NEAR",
]

FAR = "far"
NEAR = "near"

_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """Wrap an angle to (-pi, pi], rad."""
    a = math.fmod(angle + math.pi, _TWO_PI)
    if a <= 0.0:
        a += _TWO_PI
    return a - math.pi


#: A vessel driven ahead only (addition 13): time constant of its near-mode bow direction, s;
#: the distance beyond which the bow points at the goal itself, m; the distance at which it
#: leaves the near mode, m (its turning circle on one motor is 3-4 m across).
WEATHERVANE_S = 20.0
VANE_WITHIN_M = 1.0
FORWARD_ONLY_EXIT_M = 4.5


@dataclass(frozen=True)
class OuterLoopParams:
    """Gains and limits of the switched outer loop.

    Parameters
    ----------
    k_x : float
        Position gain :math:`k_x` of eqs. (outer1)/(outer2), 1/s (V1: m^-1 s^-1 on
        :math:`d_g^2`, equivalently 1/s on the distance).
    k_psi : float
        Heading gain :math:`k_\\psi`, 1/s.
    d_bar : float
        Switching distance :math:`\\bar d_g`, m.
    hysteresis : float
        Width h of the hysteresis band, m: near mode is entered below ``d_bar`` and left at
        ``d_bar + hysteresis``.
    u_min, u_max : float
        Saturation of the reference surge speed, m/s (``u_min < 0 < u_max``).
    r_min, r_max : float
        Saturation of the reference yaw rate, rad/s (``r_min < 0 < r_max``).
    heading_feedforward : bool
        Add the bearing rate to the far-mode yaw demand (correction 3 in the module notes).
    approach_slowdown : bool
        Scale the far-mode forward speed limit by ``max(0, cos(psi - psi_c))**slowdown_power``
        (module notes).
    slowdown_power : float
        Exponent of that scaling (> 0).
    lateral_accel_max : float
        Bound on the centripetal demand :math:`|u r|`, m/s^2, that makes the hull skid
        sideways in a turn: in the far mode the forward speed limit is at most
        ``lateral_accel_max / |r_ref|``; in the near mode the yaw-rate limits are at most
        ``lateral_accel_max / |u|`` (measured surge speed). ``inf`` disables it.
    reverse_within_m : float
        When the far mode starts closer than this to the goal (a re-approach after the vessel
        drifted out of the near band), it backs onto the goal if its stern is nearer to it
        than its bow (bearing error above 90 deg): the V1 law with the bearing plus pi (the
        paper's literal bearing, for which dV1/dt < 0 holds too), so a short re-approach does
        not first turn the vessel half round; m (0: never).
    exit_heading_tol : float
        The near mode is left at ``d_bar + hysteresis`` only once the heading error to the goal
        heading is within this tolerance, rad (``inf``: distance only). While the vessel is
        still turning to the goal heading, the skid of the turn must not throw it back into
        the far mode (which turns it away again). Measured with 0.5 rad and
        ``exit_distance_max`` 5 m against ``inf`` / ``inf`` (objective mean distance m + mean
        heading rad over the paper's window): C3D nominal on tuning problems 1.800 -> 1.711
        (seeds 1100-1131), 1.891 -> 1.857 (1200-1231), 1.567 -> 1.471 (1000-1031), the oracle
        1.668 -> 1.578, C3D 1.847 -> 1.845; the eleven held-out files 19.64 -> 18.94 (C3D); but
        the study's oracle got worse with the bent thruster (1.02 -> 1.40 m), and after a 5 s
        velocity dropout while holding station the vessel, a few metres out and still turning,
        stayed in the near mode, whose along-track law asked for full astern, and C3D's
        tracking-error test alarmed without a change (``tests/test_reliability_sensors.py``).
        Hence off by default.
    exit_distance_max : float
        ... but always at this distance, m (``inf``: never).
    skid_gain : float
        Far-mode forward limit while the hull skids: at most
        :math:`\\max(u_{floor}, u_{max} - k_{skid}|v|)` with the measured sway v,
        dimensionless (0: off; module notes, addition 9).
    skid_floor : float
        :math:`u_{floor}`, m/s (> 0, so the vessel always makes way toward the goal).
    skid_within_m : float
        The skid limit acts only within this distance of the goal, m (``inf``: everywhere;
        module notes, addition 9).
    approach_decel : float
        Braking limit of the far mode, m/s^2: the forward speed limit is at most
        :math:`\\sqrt{2 a (d_g - 0.5\\,\\mathrm{m})}` (``inf``: off; module notes, addition 8).
    near_line : {"goal", "heading"}
        Near-mode virtual line: ``"heading"`` the paper's (perpendicular to the current
        heading), ``"goal"`` fixed through the goal perpendicular to the goal heading
        (module notes, addition 5).
    lateral_gain : float
        Line-of-sight gain :math:`k_{lat}` on the lateral offset, rad/m (0: off; addition 6).
    lateral_max : float
        Largest line-of-sight heading offset, rad.
    lateral_speed : float
        Surge speed at which the line-of-sight sign is fully on, m/s.
    zigzag_lateral_m : float
        Lateral offset that starts the zig-zag manoeuvre, m (``inf``: never; addition 7).
    zigzag_step_m : float
        How far ahead/astern of the goal the goal line is moved in the zig-zag, m.
    approach_lookahead_m : float
        Line-of-sight lookahead of the far mode on the goal line, m (``inf``: steer to the
        goal itself, the paper's law; addition 10).
    approach_direct_m : float
        Along-track distance behind the goal within which the far mode steers to the goal
        itself, m (addition 10).
    approach_detour_m : float
        Lateral clearance of the detour that brings a vessel that is not behind the goal
        round to the goal line, m (``inf``: off; :func:`approach_aim`).
    upwind_time_s : float
        Upwind hold point (module notes, addition 12; :class:`DriftHold`): the hold point is
        the goal moved abeam against the sideways drift measured while holding station, by
        the drift speed times this time, s (0: the goal itself, the paper's law).
    upwind_max_m : float
        Largest abeam offset of the hold point, m.
    reverse_ratio_min : float
        A vessel whose thrusters give less than this fraction of their full-ahead thrust at
        full astern (:attr:`~c3d_asv.control.lqr.KoopmanLQR.reverse_ratio` of the model in
        use, dimensionless) is driven ahead only (module notes, addition 13); 0: never.
    turn_speed : float
        Far-mode surge floor of such a vessel, m/s (at most ``u_max``): it cannot turn on the
        spot, so it turns while making way (module notes, addition 13).
    singular_eps : float
        Relative regularisation of the division by :math:`a_u` in V1 (dimensionless, > 0).
    d_eps : float
        Distance below which the bearing is treated as undefined, m.
    """

    k_x: float = 0.25
    k_psi: float = 0.8
    d_bar: float = 1.5
    hysteresis: float = 0.5
    u_min: float = -0.5
    u_max: float = 0.6
    r_min: float = -0.5
    r_max: float = 0.5
    heading_feedforward: bool = True
    approach_slowdown: bool = True
    slowdown_power: float = 4.0
    lateral_accel_max: float = 0.25
    reverse_within_m: float = 0.0
    exit_heading_tol: float = math.inf
    exit_distance_max: float = math.inf
    near_line: str = "goal"
    skid_gain: float = 1.0
    skid_floor: float = 0.15
    skid_within_m: float = 25.0
    approach_decel: float = math.inf
    lateral_gain: float = 0.0
    lateral_max: float = 0.35
    lateral_speed: float = 0.1
    zigzag_lateral_m: float = math.inf
    zigzag_step_m: float = 1.0
    approach_lookahead_m: float = 3.0
    approach_direct_m: float = 8.0
    approach_detour_m: float = math.inf
    upwind_time_s: float = 30.0
    upwind_max_m: float = 0.75
    reverse_ratio_min: float = 0.08
    turn_speed: float = 0.4
    singular_eps: float = 0.05
    d_eps: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("k_x", "k_psi", "d_bar", "hysteresis", "u_min", "u_max", "r_min", "r_max",
                     "singular_eps", "d_eps", "slowdown_power", "lateral_accel_max", "exit_heading_tol",
                     "reverse_within_m", "lateral_gain", "lateral_max", "lateral_speed", "approach_decel", "skid_gain", "skid_floor",
                     "skid_within_m", "zigzag_lateral_m", "zigzag_step_m", "approach_lookahead_m", "approach_direct_m", "approach_detour_m",
                     "exit_distance_max", "upwind_time_s", "upwind_max_m", "reverse_ratio_min", "turn_speed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
                raise ScenarioError(f"outer.{name}: must be a number, got {value!r}")
        for name, sign in (("u_min", -1.0), ("u_max", 1.0), ("r_min", -1.0), ("r_max", 1.0)):
            value = getattr(self, name)
            if not (value * sign > 0.0 and math.isfinite(value)):
                rel = "< 0" if sign < 0 else "> 0"
                raise ScenarioError(f"outer.{name}: must be finite and {rel}, got {value!r}")
        for name in ("k_x", "k_psi", "d_bar", "singular_eps", "d_eps", "slowdown_power"):
            value = getattr(self, name)
            if not (0.0 < value < math.inf):
                raise ScenarioError(f"outer.{name}: must be finite and > 0, got {value!r}")
        if not (0.0 <= self.skid_gain < math.inf):
            raise ScenarioError(f"outer.skid_gain: must be finite and >= 0, got {self.skid_gain!r}")
        if not (0.0 < self.skid_floor <= self.u_max):
            raise ScenarioError(f"outer.skid_floor: must be in (0, u_max], got {self.skid_floor!r}")
        if not self.skid_within_m > 0.0:
            raise ScenarioError(f"outer.skid_within_m: must be > 0, got {self.skid_within_m!r}")
        if not self.approach_decel > 0.0:
            raise ScenarioError(f"outer.approach_decel: must be > 0, got {self.approach_decel!r}")
        if not (0.0 <= self.lateral_gain < math.inf):
            raise ScenarioError(f"outer.lateral_gain: must be finite and >= 0, got {self.lateral_gain!r}")
        if not (0.0 < self.lateral_max < 0.5 * math.pi):
            raise ScenarioError(f"outer.lateral_max: must be in (0, pi/2), got {self.lateral_max!r}")
        if not (0.0 < self.lateral_speed < math.inf):
            raise ScenarioError(f"outer.lateral_speed: must be finite and > 0, got {self.lateral_speed!r}")
        if not self.approach_detour_m > 0.0:
            raise ScenarioError(f"outer.approach_detour_m: must be > 0, got {self.approach_detour_m!r}")
        for name in ("upwind_time_s", "upwind_max_m"):
            if not (0.0 <= getattr(self, name) < math.inf):
                raise ScenarioError(f"outer.{name}: must be finite and >= 0, got {getattr(self, name)!r}")
        if not (0.0 <= self.reverse_ratio_min <= 1.0):
            raise ScenarioError(f"outer.reverse_ratio_min: must be in [0, 1], got {self.reverse_ratio_min!r}")
        if not (0.0 < self.turn_speed < math.inf):
            raise ScenarioError(f"outer.turn_speed: must be finite and > 0, got {self.turn_speed!r}")
        if not self.approach_lookahead_m > 0.0:
            raise ScenarioError(f"outer.approach_lookahead_m: must be > 0, got {self.approach_lookahead_m!r}")
        if not self.zigzag_lateral_m > 0.0:
            raise ScenarioError(f"outer.zigzag_lateral_m: must be > 0, got {self.zigzag_lateral_m!r}")
        if not (0.0 < self.zigzag_step_m < math.inf):
            raise ScenarioError(f"outer.zigzag_step_m: must be finite and > 0, got {self.zigzag_step_m!r}")
        if not self.reverse_within_m >= 0.0:
            raise ScenarioError(f"outer.reverse_within_m: must be >= 0, got {self.reverse_within_m!r}")
        if not self.exit_heading_tol > 0.0:
            raise ScenarioError(f"outer.exit_heading_tol: must be > 0, got {self.exit_heading_tol!r}")
        if not self.exit_distance_max >= self.d_bar + self.hysteresis:
            raise ScenarioError("outer.exit_distance_max: must be >= d_bar + hysteresis")
        if not self.lateral_accel_max > 0.0:
            raise ScenarioError(f"outer.lateral_accel_max: must be > 0, got {self.lateral_accel_max!r}")
        if not (0.0 <= self.hysteresis < math.inf):
            raise ScenarioError(f"outer.hysteresis: must be finite and >= 0, got {self.hysteresis!r}")
        if self.d_eps >= self.d_bar:
            raise ScenarioError("outer.d_eps: must be smaller than outer.d_bar")
        if self.near_line not in ("heading", "goal"):
            raise ScenarioError(f"outer.near_line: must be 'heading' or 'goal', got {self.near_line!r}")
        for name in ("heading_feedforward", "approach_slowdown"):
            if not isinstance(getattr(self, name), bool):
                raise ScenarioError(f"outer.{name}: must be true or false")


def _offsets(eta, goal) -> tuple[float, float, float, float, float, float]:
    """``ex, ey, d_g, a_u, a_v, psi`` for a pose and a goal."""
    x, y, psi = float(eta[0]), float(eta[1]), float(eta[2])
    ex = x - float(goal[0])
    ey = y - float(goal[1])
    c = math.cos(psi)
    s = math.sin(psi)
    return ex, ey, math.hypot(ex, ey), ex * c + ey * s, -ex * s + ey * c, psi


def _along(eta, goal) -> float:
    """Along-track coordinate of the vessel on the goal line (positive ahead of the goal), m."""
    psi_g = float(goal[2])
    return (float(eta[0]) - float(goal[0])) * math.cos(psi_g) + (float(eta[1]) - float(goal[1])) * math.sin(psi_g)


def detour_active(active: bool, *, entering_far: bool, far: bool, eta, goal, detour_m: float,
                  direct_m: float) -> bool:
    """Whether the far mode goes round to the goal line (:func:`approach_aim`'s detour) now.

    The decision is taken when the far mode starts (``entering_far``): a detour if
    ``detour_m`` is finite, the vessel is at least ``direct_m`` from the goal and not more than
    ``direct_m`` behind it; it ends when the far mode does or once the vessel is more than
    ``direct_m`` behind the goal (where the line of sight of addition 10 takes over).
    Shared by :class:`LyapunovOuterLoop` and the PID baseline.

    Parameters
    ----------
    active : bool
        Whether the detour was on at the previous step.
    entering_far, far : bool
        The far mode starts at this step; the far mode is on.
    eta, goal : array_like (3,)
        Pose and goal pose (m, m, rad).
    detour_m, direct_m : float
        ``approach_detour_m`` (``inf``: never) and ``approach_direct_m``, m.
    """
    if entering_far:
        active = detour_m < math.inf and math.hypot(float(eta[0]) - float(goal[0]), float(eta[1]) - float(goal[1])) \
            >= direct_m and _along(eta, goal) >= -direct_m
    if active and (not far or _along(eta, goal) < -direct_m):
        active = False
    return active


def _clip(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


def far_law(*, eta, nu, goal, params: OuterLoopParams) -> tuple[float, float]:
    """Far-mode law (outer1), before the final saturation.

    .. math::
        u_d = \\frac{-k_x d_g^2 - a_v v}{a_u}, \\qquad
        r_d = -k_\\psi\\,\\mathrm{wrap}(\\psi - \\psi_c) + \\dot\\psi_c(u_{ref}, v)

    with the bearing feedforward only if ``params.heading_feedforward`` and the division by
    :math:`a_u` regularised (see the module notes).

    Parameters
    ----------
    eta : array_like (3,)
        Pose ``(x, y, psi)``, m, m, rad.
    nu : array_like (3,)
        Body velocity ``(u, v, r)``, m/s, m/s, rad/s (only the sway ``v`` is used).
    goal : array_like (3,)
        Goal pose ``(x_g, y_g, psi_g)``, m, m, rad.
    params : OuterLoopParams
        Gains and limits.

    Returns
    -------
    (u_d, r_d) : tuple of float
        Desired surge speed (m/s, unsaturated) and yaw rate (rad/s, unsaturated).
    """
    u_d, r_d, _, _ = _far(eta, nu, goal, params)
    return u_d, r_d


def _far(eta, nu, goal, params: OuterLoopParams, reverse: bool = False,
         goal_distance: float | None = None) -> tuple[float, float, float, float]:
    """Far-mode ``u_d``, ``r_d`` and the speed limits ``(u_lo, u_hi)`` that apply, m/s.

    ``reverse``: the stern is turned to the goal (bearing plus pi) and the vessel backs onto it.
    ``goal``: the point steered to (the goal or an aim point on the goal line);
    ``goal_distance``: the distance to the goal itself, m (``None``: to ``goal``).
    """
    ex, ey, d, a_u, a_v, psi = _offsets(eta, goal)
    v = float(nu[1])
    if d < params.d_eps:
        return 0.0, -params.k_psi * wrap_angle(psi - float(goal[2])), params.u_min, params.u_max
    psi_c = math.atan2(-ey, -ex)
    if reverse:
        psi_c += math.pi
    e_c = wrap_angle(psi - psi_c)
    reg = params.singular_eps * d
    reg = reg * reg
    u_d = (-params.k_x * d * d - a_v * v) * a_u / (a_u * a_u + reg)
    u_lo, u_hi = params.u_min, params.u_max
    r_d = -params.k_psi * e_c
    if params.approach_slowdown:
        # cos(psi - bearing) = -a_u / d (the bearing points from the vessel to the goal)
        if reverse:
            u_lo *= max(0.0, a_u / d) ** params.slowdown_power
        u_hi *= max(0.0, -a_u / d) ** params.slowdown_power
    if params.skid_gain > 0.0 and (d if goal_distance is None else goal_distance) < params.skid_within_m:
        u_hi = min(u_hi, max(params.skid_floor, params.u_max - params.skid_gain * abs(v)))
    if params.approach_decel < math.inf:
        u_hi = min(u_hi, math.sqrt(2.0 * params.approach_decel * max(0.0, d - 0.5)))
    if params.lateral_accel_max < math.inf:
        r_abs = abs(_clip(r_d, params.r_min, params.r_max))
        if r_abs * u_hi > params.lateral_accel_max:
            u_hi = params.lateral_accel_max / r_abs
        if reverse and r_abs * -u_lo > params.lateral_accel_max:
            u_lo = -params.lateral_accel_max / r_abs
    if params.heading_feedforward:
        u_s = _clip(u_d, u_lo, u_hi)
        d2 = d * d
        r_d += (-a_v * u_s + a_u * v) / d2
    return u_d, r_d, u_lo, u_hi


def near_law(*, eta, nu, goal, params: OuterLoopParams) -> tuple[float, float]:
    """Near-mode law (outer2), before the final saturation.

    .. math::
        r_d = -k_\\psi\\,\\mathrm{wrap}(\\psi - \\psi_g), \\qquad
        u_d = -k_x l - N/D = -k_x l - a_v r_{ref}

    with :math:`l = a_u` and :math:`D = 1`, :math:`N = a_v r` (module notes, correction 4);
    with ``params.near_line == "goal"`` (default) :math:`u_d = -k_x l_g\\cos(\\psi - \\psi_g)`
    on the fixed goal line, and with ``params.lateral_gain > 0`` the heading reference of
    :func:`near_heading_reference` instead of :math:`\\psi_g` (module notes, additions 5-6).

    Parameters
    ----------
    eta, nu, goal : array_like (3,)
        Pose (m, m, rad), body velocity (m/s, m/s, rad/s; unused: N depends on the commanded
        yaw rate only) and goal pose (m, m, rad).
    params : OuterLoopParams
        Gains and limits.

    Returns
    -------
    (u_d, r_d) : tuple of float
        Desired surge speed, m/s, and yaw rate, rad/s (unsaturated).
    """
    u_d, r_d, _, _ = _near(eta, nu, goal, params)
    return u_d, r_d


def _near(eta, nu, goal, params: OuterLoopParams, line_offset: float = 0.0,
          line_of_sight: bool = True) -> tuple[float, float, float, float]:
    """Near-mode ``u_d``, ``r_d`` and the yaw-rate limits that apply, rad/s."""
    # N/D reduces to a_v r: the sway terms cancel exactly; nu only sets the turn-rate limit
    _, _, _, a_u, a_v, psi = _offsets(eta, goal)
    r_lo, r_hi = params.r_min, params.r_max
    if params.lateral_accel_max < math.inf:
        speed = abs(float(nu[0]))
        if speed * r_hi > params.lateral_accel_max:
            r_hi = params.lateral_accel_max / speed
        if -speed * r_lo > params.lateral_accel_max:
            r_lo = -params.lateral_accel_max / speed
    psi_ref = near_heading_reference(eta=eta, nu=nu, goal=goal, params=params) if line_of_sight else float(goal[2])
    r_d = -params.k_psi * wrap_angle(psi - psi_ref)
    if params.near_line == "goal":
        psi_g = float(goal[2])
        l_g = _along(eta, goal)
        u_d = -params.k_x * (l_g - line_offset) * math.cos(psi - psi_g)
        return u_d, r_d, r_lo, r_hi
    r_s = _clip(r_d, r_lo, r_hi)
    u_d = -params.k_x * a_u - a_v * r_s
    return u_d, r_d, r_lo, r_hi


def approach_aim(*, eta, goal, lookahead_m: float, direct_m: float = 0.0,
                 detour_m: float = math.inf) -> tuple[float, float, float]:
    """Point the far mode steers to, m, m, rad: the goal, or a lookahead point on the goal line.

    A vessel more than ``direct_m`` behind the goal (along-track coordinate
    :math:`s = e_x\\cos\\psi_g + e_y\\sin\\psi_g < -d_{direct}`) steers to the point
    :math:`\\Delta` = ``lookahead_m`` ahead of its projection on the line through the goal
    along the goal heading (line-of-sight guidance, at most up to the goal), so that it
    arrives on that line, close to the goal heading; closer, ahead of the goal, or with
    ``lookahead_m`` not finite and positive, the aim is the goal itself (module notes,
    addition 10).

    Parameters
    ----------
    eta : array_like (3,)
        Pose (m, m, rad).
    goal : array_like (3,)
        Goal pose (m, m, rad).
    lookahead_m : float
        :math:`\\Delta`, m (``inf`` or 0: off).
    direct_m : float
        :math:`d_{direct}`, m.
    detour_m : float
        Lateral clearance :math:`w` of the detour of a vessel that is not behind the goal, m
        (``inf``: no detour, the goal itself; the caller decides when a detour is worth it,
        :class:`LyapunovOuterLoop` when its far mode starts at least ``direct_m`` from the
        goal). More than :math:`\\Delta` ahead of the goal's abeam line
        (:math:`s > \\Delta`) it steers to the point abeam of the goal at :math:`w` on its own
        side (a waypoint: once within :math:`\\Delta` of the abeam line it goes on), then to
        the point on the goal line :math:`d_{direct} + \\Delta` behind the goal, and from
        :math:`s < -d_{direct}` along the goal line as above: it passes the goal well clear and
        arrives from behind, close to the goal heading, instead of turning on the spot at the
        goal (module notes, addition 11).
    """
    delta = lookahead_m
    if not 0.0 < delta < math.inf:
        return float(goal[0]), float(goal[1]), float(goal[2])
    psi_g = float(goal[2])
    c, s_ = math.cos(psi_g), math.sin(psi_g)
    ex, ey = float(eta[0]) - float(goal[0]), float(eta[1]) - float(goal[1])
    along = ex * c + ey * s_
    if along >= -direct_m:
        if not detour_m < math.inf:
            return float(goal[0]), float(goal[1]), psi_g
        # the abeam point is a waypoint, passed once within the lookahead of the abeam line
        if along > delta:   # the point abeam of the goal, at w on the vessel's side
            behind, lateral = 0.0, (detour_m if -ex * s_ + ey * c >= 0.0 else -detour_m)
        else:               # then the goal line, d_direct + delta behind the goal
            behind, lateral = -(direct_m + delta), 0.0
        # n = (-sin, cos) points to port of the goal heading
        return (float(goal[0]) + behind * c - lateral * s_,
                float(goal[1]) + behind * s_ + lateral * c, psi_g)
    ahead = min(along + delta, 0.0)
    return float(goal[0]) + ahead * c, float(goal[1]) + ahead * s_, psi_g


def near_heading_reference(*, eta, nu, goal, params: OuterLoopParams) -> float:
    """Heading reference of the near mode, rad: the goal heading, plus the lateral correction.

    .. math:: \\psi_{ref} = \\psi_g - \\sigma(u)\\,\\mathrm{sat}_{\\delta_{max}}(k_{lat} e_{lat}),
              \\qquad \\sigma(u) = \\mathrm{sat}_1(u / u_\\sigma)

    with :math:`e_{lat} = -e_x\\sin\\psi_g + e_y\\cos\\psi_g` (m, positive to port of the goal
    heading), ``k_lat = lateral_gain``, ``delta_max = lateral_max``, ``u_sigma =
    lateral_speed`` and u the measured surge speed. ``lateral_gain = 0`` gives the paper's
    :math:`\\psi_g`.

    Parameters
    ----------
    eta, nu, goal : array_like (3,)
        Pose (m, m, rad), body velocity (m/s, m/s, rad/s), goal pose (m, m, rad).
    params : OuterLoopParams
        Gains and limits.
    """
    psi_g = float(goal[2])
    if params.lateral_gain == 0.0:
        return psi_g
    e_lat = -(float(eta[0]) - float(goal[0])) * math.sin(psi_g) + (float(eta[1]) - float(goal[1])) * math.cos(psi_g)
    sigma = _clip(float(nu[0]) / params.lateral_speed, -1.0, 1.0)
    return psi_g - sigma * _clip(params.lateral_gain * e_lat, -params.lateral_max, params.lateral_max)


def near_terms(*, eta, nu, goal) -> dict[str, float]:
    """The paper's near-mode quantities in their expanded (polar) form.

    Returns ``l`` (m), ``rho_u`` (rad/m), ``rho_v`` (rad/m), ``N`` (m/s), ``D`` (-) with
    :math:`\\dot l = D u + N` along the kinematics and :math:`\\dot\\psi_c = \\rho_u u + \\rho_v v`.
    Undefined (NaN) at :math:`d_g = 0`, where the law uses the reduced form ``D = 1``,
    ``N = a_v r``.

    Parameters
    ----------
    eta, nu, goal : array_like (3,)
        Pose (m, m, rad), body velocity (m/s, m/s, rad/s), goal pose (m, m, rad).
    """
    ex, ey, d, a_u, a_v, psi = _offsets(eta, goal)
    v, r = float(nu[1]), float(nu[2])
    if d == 0.0:
        nan = float("nan")
        return {"l": 0.0, "rho_u": nan, "rho_v": nan, "N": nan, "D": nan}
    psi_cp = math.atan2(ey, ex)
    cd = math.cos(psi - psi_cp)
    sd = math.sin(psi - psi_cp)
    d2 = d * d
    rho_u = -a_v / d2
    rho_v = a_u / d2
    D = (a_u / d) * cd + d * sd * rho_u
    N = v * ((a_v / d) * cd + d * sd * rho_v) - r * d * sd
    return {"l": d * cd, "rho_u": rho_u, "rho_v": rho_v, "N": N, "D": D}


def lyapunov_v1(*, eta, goal) -> float:
    """:math:`V_1 = \\tfrac12(d_g^2 + \\mathrm{wrap}(\\psi - \\psi_c)^2)`, m^2 (+ rad^2)."""
    ex, ey, d, _, _, psi = _offsets(eta, goal)
    e_c = wrap_angle(psi - math.atan2(-ey, -ex))
    return 0.5 * (d * d + e_c * e_c)


def lyapunov_v2(*, eta, goal) -> float:
    """:math:`V_2 = \\tfrac12(l^2 + \\mathrm{wrap}(\\psi - \\psi_g)^2)`, m^2 (+ rad^2)."""
    _, _, _, a_u, _, psi = _offsets(eta, goal)
    e_g = wrap_angle(psi - float(goal[2]))
    return 0.5 * (a_u * a_u + e_g * e_g)


def lyapunov_v2_goal(*, eta, goal) -> float:
    """:math:`V_{2g} = \\tfrac12(l_g^2 + \\mathrm{wrap}(\\psi - \\psi_g)^2)` of the goal line, m^2 (+ rad^2)."""
    psi_g = float(goal[2])
    l_g = _along(eta, goal)
    e_g = wrap_angle(float(eta[2]) - psi_g)
    return 0.5 * (l_g * l_g + e_g * e_g)


def lyapunov_v2_goal_dot(*, eta, nu, goal) -> float:
    """Time derivative of :math:`V_{2g}` along :math:`\\dot\\eta = R(\\psi)\\nu`.

    .. math:: \\dot V_{2g} = l_g(u\\cos(\\psi - \\psi_g) - v\\sin(\\psi - \\psi_g))
              + \\mathrm{wrap}(\\psi - \\psi_g) r
    """
    psi_g = float(goal[2])
    l_g = _along(eta, goal)
    e = float(eta[2]) - psi_g
    u, v, r = float(nu[0]), float(nu[1]), float(nu[2])
    return l_g * (u * math.cos(e) - v * math.sin(e)) + wrap_angle(e) * r


def lyapunov_v1_dot(*, eta, nu, goal) -> float:
    """Time derivative of :math:`V_1` along :math:`\\dot\\eta = R(\\psi)\\nu`.

    .. math:: \\dot V_1 = a_u u + a_v v + \\mathrm{wrap}(\\psi - \\psi_c)(r - \\rho_u u - \\rho_v v)
    """
    ex, ey, d, a_u, a_v, psi = _offsets(eta, goal)
    u, v, r = float(nu[0]), float(nu[1]), float(nu[2])
    e_c = wrap_angle(psi - math.atan2(-ey, -ex))
    psi_c_dot = (-a_v * u + a_u * v) / (d * d)
    return a_u * u + a_v * v + e_c * (r - psi_c_dot)


def lyapunov_v2_dot(*, eta, nu, goal) -> float:
    """Time derivative of :math:`V_2` along :math:`\\dot\\eta = R(\\psi)\\nu`.

    .. math:: \\dot V_2 = l(u + a_v r) + \\mathrm{wrap}(\\psi - \\psi_g) r
    """
    _, _, _, a_u, a_v, psi = _offsets(eta, goal)
    u, r = float(nu[0]), float(nu[2])
    e_g = wrap_angle(psi - float(goal[2]))
    return a_u * (u + a_v * r) + e_g * r



class DriftHold:
    """The sideways drift at the goal heading, and the hold point upwind of the goal.

    A vessel with two fixed stern thrusters cannot push sideways: holding the goal heading,
    it drifts abeam at the speed :math:`v_d` at which its sway damping balances the lateral
    wind, wave and current forces, and the near mode (which holds only the along-track
    distance) leaves that drift uncorrected. This estimate is a low-pass of the measured sway
    :math:`v` (over ground, m/s), taken only while the heading is within ``heading_tol`` of
    the goal heading and the yaw rate below ``rate_tol`` (a turn makes the hull skid) and,
    in the outer loops, only in the near mode (``update(use=...)``: at speed the sway is the
    hull's skid, not the drift at rest), with time constant ``filter_s``; it starts at zero,
    so a short record shifts little. The hold
    point is the goal moved abeam by

    .. math:: s = -\\mathrm{sat}_{s_{max}}(\\tau_{up}\\,\\hat v_d)

    along the port normal of the goal heading :math:`n = (-\\sin\\psi_g, \\cos\\psi_g)`, so that
    the vessel arrives upwind of the goal and the drift carries it across the goal instead of
    away from it (module notes, addition 12).

    Parameters
    ----------
    time_s : float
        :math:`\\tau_{up}`, s (0: the hold point is the goal).
    max_m : float
        :math:`s_{max}`, m.
    filter_s : float
        Time constant of the drift estimate, s.
    heading_tol : float
        Largest heading error to the goal heading of a sample, rad.
    rate_tol : float
        Largest yaw rate of a sample, rad/s.
    """

    def __init__(self, *, time_s: float, max_m: float, filter_s: float = 10.0, heading_tol: float = 0.35,
                 rate_tol: float = 0.05) -> None:
        self.time_s = time_s
        self.max_m = max_m
        self.filter_s = filter_s
        self.heading_tol = heading_tol
        self.rate_tol = rate_tol
        self.reset()

    def reset(self) -> None:
        """Forget the estimate."""
        self.drift_mps = 0.0
        self._t: float | None = None

    def update(self, *, t: float, psi: float, nu, goal, use: bool = True) -> None:
        """Take one measurement: time t (s), heading psi (rad), body velocity nu (m/s, m/s, rad/s).

        ``use=False`` only notes the time (the caller takes samples while holding station).
        """
        t = float(t)
        last, self._t = self._t, t
        if not use or last is None or not t > last:
            return
        if abs(wrap_angle(psi - goal[2])) > self.heading_tol or abs(nu[2]) > self.rate_tol:
            return
        v = float(nu[1])
        if not math.isfinite(v):
            return
        alpha = 1.0 - math.exp(-min(t - last, self.filter_s) / self.filter_s)
        self.drift_mps += alpha * (v - self.drift_mps)

    def offset_m(self) -> float:
        """:math:`s`, m (positive: to port of the goal heading)."""
        return _clip(-self.time_s * self.drift_mps, -self.max_m, self.max_m)

    @staticmethod
    def point(goal, offset_m: float):
        """The goal moved ``offset_m`` to port of its heading, (m, m, rad) (the goal itself at 0)."""
        if offset_m == 0.0:
            return goal
        psi_g = float(goal[2])
        return (float(goal[0]) - offset_m * math.sin(psi_g), float(goal[1]) + offset_m * math.cos(psi_g), psi_g)


class LyapunovOuterLoop:
    """The switched, saturated outer loop (eqs. (outer1), (outer2) and the saturation).

    Parameters
    ----------
    params : OuterLoopParams
        Gains, switching distance, hysteresis and limits.

    Examples
    --------
    >>> loop = LyapunovOuterLoop(params=OuterLoopParams())
    >>> u_ref, r_ref = loop.reference(eta=(-3.0, -3.0, 0.0), nu=(0.0, 0.0, 0.0),
    ...                               goal=(0.0, 0.0, 0.0))
    >>> loop.mode, round(u_ref, 3), round(r_ref, 3)  # goal 45 deg to port: 0.6 cos(45 deg)^4
    ('far', 0.15, 0.5)
    """

    def __init__(self, *, params: OuterLoopParams = OuterLoopParams()) -> None:
        if not isinstance(params, OuterLoopParams):
            raise ScenarioError(f"outer: expected OuterLoopParams, got {type(params).__name__}")
        self.params = params
        self._mode: str | None = None
        self._reverse = False
        self._detour = False
        self._zz = 0.0
        self._drift = DriftHold(time_s=params.upwind_time_s, max_m=params.upwind_max_m)
        self._hold_offset = 0.0
        self._last: tuple = ()  # this period's values of ``last`` (the dict is made when asked for)
        #: Drive ahead only (addition 13): set by the cascade from its model's astern authority
        self.forward_only = False
        self._vane: tuple[float, float] | None = None   # where the goal lies on average (m, m)
        self._vane_t: float | None = None

    @property
    def mode(self) -> str | None:
        """``"far"``, ``"near"``, or None before the first call."""
        return self._mode

    @property
    def goal_distance(self) -> float:
        """:math:`d_g` of the last call, m (NaN before the first call and after a restart)."""
        return self._last[2] if self._last else math.nan

    @property
    def last(self) -> dict[str, float | str | bool | None]:
        """The last call's ``u_d``, ``r_d`` (before saturation, m/s, rad/s), ``d_g`` (m),
        ``mode``, ``reverse``, ``detour`` and ``hold_offset_m`` (m); empty before the first
        call and after a restart."""
        if not self._last:
            return {}
        return dict(zip(("u_d", "r_d", "d_g", "mode", "reverse", "detour", "hold_offset_m"), self._last))

    def reset(self) -> None:
        """Forget the switching mode (the next call decides it from the distance) and the drift."""
        self.restart()
        self._mode = None
        self._drift.reset()
        self._hold_offset = 0.0

    def retarget(self) -> None:
        """A new goal: forget the mode, the manoeuvre and the hold point, keep the drift estimate
        (the weather did not change). The next call decides the mode from the new distance."""
        self.restart()
        self._mode = None
        self._hold_offset = 0.0

    def restart(self) -> None:
        """Forget the manoeuvre under way (a far mode, its reverse and detour, the zig-zag), keep
        a near mode, the drift estimate and the hold point: the supervisor restarts the loops
        when the vessel changed, not the weather, and a restart alone does not send a vessel
        that holds station into a re-approach (the near mode ends, as always, only beyond
        ``d_bar + hysteresis``). Before, the mode was forgotten too: a vessel 1.5-2 m from the
        hold point went into the far mode at once and turned toward it, and the hold point
        frozen in the near mode jumped to the drift estimate's."""
        if self._mode != NEAR:
            self._mode = None
        self._reverse = False
        self._detour = False
        self._zz = 0.0
        self._last = ()

    def _weathervane(self, eta, goal, t: float | None, *, entering: bool) -> tuple[float, float]:
        """Near-mode law of a vessel driven ahead only (addition 13), ``(u_d, r_d)``.

        It cannot back onto the goal: beyond ``VANE_WITHIN_M`` its bow points at the goal;
        within, where the goal has lain over the last ``WEATHERVANE_S`` (a low-passed vector
        from the vessel to the goal, started at the heading on entry): a vessel pushed off by
        wind or current sits down-drift of the goal, and its bow then points into the drift,
        which its forward thrust meets. The surge law is the along-track one; the caller
        clips it at zero (never astern).
        """
        p = self.params
        x, y, psi = float(eta[0]), float(eta[1]), float(eta[2])
        dx, dy = float(goal[0]) - x, float(goal[1]) - y
        if entering or self._vane is None or t is None or self._vane_t is None:
            self._vane = (math.cos(psi), math.sin(psi))
        else:
            k = min(1.0, max(0.0, t - self._vane_t) / WEATHERVANE_S)
            self._vane = (self._vane[0] + k * (dx - self._vane[0]), self._vane[1] + k * (dy - self._vane[1]))
        self._vane_t = t
        if math.hypot(dx, dy) > VANE_WITHIN_M:
            psi_ref = math.atan2(dy, dx)
        else:
            psi_ref = math.atan2(self._vane[1], self._vane[0])
        r_d = -p.k_psi * wrap_angle(psi - psi_ref)
        u_d = p.k_x * (dx * math.cos(psi) + dy * math.sin(psi))
        return u_d, r_d

    def _zigzag_offset(self, eta, goal) -> float:
        """Along-track offset of the goal line for the zig-zag manoeuvre, m (0: none)."""
        p = self.params
        if p.zigzag_lateral_m == math.inf or p.near_line != "goal":
            return 0.0
        psi_g = float(goal[2])
        ex, ey = float(eta[0]) - float(goal[0]), float(eta[1]) - float(goal[1])
        l_g = ex * math.cos(psi_g) + ey * math.sin(psi_g)
        e_lat = -ex * math.sin(psi_g) + ey * math.cos(psi_g)
        if self._zz == 0.0:
            if abs(e_lat) > p.zigzag_lateral_m:
                self._zz = -1.0 if l_g > 0.0 else 1.0
        elif abs(e_lat) < 0.5 * p.zigzag_lateral_m:
            self._zz = 0.0
        elif self._zz * l_g >= 0.8 * p.zigzag_step_m:
            self._zz = -self._zz
        return self._zz * p.zigzag_step_m

    def reference(self, *, eta, nu, goal, t: float | None = None) -> tuple[float, float]:
        """Reference surge speed and yaw rate for the inner loop.

        Parameters
        ----------
        eta : array_like (3,)
            Pose ``(x, y, psi)``, m, m, rad (finite).
        nu : array_like (3,)
            Body velocity ``(u, v, r)``, m/s, m/s, rad/s (finite).
        goal : array_like (3,)
            Goal pose ``(x_g, y_g, psi_g)``, m, m, rad.
        t : float or None
            Time of the measurement, s: the drift estimate of the upwind hold point
            (``upwind_time_s`` > 0) needs it; without it the hold point is the goal.

        Returns
        -------
        (u_ref, r_ref) : tuple of float
            Saturated references, m/s and rad/s.
        """
        p = self.params
        if p.upwind_time_s > 0.0 and t is not None:
            self._drift.update(t=t, psi=float(eta[2]), nu=nu, goal=goal, use=self._mode == NEAR)
            if self._mode != NEAR:
                self._hold_offset = self._drift.offset_m()
            goal = DriftHold.point(goal, self._hold_offset)
        d = math.hypot(float(eta[0]) - float(goal[0]), float(eta[1]) - float(goal[1]))
        previous = self._mode
        if self._mode is None:
            self._mode = NEAR if d < p.d_bar else FAR
        elif self._mode == FAR and d < p.d_bar:
            self._mode = NEAR
        elif self._mode == NEAR and d >= max(p.d_bar + p.hysteresis, FORWARD_ONLY_EXIT_M if self.forward_only else 0.0):
            settled = abs(wrap_angle(float(eta[2]) - float(goal[2]))) <= p.exit_heading_tol
            if settled or d >= p.exit_distance_max:
                self._mode = FAR
        if self._mode == FAR and previous != FAR:
            # entering the far mode: back onto a close goal if the stern is nearer to it
            self._reverse = False
            if d < p.reverse_within_m:
                bearing = math.atan2(float(goal[1]) - float(eta[1]), float(goal[0]) - float(eta[0]))
                self._reverse = abs(wrap_angle(float(eta[2]) - bearing)) > 0.5 * math.pi
        if self._mode == FAR and self._reverse and d >= p.reverse_within_m + p.hysteresis:
            self._reverse = False
        entering_far = self._mode == FAR and previous != FAR
        if entering_far or self._detour:
            self._detour = detour_active(self._detour, entering_far=entering_far, far=self._mode == FAR, eta=eta,
                                         goal=goal, detour_m=p.approach_detour_m, direct_m=p.approach_direct_m)
        u_lo, u_hi, r_lo, r_hi = p.u_min, p.u_max, p.r_min, p.r_max
        if self.forward_only:
            self._reverse = False
        if self._mode == NEAR:
            offset = self._zigzag_offset(eta, goal)
            # with the zig-zag enabled, the line of sight acts only during the manoeuvre
            los = p.zigzag_lateral_m == math.inf or self._zz != 0.0
            u_d, r_d, r_lo, r_hi = _near(eta, nu, goal, p, offset, los)
            if self.forward_only:   # addition 13: bow toward where the goal lies on average
                u_d, r_d = self._weathervane(eta, goal, t, entering=previous != NEAR)
                u_lo = 0.0
        else:
            aim = goal if self._reverse else approach_aim(eta=eta, goal=goal, lookahead_m=p.approach_lookahead_m,
                                                          detour_m=p.approach_detour_m if self._detour else math.inf,
                                                          direct_m=p.approach_direct_m)
            u_d, r_d, u_lo, u_hi = _far(eta, nu, aim, p, self._reverse, goal_distance=d)
            if self.forward_only:   # addition 13: it turns while making way
                floor = min(p.turn_speed, p.u_max)
                u_hi = max(u_hi, floor)
                u_lo = u_d = max(u_d, floor)
        u_ref = _clip(u_d, u_lo, u_hi)
        r_ref = _clip(r_d, r_lo, r_hi)
        self._last = (u_d, r_d, d, self._mode, self._reverse, self._detour, self._hold_offset)
        return u_ref, r_ref

