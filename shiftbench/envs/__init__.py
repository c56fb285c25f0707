"""The ShiftBench env families, one per file."""
