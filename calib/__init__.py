"""Model vs measurement: compare, find the missing physical effect, add it, watch the error fall.

- :mod:`calib.data`: logs -> analysis samples (filtered derivatives, reconstructed rail height,
  phase labels, excluded windows around impacts);
- :mod:`calib.residual`: the inverse-dynamics residual equations (hanging rows, flight rows,
  stance projected onto the foot-Jacobian null space) and their effect regressors;
- :mod:`calib.diagnose`: candidate effects fitted to the residual, ranked by held-out error
  reduction, added greedily while significant; indistinguishable groups reported;
- :mod:`calib.report`: the HTML report with its plots;
- :mod:`calib.synth`: data sets from the simulator with hidden effects.
"""

from __future__ import annotations

__all__: list[str] = []
