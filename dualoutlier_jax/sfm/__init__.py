"""Structure-and-motion methods built on the paper's algorithms.

* :mod:`~dualoutlier_jax.sfm.tracks`: the per-track triangulation problems at fixed camera translations, as one
  padded batch of ``n = 3`` problems, and their batched solve with the traced algorithms;
* :mod:`~dualoutlier_jax.sfm.track_fits`: per-track point fits at fixed translations (weighted least squares, Cauchy's
  cost and reweighted fit, the search over pair fits);
* :mod:`~dualoutlier_jax.sfm.readmit`: ``l1-readmit``, Algorithm 2 followed by per-track re-admission, certified at
  one final ``x``.
"""

from .readmit import ReadmitSettings, certify_readmission, l1_readmit

__all__ = ["ReadmitSettings", "certify_readmission", "l1_readmit"]
