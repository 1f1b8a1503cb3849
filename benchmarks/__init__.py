"""Speed benchmarks of resilbench (issue #8); not part of the test suite.

Run the whole suite with ``python -m benchmarks.run`` (``--help`` lists the
parts); ``docs/performance.md`` explains each measurement and records results.
"""
