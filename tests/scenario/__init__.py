"""Tests of uavswarm.scenario (a package, so module basenames and conftests never clash across folders)."""
