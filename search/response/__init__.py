"""Identification from the whole recorded response (docs/method.md section 9).

`regressor` writes the closed loop's per-step equations, linear and
homogeneous in the unknown truth and nominal; `estimator` fits them to the
recorded readings of several experiments and returns the optimum factors with
an uncertainty each. Pure numpy/scipy: no gymnasium, no MuJoCo.
"""

from search.response.estimator import Estimate, Kinematics, Readings, fit

__all__ = ["Estimate", "Kinematics", "Readings", "fit"]
