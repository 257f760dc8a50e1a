"""fishnb: measure small fish in an aquarium from stereo pairs taken through the glass.

Importing fishnb turns on JAX's 64-bit mode for this process: the refraction
geometry is exact to sub-micrometre only in float64, and JAX fixes the
precision of every array created after the switch, so the package has to set
it before any of its arrays exist.  Code that needs float32 elsewhere can pass
explicit ``dtype=jnp.float32``.
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
