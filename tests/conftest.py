import tempfile

import jax

jax.config.update("jax_enable_x64", True)
# One persistent compilation cache for the session: tests that trace the same program again
# (a fresh closure, a subprocess) load it instead of compiling it anew.
jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="terrajax-tests-jax-"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
