"""oavat: workers."""
