"""Schema version carried by every message; bump it on any incompatible change."""
SCHEMA_VERSION: int = 2   # 2: operator requests name their vehicle, replies are signed
