"""The lab: validation, data-set readers, benchmarks and generated results (not installed)."""
