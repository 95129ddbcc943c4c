"""The multitask UniZero world model: encoder, transformer backbone, per-task heads, search store."""
from unizero_mt.model.context import Context, ContextWindow
from unizero_mt.model.session import TreeSession
from unizero_mt.model.support import Support
from unizero_mt.model.world_model import WorldModel, WorldModelOutput

__all__ = ["Context", "ContextWindow", "Support", "TreeSession", "WorldModel", "WorldModelOutput"]
