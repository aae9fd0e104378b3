"""Validation campaigns (docs/architecture.md §10): one recipe against a population of
twins with drawn parameters, run on Dask; for every member the truth and the bench's
measurement, and from them false-accept and false-reject rates and guard bands."""
