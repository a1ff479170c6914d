"""The benchmark harness: the ``bench`` command and its tables."""
