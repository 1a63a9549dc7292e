"""Perception: category segmenters, instance descriptors, prototype (Eqs. 2-5)."""
