"""Tests of uavswarm.meta (a package, so module basenames and conftests never clash across folders)."""
