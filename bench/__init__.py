"""oavat: bench."""
