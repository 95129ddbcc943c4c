"""Entry point: `python -m unizero_mt.train tasks=atari8 model.nlayer=12`."""
from __future__ import annotations

import hydra
from omegaconf import DictConfig

from unizero_mt.hydra_app import CONFIG_DIR, to_typed


@hydra.main(config_path=CONFIG_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    typed = to_typed(cfg)
    print(f"config ok: {typed.tasks.name} ({len(typed.tasks.games)} games), nlayer={typed.model.nlayer}")


if __name__ == "__main__":
    main()
