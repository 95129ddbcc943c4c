"""UniZero: the transformer world model over (latent, action) tokens and its KV-cached search inference."""
