"""Every `python -m ...` command in README.md and docs/*.md still works, so a renamed key or module fails here.

- `python -m unizero_mt.train ...` (also under torchrun, and each job of a `-m` sweep) composes and validates
  as `--cfg job` would, its `hydra.*` overrides included; so do the Hydra overrides after `--` of
  `bench collect` and `bench train`, which compose them on their own.
- Any other `python -m MODULE [subcommand] ...` of this project names a module that answers `--help` with exit
  0 (`MODULE subcommand --help` where the command has one); a third-party module (pytest, venv) must exist.

Commands are read from fenced code blocks (continued lines joined, comments dropped, simple `for` loops
expanded) and from inline code spans.
"""
from __future__ import annotations

import contextlib
import importlib.util
import io
import itertools
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRAIN = "unizero_mt.train"
COMPOSED_BENCHES = ("collect", "train")  # benches whose overrides after `--` are a whole config of their own
LAUNCHERS = ("python", "python3", "torchrun")
RUN_DIRS = ("hydra.run.dir=", "hydra.sweep.dir=")
SAME_CONFIG = (*RUN_DIRS, "train.seed=")  # commands that differ only in these compose alike: composed once
PACKAGES = ("unizero_mt", "analysis", "launch")  # this project's; their modules must answer --help


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _shell_commands(block: str) -> list[str]:
    """The commands of a shell block: continued lines joined, comments dropped, `for` loops expanded."""
    text = block.replace("\\\n", " ")
    loops = dict(re.findall(r"for (\w+) in ([^;]+); do", text))
    commands = []
    for line in text.splitlines():
        line = re.sub(r"(^|\s)#.*$", "", line)
        for part in re.split(r"&&|;", line):
            part = " ".join(part.split())
            names = [n for n in loops if re.search(rf"\$\{{?{n}\b", part)]
            for values in itertools.product(*(loops[n].split() for n in names)):
                expanded = part
                for name, value in zip(names, values):
                    expanded = re.sub(rf"\$\{{?{name}\}}?", value, expanded)
                commands.append(expanded)
    return commands


def doc_commands() -> list[tuple[str, str]]:
    """(where, command) for every command that runs a Python module, in every doc."""
    found = []
    for path in doc_files():
        text = path.read_text()
        where = path.relative_to(ROOT).as_posix()
        blocks = re.findall(r"^```[a-z]*\n(.*?)^```", text, flags=re.S | re.M)
        for block in blocks:
            found += [(where, c) for c in _shell_commands(block) if re.search(r"\s-m\s", f" {c} ")]
        prose = re.sub(r"^```[a-z]*\n.*?^```", "", text, flags=re.S | re.M)
        for span in re.findall(r"`([^`]+)`", prose):
            span = " ".join(span.split())
            if re.search(r"(^|\s)(python3?|torchrun)\s.*-m\s", span):
                found.append((where, span))
    return found


def module_call(command: str) -> tuple[str, list[str]] | None:
    """(module, its arguments) of a command that runs `python -m MODULE` or `torchrun ... -m MODULE`."""
    tokens = shlex.split(command)
    for i, token in enumerate(tokens):
        if token in LAUNCHERS:
            rest = tokens[i + 1:]
            for j, arg in enumerate(rest[:-1]):
                if arg == "-m":
                    return rest[j + 1], rest[j + 2:]
                if token != "torchrun" and not arg.startswith("-"):
                    break
    return None


def train_jobs(args: list[str]) -> list[list[str]]:
    """The override lists a training command runs: one, or for a `-m` sweep enough of its jobs that every swept
    value is composed once."""
    from unizero_mt.hydra_app import _is_hydra_key, _sweep_jobs

    multirun = any(a in ("-m", "--multirun") for a in args)
    overrides, skip = [], False
    for arg in args:
        if skip:
            skip = False
        elif arg in ("--cfg", "-c", "--package", "-p"):
            skip = True
        elif not arg.startswith("-") and arg != "...":  # `...`: "and any other overrides"
            overrides.append(arg)
    if not multirun:
        return [overrides]
    hydra_keys = [o for o in overrides if _is_hydra_key(o)]
    jobs, seen = [], set()
    for job in _sweep_jobs(overrides):  # enough jobs that every swept value is composed once
        if set(job) - seen:
            jobs.append(job + hydra_keys)
            seen |= set(job)
    return jobs


def compose_cases() -> list[tuple[str, str, list[str]]]:
    """(where, command, arguments) for every documented command that composes a config: a training command's
    arguments, or the overrides after `--` of a bench that composes them on their own."""
    cases = []
    for where, command in doc_commands():
        call = module_call(command)
        if call is None:
            continue
        module, args = call
        if module == TRAIN and not {"--help", "-h", "--hydra-help"} & set(args):
            cases.append((where, command, args))
        elif module == "unizero_mt.bench" and args[:1] and args[0] in COMPOSED_BENCHES and "--" in args:
            cases.append((where, command, args[args.index("--") + 1:]))
    return cases


def help_cases() -> dict[tuple[str, ...], list[str]]:
    """argv (module and leading subcommand words) -> where the docs use it, for every module but training."""
    cases: dict[tuple[str, ...], list[str]] = {}
    for where, command in doc_commands():
        call = module_call(command)
        if call is None or call[0] == TRAIN:
            continue
        module, args = call
        words = list(itertools.takewhile(lambda a: re.fullmatch(r"[a-z][a-z0-9_]*", a) is not None, args))
        cases.setdefault((module, *words[:1]), []).append(f"{where}: {command}")
    return cases


def test_the_docs_show_commands_of_every_kind():
    cases = compose_cases()
    assert len(cases) > 40 and {w for w, _, _ in cases} >= {"README.md", "docs/cluster.md", "docs/learning.md"}
    assert any("hydra/launcher=slurm" in args for _, _, args in cases)  # a multirun line, with its launcher
    assert ("launch.sweep",) in help_cases() and ("unizero_mt.bench", "collect") in help_cases()


def test_shell_blocks_are_read_as_a_shell_would():
    block = "for k in a b; do\n  python -m unizero_mt.train x=$k \\\n    y=${k}_s1  # comment\ndone\n"
    assert [c for c in _shell_commands(block) if "python" in c] == ["python -m unizero_mt.train x=a y=a_s1",
                                           "python -m unizero_mt.train x=b y=b_s1"]
    assert module_call("OMP_NUM_THREADS=1 python -m launch.study run --sweep-dir s") == \
        ("launch.study", ["run", "--sweep-dir", "s"])
    assert module_call("torchrun --nproc_per_node=2 -m unizero_mt.train tasks=atari2")[0] == TRAIN
    assert module_call("python script.py -m x") is None


def test_every_documented_training_command_composes():
    """What `--cfg job` checks, in process: the groups and keys exist, the values validate."""
    from hydra import compose, initialize_config_dir

    from unizero_mt.hydra_app import CONFIG_DIR, _is_hydra_key, check_removed_keys, to_typed

    failures, seen = [], set()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        for where, command, args in compose_cases():
            printed = io.StringIO()
            try:
                with contextlib.redirect_stderr(printed):
                    jobs = train_jobs(args)
                for overrides in jobs:
                    key = tuple(o for o in overrides if not o.startswith(SAME_CONFIG))
                    if key in seen:
                        continue
                    seen.add(key)
                    job = [o for o in overrides if not _is_hydra_key(o)]
                    with contextlib.redirect_stderr(printed):  # a config error: one line, then exit 2
                        check_removed_keys(job)
                        to_typed(compose(config_name="config", overrides=job), job)
                        # Hydra's own keys: a launcher and its options must exist (any run or sweep dir is fine)
                        if any(_is_hydra_key(o) and not o.startswith(RUN_DIRS) for o in overrides):
                            compose(config_name="config", overrides=overrides, return_hydra_config=True)
            except (Exception, SystemExit) as err:
                failures.append(f"{where}: {command}\n    {type(err).__name__}: {err} {printed.getvalue().strip()}")
    assert not failures, "documented training commands that do not compose:\n" + "\n".join(failures)


HELP_PROBE = r"""
import contextlib, io, json, runpy, sys
codes = {}
for argv in json.loads(sys.argv[1]):
    sys.argv = [argv[0], *argv[1:], "--help"]
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            runpy.run_module(argv[0], run_name="__main__", alter_sys=True)
        codes[" ".join(argv)] = "returned without exiting: --help ignored?"
    except SystemExit as end:
        codes[" ".join(argv)] = end.code or 0 if out.getvalue().strip() else "exit 0 but printed nothing"
    except BaseException as err:
        codes[" ".join(argv)] = f"{type(err).__name__}: {err}"
print(json.dumps(codes))
"""


def test_every_other_documented_module_answers_help():
    """One interpreter for all of the project's modules (torch is imported once): each must exit 0 and print its
    usage. Other modules (pytest, venv) need only exist."""
    cases = help_cases()
    others = [argv for argv in cases if argv[0].split(".")[0] not in PACKAGES]
    assert [argv[0] for argv in others if importlib.util.find_spec(argv[0]) is None] == []
    cases = {argv: used for argv, used in cases.items() if argv not in others}
    done = subprocess.run([sys.executable, "-c", HELP_PROBE, json.dumps([list(argv) for argv in cases])],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    codes = json.loads(done.stdout.strip().splitlines()[-1])
    failures = [f"{argv} --help: {codes[' '.join(argv)]}\n    used in {cases[argv][0]}"
                for argv in cases if codes[" ".join(argv)] != 0]
    assert not failures, "documented modules that do not answer --help:\n" + "\n".join(failures)


@pytest.mark.parametrize("path", doc_files(), ids=lambda p: p.name)
def test_docs_name_no_missing_page(path):
    """Links and mentions of docs/<page>.md point at pages that exist."""
    text = path.read_text()
    names = set(re.findall(r"docs/([A-Za-z0-9_]+\.md)", text))
    names |= {m for m in re.findall(r"\]\(([A-Za-z0-9_]+\.md)\)", text)} if path.parent.name == "docs" else set()
    assert [n for n in sorted(names) if not (ROOT / "docs" / n).is_file()] == []
