"""Bench hardware: the cflab UNO firmware, its serial driver and a pure-Python emulated board."""
