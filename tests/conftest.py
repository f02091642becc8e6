import jax

from terrajax._fusion import fast_compilation

# The command line's XLA:CPU code generator (`fast_compilation`), so that the tests run what
# the commands run; set before JAX's first computation.
fast_compilation()
jax.config.update("jax_enable_x64", True)
