"""oavat: algorithms."""
