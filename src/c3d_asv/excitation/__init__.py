"""Excitation signals and step-response identification (paper section II.B.1).

- :class:`RandomWalk`, :class:`RandomWalkParams`, :class:`RandomWalkSource`: the paper's
  random-walk excitation, held at 1 Hz, per thruster.
- :func:`fit_step_response`, :func:`run_step_test`, :class:`StepResponseFit`: a two-pole plus
  input-delay fit of the forward-thrust to speed step response, and its Bode plot.
"""

from c3d_asv.excitation.random_walk import RandomWalk, RandomWalkParams, RandomWalkSource

__all__ = ["RandomWalk", "RandomWalkParams", "RandomWalkSource"]
