"""The science: run records, the seed's, Borenstein & Feng's and the joint estimators, the
Cramér–Rao bound, the statistics, and synthetic data to test them against.

Pure functions on run records (numpy, scipy and :mod:`odocal.schemas` only): no bus, no store,
no files. Everything else in the coordinator depends on this package; it depends on nothing
else of the coordinator.
"""
