"""The optional parts of the package (pyproject's extras) and the one line a missing one gives.

MinAtar games need ``minatar``, DMControl tasks ``dmc``, the analysis modules and notebooks ``analysis``.
Without one, training, a bench, an analysis command (``--help`` too) or a notebook ends in one line that
names the extra to install, and the commands exit 2, instead of a traceback from deep inside an import.
"""
from __future__ import annotations

import importlib
import sys
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext

# extra -> the modules it installs (import names), as pyproject.toml's [project.optional-dependencies]
EXTRAS = {
    "minatar": ("minatar",),
    "dmc": ("dm_control", "mujoco"),
    "analysis": ("sklearn", "matplotlib", "scipy", "threadpoolctl"),
}
NEEDED_BY = {"minatar": "MinAtar games", "dmc": "DMControl tasks", "analysis": "the analysis modules and notebooks"}


class MissingExtra(ModuleNotFoundError):
    """A module of an extra is not installed; the message says which extra installs it."""

    def _render_traceback_(self) -> list[str]:  # IPython (a notebook cell) shows this one line, no traceback
        return [f"{type(self).__name__}: {self}"]


def extra_of(module: str) -> str | None:
    """The extra that installs ``module`` (or a submodule of it), None for a module no extra installs."""
    top = module.split(".")[0]
    return next((extra for extra, modules in EXTRAS.items() if top in modules), None)


def missing(extra: str, module: str) -> MissingExtra:
    return MissingExtra(f"{NEEDED_BY[extra]} need the '{extra}' extra ({module} is not installed): "
                        f"pip install -e '.[{extra}]'", name=module)


def require(extra: str, *modules: str, command: str | None = None) -> None:
    """Import ``modules`` (all of ``extra``'s by default); MissingExtra naming the extra for the first that is not
    installed. With ``command`` (a module run as that command, e.g. ``analysis.curves``) it prints the one line
    and exits 2 instead: at the top of a module, before its optional imports, that covers ``--help`` too."""
    with exit_on_missing_extra() if command else nullcontext():
        for module in modules or EXTRAS[extra]:
            try:
                importlib.import_module(module)
            except ModuleNotFoundError as err:
                raise missing(extra, err.name or module) from None


def as_missing_extra(err: ModuleNotFoundError) -> MissingExtra | None:
    """``err`` as a MissingExtra when an extra installs the module it could not find, else None."""
    if isinstance(err, MissingExtra):
        return err
    extra = extra_of(err.name or "")
    return None if extra is None else missing(extra, err.name or "")


@contextmanager
def exit_on_missing_extra() -> Iterator[None]:
    """For a command's main: a missing extra's module prints ``error: <the extra to install>`` and exits 2; any
    other missing module is raised as it is."""
    try:
        yield
    except ModuleNotFoundError as err:
        found = as_missing_extra(err)
        if found is None:
            raise
        print(f"error: {found}", file=sys.stderr, flush=True)
        sys.exit(2)


def require_for_command(commands: dict[str, tuple[str, ...]], extra: str) -> None:
    """In a package's ``__init__``: when this process runs ``python -m <one of commands>``, import that command's
    modules of ``extra`` first (``require`` with ``command``), so that without them even ``--help`` is one line.
    Python imports the package before it runs the module, and before any of the module's own imports."""
    argv = list(getattr(sys, "orig_argv", []))
    command = argv[argv.index("-m") + 1] if "-m" in argv[:-1] else None
    if command in commands:
        require(extra, *commands[command], command=command)


def require_for_games(games: list[str]) -> None:
    """The extras a suite's games need (``minatar``, ``dmc``): MissingExtra for the first not installed."""
    from unizero_mt.tasks.registry import GAMES

    kinds = {GAMES[game].kind for game in games if game in GAMES}
    if "minatar" in kinds:
        require("minatar")
    if "dmc" in kinds:
        from unizero_mt.tasks.dmc import use_no_gl

        use_no_gl()  # before dm_control is imported (see tasks/dmc.py)
        require("dmc")
