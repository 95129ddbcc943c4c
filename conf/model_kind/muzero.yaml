# MuZero w/ SSL, the paper's baseline: its appendix table "Key Hyperparameters for MuZero w/ SSL, MuZero w/
# Context and UniZero (RNN) on Atari". Applied by unizero_mt/hydra_app.py whenever model.kind=muzero, over the
# config groups and experiment presets; a key given on the command line keeps its command-line value.
# Keys under `all` always; under `single_task` when the run trains one task.
all:
  search.infer_context: 0          # H_infer = 0: the root is the current observation's encoding alone
  train.optimizer: sgd
  train.sgd_momentum: 0.9          # LightZero's (the table names SGD only)
  train.lr: 0.2                    # 0.2 -> 0.02 -> 0.002 (EfficientZero's steps)
  train.lr_schedule: steps
  train.lr_boundaries: [0.5, 0.75] # fractions of the run's updates (LightZero's piecewise shape)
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
