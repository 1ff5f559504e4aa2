"""Excitation signals and step-response identification (paper section II.B.1).

- :class:`RandomWalk`, :class:`RandomWalkParams`, :class:`RandomWalkSource`: the paper's
  random-walk excitation, held at 1 Hz, per thruster.
- :func:`fit_step_response`, :func:`run_step_test`, :class:`StepResponseFit`: a two-pole plus
  input-delay fit of the forward-thrust to speed step response.
- :mod:`c3d_asv.excitation.plots`: :func:`~c3d_asv.excitation.plots.plot_excitation` (signal and
  Fourier transform) and :func:`~c3d_asv.excitation.plots.plot_step_response` (step response
  and Bode plot with the poles marked).
"""

from c3d_asv.excitation.random_walk import RandomWalk, RandomWalkParams, RandomWalkSource
from c3d_asv.excitation.step_response import StepResponseFit, StepTest, fit_step_response, run_step_test

__all__ = ["RandomWalk", "RandomWalkParams", "RandomWalkSource", "StepResponseFit", "StepTest",
           "fit_step_response", "run_step_test"]
