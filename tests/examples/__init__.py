"""Tests of the runnable scripts in ``examples/`` (a package so their basenames may repeat others)."""
