"""Batched MCTS in the learned latent space."""
