import jax

from terrajax._fusion import fast_compilation

# The command line's XLA:CPU code generator (`fast_compilation`), so that the tests run what
# the commands run; set before JAX's first computation.
fast_compilation()
jax.config.update("jax_enable_x64", True)


def pytest_collection_modifyitems(config, items):
    """The tests marked slow first (in their order, then the rest in theirs): the parallel
    workers take tests in this order, so no worker is left running a long test at the end
    while the others idle."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
