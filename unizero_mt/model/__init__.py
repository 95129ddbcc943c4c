"""The multitask UniZero world model: encoder, transformer backbone, per-task heads, search inference."""
from unizero_mt.model.context import Context, ContextWindow
from unizero_mt.model.unizero.search_inference import TreeSession, start_search
from unizero_mt.model.support import Support
from unizero_mt.model.unizero.world_model import WorldModel, WorldModelOutput

__all__ = ["Context", "ContextWindow", "Support", "TreeSession", "WorldModel", "WorldModelOutput", "start_search"]
