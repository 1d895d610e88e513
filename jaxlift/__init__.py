"""jaxlift: optimal human-robot collaborative lifts, many at a time, in JAX.

Importing jaxlift turns on float64 in JAX (``jax_enable_x64``): the dynamics are checked to 1e-9.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from jaxlift.errors import JaxliftError  # noqa: E402

__all__ = ["JaxliftError", "__version__"]
