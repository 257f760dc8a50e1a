"""Synthetic aquarium: rigs, fish, scenes with exact refraction, ground truth."""
