import os
import tempfile

import jax

from terrajax._fusion import fast_compilation

# One compilation cache for the whole run: each parallel worker (and each example and
# documentation page that tests/test_docs.py runs) loads a program that another compiled
# instead of compiling it again (JAX keys it by the program and the compiler's options, so a
# changed program is compiled anew). The commands the tests start keep their own cache
# (TERRAJAX_CACHE_DIR).
CACHE = os.path.join(tempfile.gettempdir(), f"terrajax-tests-{os.getuid()}", "jax")
jax.config.update("jax_compilation_cache_dir", CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

# The command line's XLA:CPU code generator (`fast_compilation`), so that the tests run what
# the commands run; set before JAX's first computation.
fast_compilation()
jax.config.update("jax_enable_x64", True)

