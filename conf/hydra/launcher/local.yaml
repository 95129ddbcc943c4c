# Multirun on this machine: `python -m unizero_mt.train -m hydra/launcher=local hydra.sweeper.max_batch_size=1 ...`.
# submitit_local with a one-week limit instead of its 60 minutes (at the limit a job is signalled and
# restarted from its last periodic checkpoint). It starts a whole batch of jobs at once: cap them
# with hydra.sweeper.max_batch_size (max(1, cores // 2) keeps a small machine from oversubscribing).
defaults:
  - submitit_local

timeout_min: 10080
