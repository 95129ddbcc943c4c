"""Hydra plumbing shared by the entry points: schema registration and user-error reporting."""
from __future__ import annotations

import dataclasses
import difflib
import os
import sys
import time
import typing
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from unizero_mt.config import REMOVED_KEYS, Config, ConfigError, ModelKind, validate
from unizero_mt.distributed import RUN_STAMP_ENV

CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")

ConfigStore.instance().store(name="base_config", node=Config)
# `${plus:a,b}` = a + b, for keys derived from others (conf/experiment/visual_match.yaml: H = memory_length + 16).
OmegaConf.register_new_resolver("plus", lambda a, b: a + b, replace=True)


def run_stamp(pattern: str) -> str:
    """``${run_stamp:%Y%m%d-%H%M%S}``: the run's start time, rank 0's under torchrun
    (``distributed.agree_run_stamp``), else now."""
    stamp = os.environ.get(RUN_STAMP_ENV)
    return datetime.fromtimestamp(float(stamp) if stamp else time.time()).strftime(pattern)


OmegaConf.register_new_resolver("run_stamp", run_stamp, use_cache=True, replace=True)


def override_keys(overrides: Sequence[str]) -> set[str]:
    """The dotted keys that command-line ``overrides`` set (``+``/``~`` stripped; group choices included)."""
    return {o.lstrip("+~").split("=", 1)[0] for o in overrides}


PAPER_RECIPE = "paper"


def kind_recipe_values(kind: str, recipe: str, single_task: bool) -> dict:
    """The dotted keys and values of ``conf/model_kind/<kind>.yaml``'s recipe: the paper's, then the named one's
    over them ({} for a kind without a file, which has the paper recipe alone)."""
    path = Path(CONFIG_DIR) / "model_kind" / f"{kind}.yaml"
    recipes = OmegaConf.to_container(OmegaConf.load(path).recipes) if path.is_file() else {PAPER_RECIPE: {}}
    if recipe not in recipes:
        raise ConfigError("train.recipe", f"model.kind={kind} has no recipe {recipe!r}; known: {', '.join(recipes)}")
    values: dict = {}
    for name in dict.fromkeys([PAPER_RECIPE, recipe]):
        values.update(recipes[name].get("all", {}))
        if single_task:
            values.update(recipes[name].get("single_task", {}))
    return values


def apply_kind_preset(cfg: DictConfig, overrides: Sequence[str]) -> DictConfig:
    """The model kind's recipe (``kind_recipe_values`` of ``train.recipe``) over ``cfg``'s values, except for the
    keys the command line sets (those keep their values): the hyperparameters that come with a model kind."""
    given = override_keys(overrides)
    values = kind_recipe_values(ModelKind(cfg.model.kind).value, str(cfg.train.recipe), len(cfg.tasks.games) == 1)
    for key, value in values.items():
        if not any(key == g or key.startswith(f"{g}.") for g in given):
            OmegaConf.update(cfg, key, value, merge=False)
    return cfg


def to_typed(cfg: DictConfig, overrides: Sequence[str] = ()) -> Config:
    """Apply the model kind's preset (``apply_kind_preset``), resolve and validate; a user error exits 2 with one
    line naming the key."""
    try:
        typed: Config = OmegaConf.to_object(apply_kind_preset(cfg, overrides))  # type: ignore[assignment]
        validate(typed)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        sys.exit(2)
    return typed


def check_removed_keys(overrides: Sequence[str]) -> None:
    """A removed key on the command line exits 2 with one line saying what to set instead (``REMOVED_KEYS``)."""
    for key in sorted(override_keys(overrides) & REMOVED_KEYS.keys()):
        print(f"config error: {ConfigError(key, REMOVED_KEYS[key])}", file=sys.stderr)
        sys.exit(2)


def schema_keys(node: type = Config, prefix: str = "") -> set[str]:
    """Every dotted key of the config schema (``Config``'s dataclass fields), e.g. ``train.lr``."""
    keys: set[str] = set()
    for f in dataclasses.fields(node):
        kind = node.__dataclass_fields__[f.name].type
        sub = typing.get_type_hints(node)[f.name] if isinstance(kind, str) else kind
        if dataclasses.is_dataclass(sub):
            keys |= schema_keys(sub, f"{prefix}{f.name}.")  # type: ignore[arg-type]
        else:
            keys.add(f"{prefix}{f.name}")
    return keys


def config_groups() -> set[str]:
    """The config groups an override may choose from (``tasks=atari8``, ``+experiment=smoke``): conf/'s folders."""
    return {p.name for p in Path(CONFIG_DIR).iterdir() if p.is_dir() and p.name != "hydra"}


def unknown_key(key: str) -> ConfigError:
    """The error for an override of a key the schema lacks, naming the nearest key it has."""
    known = sorted(schema_keys())
    near = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    hint = f"did you mean {near[0]}?" if near else "`python -m unizero_mt.train --cfg job` lists every key"
    return ConfigError(key, f"not a config key; {hint}")


def check_override_keys(overrides: Sequence[str]) -> None:
    """Refuse an override of a key the schema lacks, with ``+`` or without: Hydra appends a ``+`` key to the
    config, and the typed config then drops it without a word, so a typo would train with the default."""
    known, groups = schema_keys(), config_groups()
    for override in overrides:
        key = override.lstrip("+~").split("=", 1)[0]
        if _is_hydra_key(override) or key in known or key.split("@")[0].split("/")[0] in groups:
            continue
        raise unknown_key(key)


def compose(overrides: list[str]) -> Config:
    """The typed config that `python -m unizero_mt.train <overrides>` would run (for launchers and notebooks);
    ConfigError for an override of an unknown key."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    check_removed_keys(overrides)
    check_override_keys(overrides)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return to_typed(hydra_compose(config_name="config", overrides=list(overrides)), overrides)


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


def _is_hydra_key(override: str) -> bool:
    key = override.lstrip("+~").split("=", 1)[0]
    return key == "hydra" or key.startswith(("hydra.", "hydra/"))


def _sweep_jobs(overrides: list[str]) -> list[list[str]]:
    """The overrides of every job a basic multirun sweep over ``overrides`` would launch."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides([o for o in overrides if not _is_hydra_key(o)])
    return BasicSweeper.split_arguments(parsed, None)[0]


def _fail(message: str) -> None:
    print(f"config error: {' '.join(message.split())}", file=sys.stderr)
    sys.exit(2)


def preflight(argv: list[str]) -> None:
    """Compose every job's config before Hydra starts (each job of a ``-m`` sweep), and check that
    the output folder can be written, so a user error is one line and exit 2.

    Other flags (``--cfg``, ``--info``, ...) go straight to Hydra.
    """
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from unizero_mt.run_files import RunFolderError
    from unizero_mt.run_folder import RunFolder

    flags = {arg for arg in argv if arg.startswith("-")}
    if flags - {"-m", "--multirun"}:
        return
    overrides = [arg for arg in argv if not arg.startswith("-")]
    try:
        for job in _sweep_jobs(overrides) if flags else [overrides]:
            compose([o for o in job if not _is_hydra_key(o)])
    except (HydraException, OmegaConfBaseException) as err:
        _fail(user_error_line(err))
    except ConfigError as err:
        _fail(str(err))
    key = "hydra.sweep.dir" if flags else "hydra.run.dir"
    for override in overrides:
        name, _, value = override.partition("=")
        if name == key and "${" not in value:
            try:
                RunFolder(value).create()
            except RunFolderError as err:
                _fail(f"{key}: {err}")
