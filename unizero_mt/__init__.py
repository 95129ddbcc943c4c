"""unizero-mt: multitask scaling of UniZero on Atari."""

__version__ = "0.1.0"
