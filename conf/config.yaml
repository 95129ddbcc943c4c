# unizero-mt: `python -m unizero_mt.train tasks=atari8 model.nlayer=12`
# Groups mirror the code: tasks/ (which games), model/ (world-model size), experiment/ (presets).
# Every other key (env, search, train, eval, logging) has its paper default in unizero_mt/config.py.
defaults:
  - base_config
  - tasks: atari8
  - model: multitask
  - override hydra/help: unizero  # `--help`: presets and groups (generated: python -m unizero_mt.config_doc)
  - _self_

hydra:
  run:
    dir: runs/${tasks.name}/nl${model.nlayer}_s${train.seed}_${run_stamp:%Y%m%d-%H%M%S}  # rank 0's time under torchrun
  sweep:
    dir: multirun/${now:%Y%m%d-%H%M%S}
    subdir: ${hydra.job.num}_nl${model.nlayer}_s${train.seed}
  job:
    chdir: false
