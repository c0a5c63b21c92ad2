"""Tests of uavswarm.maddpg (a package, so module basenames and conftests never clash across folders)."""
