"""MuZero w/ SSL: recurrent latent dynamics from one observation and its latent search session."""
