"""dualoutlier_jax: outlier removal for multiview geometry by duality (Olsson, Eriksson, Hartley 2010)."""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
