"""The uavswarm test suite."""
