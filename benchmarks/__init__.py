"""cflab benchmarks, run by ``make bench``: medians (and ratios) measured side by side in one
run."""
