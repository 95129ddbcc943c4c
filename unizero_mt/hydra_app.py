"""Hydra plumbing shared by the entry points: schema registration and user-error reporting."""
from __future__ import annotations

import sys
from pathlib import Path

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from unizero_mt.config import Config, ConfigError, validate

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")

ConfigStore.instance().store(name="base_config", node=Config)


def to_typed(cfg: DictConfig) -> Config:
    """Resolve and validate; a user error exits 2 with one line naming the key."""
    try:
        typed: Config = OmegaConf.to_object(cfg)  # type: ignore[assignment]
        validate(typed)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        sys.exit(2)
    return typed


def compose(overrides: list[str]) -> Config:
    """The typed config that `python -m unizero_mt.train <overrides>` would run (for launchers and notebooks)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return to_typed(hydra_compose(config_name="config", overrides=list(overrides)))


def user_error_line(err: Exception) -> str:
    """One line naming the key (or the missing config option) of a Hydra/OmegaConf user error."""
    from hydra.errors import MissingConfigException

    cause = err.__cause__ or err
    first = str(cause).strip().splitlines()[0]
    if isinstance(err, MissingConfigException):
        text = str(err).split("Config search path:")[0]
        options = [line.strip() for line in text.splitlines() if line.startswith("\t")]
        missing = first.removeprefix("In 'config': ")
        return f"{missing}; available: {', '.join(options)}"
    key = getattr(cause, "full_key", None)
    return f"{key}: {first}" if key else first


def preflight(argv: list[str]) -> None:
    """Compose a single run's config before Hydra starts, so a user error is one line and exit 2.

    Multirun, ``--cfg`` and other flags go straight to Hydra.
    """
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if any(arg.startswith("-") for arg in argv):
        return
    try:
        compose(argv)
    except (HydraException, OmegaConfBaseException) as err:
        print(f"config error: {user_error_line(err)}", file=sys.stderr)
        sys.exit(2)
