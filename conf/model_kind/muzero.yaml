# MuZero w/ SSL, the paper's baseline. Applied by unizero_mt/hydra_app.py whenever model.kind=muzero, over the
# config groups and experiment presets; a key given on the command line keeps its command-line value.
# Named recipes (train.recipe): `paper` always; another recipe's keys go over the paper's.
# In a recipe, keys under `all` apply always, under `single_task` when the run trains one task.
recipes:
  # The paper's appendix table "Key Hyperparameters for MuZero w/ SSL, MuZero w/ Context and UniZero (RNN)
  # on Atari", for its budget (100k updates per game at 400k env steps).
  paper:
    all:
      search.infer_context: 0          # H_infer = 0: the root is the current observation's encoding alone
      train.optimizer: sgd
      train.sgd_momentum: 0.9          # LightZero's (the table names SGD only)
      train.lr: 0.2                    # 0.2 -> 0.02 -> 0.002 (EfficientZero's steps)
      train.lr_schedule: steps
      train.lr_boundaries: [25000, 50000]  # update counts, as LightZero's piecewise schedule: a run shorter
      train.lr_boundary_unit: updates  # than 25k updates trains at 0.2 throughout
      train.task_loss_reduction: sum   # LightZero's multitask MuZero sums the task losses: under SGD each
                                       # task's head then steps as in a single-task run
      train.weight_decay: 1.0e-4
      train.grad_clip: 5.0
      train.target: hard               # target network update frequency 100
      train.hard_update_interval: 100
      train.latent_coef: 2.0           # the SSL loss coefficient
      train.reward_coef: 1.0
      train.policy_coef: 1.0
      train.value_coef: 0.25
      train.entropy_coef: 0.0
      train.td_steps: 5
      train.horizon: 10                # the table's training context length (LightZero's MuZero unrolls 5)
      train.reanalyze_freq: 0          # buffer reanalyze frequency 0
      train.augmentation: shift        # data augmentation: true
    single_task:
      train.task_batch_size: 256       # the table's batch; multitask keeps UniZero's per-task batch (matched)
  # For CPU budgets (5k updates, small batches): UniZero's optimizer at the small tier's rate, everything
  # else the paper's. Chosen by docs/learning.md's MuZero recipe check.
  small_budget:
    all:
      train.optimizer: adamw
      train.lr: 3.0e-4
      train.lr_schedule: constant
      train.task_loss_reduction: mean  # AdamW is invariant to the loss's scale (up to clipping and eps)
