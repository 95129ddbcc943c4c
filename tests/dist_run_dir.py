"""The run folder each torchrun rank resolves from conf/config.yaml, rank 1 starting a second later.

``python -m torch.distributed.run --nproc_per_node=2 tests/dist_run_dir.py OUT``: each rank runs what
``python -m unizero_mt.train`` runs before Hydra names the folder, then writes the resolved
``hydra.run.dir`` to OUT/rank_<r>.txt (``test_distributed.py`` compares them).
"""
import os
import sys
import time
from pathlib import Path

from hydra import compose, initialize_config_dir

from unizero_mt.distributed import agree_run_stamp
from unizero_mt.hydra_app import CONFIG_DIR


def main() -> None:
    out, rank = Path(sys.argv[1]), int(os.environ["RANK"])
    if rank == 1:
        time.sleep(1.1)  # always across a second boundary from rank 0
    agree_run_stamp()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["tasks=atari2"], return_hydra_config=True)
    (out / f"rank_{rank}.txt").write_text(str(cfg.hydra.run.dir))


if __name__ == "__main__":
    main()
