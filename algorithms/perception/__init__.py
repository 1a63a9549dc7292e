"""Perception: category segmenters, instance descriptors, prototype (Eqs. 2-4, 9)."""
