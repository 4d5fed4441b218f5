"""Model vs measurement: compare, find the missing physical effect, add it, watch the error fall.

- :mod:`calib.data`: logs -> analysis samples (filtered derivatives, reconstructed rail height,
  phase labels, excluded windows around impacts) and each log's own sensor noise;
- :mod:`calib.residual`: the inverse-dynamics residual equations (hanging rows, flight rows,
  stance projected onto the null space of the rolling foot's constraint), their effect
  regressors and every row's noise floor;
- :mod:`calib.stats`: contiguous folds and blocks, autocorrelation, the paired block test;
- :mod:`calib.diagnose`: sets of candidate effects fitted jointly and judged on held-out folds
  against the noise floor and each effect's practical minimum; the verdict (explained, missing,
  unexplained); indistinguishable sets reported;
- :mod:`calib.report`: the HTML report with its plots;
- :mod:`calib.synth`: data sets with hidden effects, on our simulator or on MuJoCo;
- :mod:`calib.validation`: the MuJoCo tuning and validation cases and the check against truth.
"""

from __future__ import annotations

__all__: list[str] = []
