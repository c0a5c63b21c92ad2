"""Tests of uavswarm.envs (a package, so module basenames and conftests never clash across folders)."""
