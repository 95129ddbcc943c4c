"""Write the configuration reference and the training command's help from the code that defines them.

    python -m unizero_mt.config_doc           # rewrite docs/config.md and conf/hydra/help/unizero.yaml
    python -m unizero_mt.config_doc --check   # exit 1, naming the files, when either is out of date

Both are generated, never edited by hand: every key of ``unizero_mt/config.py``'s dataclasses with its
default, allowed values and description (the comment on the key's line, the comment block above it, the
enum members' comments), the paper's value where the paper gives one (``PAPER``), and every config group
and preset under ``conf/`` with the first comment of its file.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import io
import re
import sys
import textwrap
import tokenize
from enum import Enum
from pathlib import Path
from typing import Any

from omegaconf import MISSING, OmegaConf

from unizero_mt import config as config_module
from unizero_mt.tasks.registry import GAMES

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
DOC = ROOT / "docs" / "config.md"
HELP = CONF / "hydra" / "help" / "unizero.yaml"
COMMAND = "python -m unizero_mt.config_doc"

# The paper's values (UniZero, appendix B.4 table "UniZero Key Hyperparameters"; multitask: section 4.3 and
# appendix C), where the paper gives one for the key. MuZero w/ SSL's own table is conf/model_kind/muzero.yaml.
PAPER = {  # key: (the paper's name for it, its value)
    "env.frame_skip": ("Frame Skip", "4 (Atari)"),
    "env.clip_rewards": ("Reward Clipping", "true (Atari only)"),
    "env.dmc_action_repeat": ("Frame Skip (DMC)", "2"),
    "model.latent_dim": ("Latent State Dimension (D)", "768 (Atari, DMC); 64 (long-term)"),
    "model.nlayer": ("Number of Transformer Layers", "12 (multitask); 2 (single task); 4, 8, 12 in the scaling sweep"),
    "model.nhead": ("Number of Transformer Heads", "12 (multitask); 8 (single task, Atari, DMC); 4 (long-term)"),
    "model.encoder_channels": ("num_channel", "256 (multitask)"),
    "model.dropout": ("Dropout Rate", "0.1"),
    "model.simnorm_dim": ("SimNorm Dimension (V)", "8"),
    "model.simnorm_temperature": ("SimNorm Temperature", "1"),
    "model.support_bins": ("Reward/Value Bins", "101"),
    "search.num_simulations": ("Number of MCTS Simulations", "50"),
    "search.num_sampled_actions": ("Number of Sampled Actions (K)", "20 (DMC only)"),
    "search.c1": ("Coefficient c1", "1.25"),
    "search.c2": ("Coefficient c2", "19652"),
    "search.dirichlet_alpha": ("Dirichlet Noise (alpha)", "0.3"),
    "search.noise_weight": ("Dirichlet Noise Weight", "0.25"),
    "search.temperature": ("Temperature", "0.25"),
    "search.discount": ("Discount Factor", "0.997"),
    "search.infer_context": ("Inference Context Length (H_infer)", "4 (Atari, DMC); memory_length + 16 (long-term)"),
    "train.env_steps": ("Env Steps", "400k (multitask Atari); 100k (Atari 100k); 500k (DMC)"),
    "train.horizon": ("Training Context Length (H)", "10"),
    "train.task_batch_size": ("task_batch_size; Batch Size", "32 (multitask); batch 64 (single task)"),
    "train.td_steps": ("Temporal Difference (TD) Steps", "5"),
    "train.optimizer": ("Optimizer", "adamw"),
    "train.lr": ("Learning Rate", "1e-4"),
    "train.weight_decay": ("Weight Decay", "1e-4"),
    "train.grad_clip": ("Max Gradient Norm", "5"),
    "train.replay_ratio": ("Replay Ratio", "0.25"),
    "train.reanalyze_freq": ("Buffer Reanalyze Frequency", "1/50 (Atari); 0 (DMC, long-term)"),
    "train.target_momentum": ("Soft Target Update Momentum", "0.05"),
    "train.hard_update_interval": ("Hard Target Network Update Frequency", "100"),
    "train.latent_loss": ("eq. 3's next-latent term", "l2_sum (eq. 3 as written)"),
    "train.latent_coef": ("Next Latent State Loss Coefficient", "10"),
    "train.reward_coef": ("Reward Loss Coefficient", "1; 0.1 (DMC)"),
    "train.policy_coef": ("Policy Loss Coefficient", "1; 0.1 (DMC)"),
    "train.value_coef": ("Value Loss Coefficient", "0.5; 0.1 (DMC)"),
    "train.entropy_coef": ("Policy Entropy Coefficient", "1e-4"),
    "train.augmentation": ("Data Augmentation", "none"),
    "train.buffer_capacity": ("Replay Buffer Capacity", "1,000,000"),
}

INTRO = """\
What you do here: look up a key, its default and what it may be set to, then set it on the command line.
Every key has the paper's value as its default where the paper gives one (the "paper" column: its hyperparameter
table, appendix B.4, and its multitask section 4.3); where they differ, the description or the allowed values say
why. Print what a run would use, without running it:

```bash
python -m unizero_mt.train tasks=atari2 model.nlayer=4 train.lr=3e-4 --cfg job
```

- `key=value` sets a key, `group=option` picks a file of a config group (`tasks=atari26`), `+experiment=NAME`
  adds a preset. Later wins: the defaults below, `conf/config.yaml`, the groups, the preset, the command line.
  A DMControl task file pulls in `protocol/dmc`; `model.kind=muzero` brings `conf/model_kind/muzero.yaml`'s
  hyperparameters over groups and presets (a key given on the command line keeps its value).
- A bad value fails before any work, with exit code 2 and one line naming the key, e.g.
  `config error: model.nhead: 7 does not divide model.latent_dim=768`.
- `python -m unizero_mt.train --help` lists the presets and groups below.
"""


def _comments(source: str) -> dict[int, tuple[str, bool]]:
    """Line number -> (comment text, whether the line holds code before it)."""
    found: dict[int, tuple[str, bool]] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            row, col = tok.start
            code_before = bool(tok.line[:col].strip())
            found[row] = (tok.string.lstrip("#").strip(), code_before)
    return found


def _join(parts: list[str]) -> str:
    return " ".join(p for p in parts if p).strip()


def member_docs(source: str) -> dict[str, dict[str, str]]:
    """Class name -> attribute name -> description, for every class of ``source``.

    An attribute's description is the comment block right above it, then the comment on its line, then the
    comment lines right below that continue it (starting in lower case).
    """
    comments = _comments(source)
    docs: dict[str, dict[str, str]] = {}
    for node in ast.parse(source).body:
        if not isinstance(node, ast.ClassDef):
            continue
        stmts = [s for s in node.body if isinstance(s, (ast.AnnAssign, ast.Assign))]
        claimed: set[int] = set()
        entries: dict[str, str] = {}
        for i, stmt in enumerate(stmts):
            target = stmt.target if isinstance(stmt, ast.AnnAssign) else stmt.targets[0]
            if not isinstance(target, ast.Name):
                continue
            above: list[str] = []
            row = stmt.lineno - 1
            while row in comments and not comments[row][1] and row not in claimed:
                above.insert(0, comments[row][0])
                row -= 1
            own = [comments[r][0] for r in range(stmt.lineno, (stmt.end_lineno or stmt.lineno) + 1)
                   if r in comments and comments[r][1]]
            below: list[str] = []
            if own:
                row = (stmt.end_lineno or stmt.lineno) + 1
                next_start = stmts[i + 1].lineno if i + 1 < len(stmts) else row
                while row < next_start and row in comments and not comments[row][1] \
                        and comments[row][0][:1].islower():
                    below.append(comments[row][0])
                    claimed.add(row)
                    row += 1
            entries[target.id] = _join([_sentence(_join(own + below)), _sentence(_join(above))])
        docs[node.name] = entries
    return docs


def _sentence(text: str) -> str:
    """``text`` ending in a full stop (a comment is often a fragment: "per task")."""
    return text if not text or text.endswith((".", "!", "?")) else f"{text}."


def _fmt(value: Any) -> str:
    if isinstance(value, Enum):
        return str(value.value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if value and abs(value) < 1e-3:
            mantissa, exponent = f"{value:e}".split("e")
            return f"{float(mantissa):g}e{int(exponent)}"
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def _default_sources(source: str) -> dict[tuple[str, str], str]:
    """(class, field) -> the default's source text where it is an arithmetic expression (``1 / 50``)."""
    found = {}
    for node in ast.parse(source).body:
        if isinstance(node, ast.ClassDef):
            for stmt in node.body:
                if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) \
                        and isinstance(stmt.value, ast.BinOp):
                    found[(node.name, stmt.target.id)] = ast.unparse(stmt.value).replace(" ", "")
    return found


def _enum_type(annotation: Any) -> type[Enum] | None:
    found = getattr(config_module, str(annotation), None)
    return found if isinstance(found, type) and issubclass(found, Enum) else None


def _allowed(key: str, annotation: str, enum: type[Enum] | None, docs: dict[str, dict[str, str]]) -> str:
    if enum is not None:
        members = docs.get(enum.__name__, {})
        return "<br>".join(f"`{m.value}`" + (f": {_cell(members[m.name])}" if members.get(m.name) else "") for m in enum)
    if annotation == "bool":
        return "`true` \\| `false`"
    if key in getattr(config_module, "_POSITIVE_INTS", ()):
        return "integer > 0"
    if key in getattr(config_module, "_POSITIVE_FLOATS", ()):
        return "number > 0"
    if key in getattr(config_module, "_UNIT_INTERVAL", ()):
        return "number in [0, 1]"
    return {"int": "integer", "float": "number", "str": "string"}.get(annotation, annotation.replace("|", "\\|"))


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _leaves(prefix: str, obj: Any) -> list[tuple[str, Any, dataclasses.Field]]:
    """(dotted key, owning dataclass instance, field) of every non-dataclass field under ``obj``, nested ones
    (e.g. ``train.health``) flattened in place."""
    out = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out += _leaves(f"{prefix}.{f.name}", value)
        else:
            out.append((f"{prefix}.{f.name}", obj, f))
    return out


def key_tables() -> str:
    """One table per part of ``Config``: key, default, paper, allowed values, description."""
    source = Path(config_module.__file__).read_text()
    docs = member_docs(source)
    expressions = _default_sources(source)
    out = []
    for part in dataclasses.fields(config_module.Config):
        cls = part.default_factory()  # type: ignore[misc]
        doc = (type(cls).__doc__ or "").strip()
        dataclass_doc = "" if doc.startswith(f"{type(cls).__name__}(") else doc
        out.append(f"### `{part.name}`\n")
        if dataclass_doc:
            out.append(" ".join(dataclass_doc.split()) + "\n")
        out.append("| key | default | paper | allowed | description |\n| --- | --- | --- | --- | --- |")
        for key, cls, f in _leaves(part.name, cls):
            value = getattr(cls, f.name)
            default = "required" if value is MISSING else _fmt(value)
            if (type(cls).__name__, f.name) in expressions:
                default += f" ({expressions[(type(cls).__name__, f.name)]})"
            enum = _enum_type(f.type)
            text = docs.get(type(cls).__name__, {}).get(f.name, "")
            if not text and enum is not None and enum.__doc__ and not enum.__doc__.startswith("An enumeration"):
                text = enum.__doc__
            name, paper = PAPER.get(key, ("", ""))
            if not text and name:
                text = f"The paper's {name}."
            allowed = _allowed(key, str(f.type), enum, docs)
            out.append(f"| `{key}` | `{default}` | {_cell(paper)} | {allowed} | {_cell(text)} |")
        out.append("")
    return "\n".join(out)


# ---- conf/: groups and presets ----

def header(path: Path) -> str:
    """The first comment paragraph of a config file (``# @package`` lines left out)."""
    lines = []
    for line in path.read_text().splitlines():
        if not line.startswith("#"):
            break
        text = line.lstrip("#").strip()
        if text.startswith("@package"):
            continue
        if not text:
            if lines:
                break
            continue
        lines.append(text)
    return " ".join(lines)


def first_sentence(text: str) -> str:
    match = re.search(r"(?<=[.!?])\s+(?=[A-Z`(])", text)
    return text[:match.start()] if match else text


def groups() -> dict[str, list[Path]]:
    """Config group -> its option files, the groups a user picks from (Hydra's own under hydra/ left out)."""
    found: dict[str, list[Path]] = {}
    for folder in sorted(p for p in CONF.iterdir() if p.is_dir() and p.name != "hydra"):
        found[folder.name] = sorted(folder.glob("*.yaml"))
    found["hydra/launcher"] = sorted((CONF / "hydra" / "launcher").glob("*.yaml"))
    return found


def default_choices() -> dict[str, str]:
    choices = {}
    for entry in OmegaConf.to_container(OmegaConf.load(CONF / "config.yaml")).get("defaults", []):
        if isinstance(entry, dict):
            for key, value in entry.items():
                if not key.startswith("override "):
                    choices[key] = str(value)
    return choices


def _games(path: Path) -> list[str]:
    return list(OmegaConf.load(path).get("games", []))


GROUP_USE = {
    "tasks": "`tasks=NAME`: which games one model trains on",
    "model": "`model=NAME`: the world model's size",
    "experiment": "`+experiment=NAME`: a preset over the groups (a CPU preset, a learning check, a study)",
    "protocol": "pulled in by the task files that need it; not chosen on the command line",
    "model_kind": "applied whenever `model.kind` names it; not chosen on the command line",
    "hydra/launcher": "`-m hydra/launcher=NAME`: where a Hydra multirun starts its jobs",
}

KIND_NAMES = {"atari": "Atari", "minatar": "MinAtar", "dmc": "DMControl", "visual_match": "VisualMatch"}


def _single_task_files(files: list[Path]) -> dict[str, list[str]]:
    by_kind: dict[str, list[str]] = {}
    for path in files:
        games = _games(path)
        if len(games) == 1 and path.stem not in ("visual_match",):
            by_kind.setdefault(KIND_NAMES[GAMES[games[0]].kind], []).append(path.stem)
    return by_kind


def groups_section() -> str:
    choices = default_choices()
    out = ["## Config groups and presets\n", "| group | option | what it is |", "| --- | --- | --- |"]
    for group, files in groups().items():
        for path in files:
            games = _games(path) if group == "tasks" else []
            if group == "tasks" and len(games) == 1 and path.stem != "visual_match":
                continue
            default = " (default)" if choices.get(group) == path.stem else ""
            text = header(path) + (f" Games: {', '.join(games)}." if len(games) > 1 and len(games) <= 8 else
                                   f" {len(games)} games." if games else "")
            out.append(f"| `{group}` | `{path.stem}`{default} | {_cell(text)} |")
    out.append("")
    out.append("Single-task files (`tasks=NAME`; one game, minimal action set for Atari and MinAtar, "
               "used by `launch.sweep --single-task`):\n")
    for kind, names in _single_task_files(groups()["tasks"]).items():
        out.append(f"- {kind}: " + ", ".join(f"`{n}`" for n in names))
    out.append("")
    return "\n".join(out)


def lists_section() -> str:
    resumable = ", ".join(f"`{k}`" + (".*" if "." not in k else "") for k in config_module.RESUMABLE_KEYS)
    removed = "\n".join(f"- `{k}` {v}" for k, v in config_module.REMOVED_KEYS.items())
    return (f"## Keys a resumed run may change\n\n{resumable}. A change to any other key is refused with one line "
            f"listing the keys (docs/runs.md).\n\n## Removed keys\n\nSetting one is an error that says what to set "
            f"instead:\n\n{removed}\n")


def render_doc() -> str:
    return (f"# Configuration\n\n<!-- Generated by `{COMMAND}` from unizero_mt/config.py and conf/; edit those and "
            f"rerun it. -->\n\n{INTRO}\n{groups_section()}\n## Keys\n\n{key_tables()}\n{lists_section()}")


def render_help() -> str:
    """conf/hydra/help/unizero.yaml: Hydra's help template with the presets and groups described."""
    choices = default_choices()
    lines = ["unizero_mt.train: train one UniZero or MuZero world model on one or many tasks, with batched MCTS.",
             "",
             "Usage: python -m unizero_mt.train [group=option ...] [+experiment=PRESET] [key=value ...] [--cfg job]",
             "  python -m unizero_mt.train +experiment=smoke          a small run on a CPU, a few minutes",
             "  python -m unizero_mt.train tasks=atari8 model.nlayer=12   the paper's multitask setting",
             "  python -m unizero_mt.train tasks=atari2 --cfg job     print the resolved config, run nothing",
             "",
             "== Presets (+experiment=NAME) =="]
    wrap = textwrap.TextWrapper(width=110, initial_indent="", subsequent_indent=" " * 18)
    for path in groups()["experiment"]:
        lines.append(wrap.fill(f"  {path.stem:<15} {first_sentence(header(path)).replace('`', '')}"))
    lines += ["", "== Config groups (group=option) =="]
    for group, files in groups().items():
        if group == "experiment":
            continue
        default = f" Default: {choices[group]}." if group in choices else ""
        lines.append(wrap.fill(f"  {group:<15} {re.sub('`', '', GROUP_USE.get(group, ''))}.{default}"))
        if group == "tasks":
            suites = [p.stem for p in files if len(_games(p)) > 1]
            lines.append(wrap.fill(f"  {'':<15} Suites: {', '.join(suites)}; one file per game or DMControl task "
                                   "(tasks=pong, tasks=cartpole_swingup, ...)."))
    lines += ["", "All options:", "", "$APP_CONFIG_GROUPS", "",
              "== Keys ==",
              "Every key, its default, the paper's value and what it may be: docs/config.md. Set one with key=value;",
              "a bad value stops the run before any work (exit 2) with a line naming the key. Run folders, resume",
              "and exit codes: docs/runs.md.", "",
              "== Flags ==",
              "  --cfg job       print the resolved config and exit (--cfg all adds Hydra's own)",
              "  -m, --multirun  one job per combination of comma-separated values (model.nlayer=4,8,12)",
              "  --info          Hydra's view: config search path, defaults tree, plugins",
              "  --hydra-help    every Hydra flag"]
    text = "\n".join(lines)
    assert "${" not in text, "a conf/ header holds an interpolation, which the help template would resolve"
    template = textwrap.indent(text, "  ", lambda line: True).rstrip()
    return (f"# Generated by `{COMMAND}` from conf/ (`python -m unizero_mt.train --help`); edit the config files'\n"
            f"# first comments or unizero_mt/config_doc.py and rerun it. Selected in conf/config.yaml.\n"
            "app_name: unizero_mt.train\nheader: ''\nfooter: ''\ntemplate: |-\n"
            + "\n".join(line.rstrip() for line in template.splitlines()) + "\n")


def outputs() -> dict[Path, str]:
    return {DOC: render_doc(), HELP: render_help()}


def stale() -> list[Path]:
    return [path for path, text in outputs().items() if not path.is_file() or path.read_text() != text]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=COMMAND, description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when a generated file is out of date")
    args = parser.parse_args(argv)
    if args.check:
        old = stale()
        for path in old:
            print(f"{path.relative_to(ROOT)} is out of date: run `{COMMAND}`", file=sys.stderr)
        return 1 if old else 0
    for path, text in outputs().items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
