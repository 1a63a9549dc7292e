"""Planner benchmark tools: Planning-20k-style data collection, training and evaluation."""
