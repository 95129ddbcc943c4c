"""Targets, losses, and the optimizer step of the world-model learner."""
