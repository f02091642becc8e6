"""`python -m terrajax.cli`."""

from _terrajax_main import run

run()
