"""oavat: service."""
