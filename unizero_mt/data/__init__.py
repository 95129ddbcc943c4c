"""Replay storage and balanced multitask sampling."""
