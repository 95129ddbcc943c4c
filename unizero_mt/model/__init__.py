"""The two world models and what they share.

    unizero/        UniZero: transformer over (latent, action) tokens, KV-cached search inference
    muzero/         MuZero w/ SSL: recurrent dynamics g and prediction f, a latent search session
    task_model.py   the base both build on: representation h, action input, per-task decision heads
    representation.py, encoder.py, plane_encoder.py, padded_inputs.py   the suites' encoders and adapters
    heads.py, gaussian_policy.py, latent_norm.py, support.py, packed_linear.py   shared layers
    context.py, sessions.py   the actors' inference context and the one call that opens either model's search
"""
from unizero_mt.model.context import Context, ContextWindow
from unizero_mt.model.unizero.search_inference import TreeSession, start_search
from unizero_mt.model.support import Support
from unizero_mt.model.unizero.world_model import WorldModel, WorldModelOutput

__all__ = ["Context", "ContextWindow", "Support", "TreeSession", "WorldModel", "WorldModelOutput", "start_search"]
