"""Tests of the Reward-TD prioritized replay (a package so basenames like test_checkpoint may repeat)."""
