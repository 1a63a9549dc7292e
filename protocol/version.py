"""Schema version carried by every message; bump it on any incompatible change."""
SCHEMA_VERSION: int = 1
