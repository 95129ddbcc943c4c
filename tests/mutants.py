"""A catalogue of small learning defects, each of which the fast tests must catch.

Run it from the repository root::

    nice -n 15 python tests/mutants.py              # every mutant (about 4 minutes on 2 cores)
    python tests/mutants.py --list                  # the catalogue
    python tests/mutants.py --only actor_on_frozen_copy packed_weights_stale_after_fused_step

or through pytest, behind the ``mutants`` marker (excluded from the default run): ``pytest -m mutants``.

The working tree (without .git, .venv and run folders) is copied once to a scratch directory. Each mutant
edits a few lines of one module there, found by short anchors (exact text); the tests named for it run
with PYTHONPATH pointing at the copy; the module is restored before the next mutant. A mutant is killed
when its tests fail, and the first test that failed is printed. An anchor that is not in the module
(exactly as often as the edit expects) is reported as "anchor missing": the code moved, and the mutant
must be rewritten to follow it. Before the mutants, the same tests run on the unchanged copy and must
pass. Exit status: 0 when every mutant is killed, 1 when one survives, 2 when an anchor is missing or
the unchanged copy fails.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parent.parent
SKIP = {".git", ".venv", "runs", "outputs", "multirun", "__pycache__", ".pytest_cache", ".mypy_cache",
        ".ruff_cache", ".ipynb_checkpoints"}

UZ = "tests/test_invariants_unizero.py"
MZ = "tests/test_invariants_muzero.py"
ACT = "tests/test_invariants_acting.py"
GPU = "tests/test_invariants_cuda.py"


@dataclass(frozen=True)
class Edit:
    anchor: str  # exact text in the module
    replacement: str
    count: int = 1  # occurrences the anchor must have (0: one or more, all replaced)


@dataclass(frozen=True)
class Mutant:
    name: str
    defect: str
    module: str  # path from the repository root
    edits: tuple[Edit, ...]
    tests: tuple[str, ...]  # pytest paths or node ids that must catch it


def edit(anchor: str, replacement: str, count: int = 1) -> Edit:
    return Edit(anchor, replacement, count)


LEARNER = "unizero_mt/learn/learner.py"
MUZERO_LEARNER = "unizero_mt/learn/muzero_learner.py"

CATALOGUE: tuple[Mutant, ...] = (
    Mutant("unizero_policy_target_shifted", "UniZero's policy target taken one step later", LEARNER,
           (edit("policy_target=w.policy[:, :h]", "policy_target=w.policy[:, 1:h + 1]"),),
           (f"{UZ}::test_every_term_is_computed_against_its_own_steps_target",)),
    Mutant("unizero_reward_target_shifted", "UniZero's reward target taken one step later", LEARNER,
           (edit("reward_target=support.two_hot(w.rewards[:, :h])",
                 "reward_target=support.two_hot(w.rewards[:, 1:h + 1])"),),
           (f"{UZ}::test_every_term_is_computed_against_its_own_steps_target",)),
    Mutant("unizero_value_target_zeroed", "UniZero's value target replaced by zero", LEARNER,
           (edit("value_target=support.two_hot(values)", "value_target=support.two_hot(values * 0)"),),
           (f"{UZ}::test_every_term_is_computed_against_its_own_steps_target",)),
    Mutant("unizero_latent_target_shifted", "UniZero's next-latent target taken one row later", LEARNER,
           (edit("target_latents = encoded[:, :h]", "target_latents = encoded[:, 1:h + 1]"),),
           (f"{UZ}::test_every_term_is_computed_against_its_own_steps_target",)),
    Mutant("continuous_root_actions_shifted", "the continuous policy loss weighs the next step's root samples",
           LEARNER, (edit("root_actions=w.root_actions[:, :h]", "root_actions=w.root_actions[:, 1:h + 1]"),),
           (f"{UZ}::test_continuous_policy_term_weighs_each_steps_own_root_samples",)),
    Mutant("unizero_value_bootstrap_from_online", "UniZero's n-step values bootstrap from the online model",
           LEARNER, (edit("encoded = self.target.encode(w.frames[:, 1:h + n]", "encoded = self.model.encode("
                          "w.frames[:, 1:h + n]"),
                     edit("value_logits = self.target.forward_values(encoded[:, n - 1",
                          "value_logits = self.model.forward_values(encoded[:, n - 1"),),
           (f"{UZ}::test_value_bootstrap_comes_from_the_target_network",)),
    Mutant("muzero_policy_target_shifted", "MuZero's policy target taken one step later", MUZERO_LEARNER,
           (edit("policy_target=w.policy[:, :h]", "policy_target=w.policy[:, 1:h + 1]"),),
           (f"{MZ}::test_every_term_is_computed_against_its_own_steps_target",)),
    Mutant("muzero_reward_target_shifted", "MuZero's reward target taken one step later", MUZERO_LEARNER,
           (edit("reward_target=support.two_hot(w.rewards[:, :h])",
                 "reward_target=support.two_hot(w.rewards[:, 1:h + 1])"),),
           (f"{MZ}::test_every_term_is_computed_against_its_own_steps_target",)),
    Mutant("muzero_ssl_target_is_the_prediction", "MuZero's SSL target replaced by the prediction (-cos = -1)",
           MUZERO_LEARNER, (edit("latent_steps=ssl_loss(predicted_proj, target_proj)",
                                 "latent_steps=ssl_loss(predicted_proj, predicted_proj.detach())"),),
           (f"{MZ}::test_ssl_term_compares_each_step_with_the_encoding_of_its_own_next_observation",)),
    Mutant("muzero_ssl_target_frames_shifted", "MuZero's SSL target frames taken one row later", MUZERO_LEARNER,
           (edit("m.encode(augment(w.frames[:, 1:h + 1]", "m.encode(augment(w.frames[:, 2:h + 2]"),),
           (f"{MZ}::test_ssl_term_compares_each_step_with_the_encoding_of_its_own_next_observation",)),
    Mutant("muzero_value_bootstrap_from_online", "MuZero's n-step values bootstrap from the online model",
           MUZERO_LEARNER, (edit("= self.target.predict(latents", "= self.model.predict(latents"),),
           (f"{MZ}::test_value_bootstrap_comes_from_the_target_network",)),
    Mutant("ssl_projection_layernorm", "the SSL projection normalized per row (LayerNorm), not over the batch",
           "unizero_mt/model/muzero/model.py", (edit("nn.BatchNorm1d(", "nn.LayerNorm(", count=0),),
           (f"{MZ}::test_ssl_projections_keep_a_spread_over_the_batch_after_updates",)),
    Mutant("actor_on_frozen_copy", "the Trainer's actor searches with a frozen copy of the model",
           "unizero_mt/train.py", (edit("self.actor = Actor(self.model,",
                                        "self.actor = Actor(__import__('copy').deepcopy(self.model),"),),
           (f"{ACT}::test_update_phase_changes_the_weights_the_actor_searches_with",)),
    Mutant("actor_context_not_cleared", "the actor's contexts kept after an update phase",
           "unizero_mt/train.py", (edit("self.actor.context.clear()", "pass"),),
           (f"{ACT}::test_update_phase_changes_the_weights_the_actor_searches_with",)),
    Mutant("packed_weights_stale_after_fused_step", "packed search weights not rebuilt after a fused AdamW step",
           "unizero_mt/model/packed_linear.py",
           (edit("version = (weight.data_ptr(), weight._version, _optimizer_steps)",
                 "version = (weight.data_ptr(), weight._version, 0)"),),
           (f"{ACT}::test_update_phase_changes_the_weights_the_actor_searches_with",
            f"{GPU}::test_graphed_search_equals_eager_after_a_fused_adamw_step_between_replays")),
    Mutant("resume_without_weights", "a resumed run keeps its fresh weights", "unizero_mt/train_state.py",
           (edit('self.model.load_state_dict(ckpt.state["model"])', "pass"),),
           (f"{ACT}::test_checkpoint_restores_the_weights_and_one_more_update_is_the_same",
            f"{ACT}::test_a_resumed_trainer_starts_from_the_checkpoints_weights")),
    Mutant("reanalyze_roots_from_previous_frame", "reanalyze searches each row from the frame before it",
           "unizero_mt/learn/reanalyze.py",
           (edit("roots = frames[part, lead:].flatten(0, 1)", "roots = frames[part, lead - 1:-1].flatten(0, 1)"),),
           (f"{ACT}::test_reanalyze_writes_at_its_rows_what_a_direct_search_of_them_gives",)),
)


class CatalogueError(RuntimeError):
    """The catalogue cannot judge its mutants: the unchanged copy fails, or imports another package."""


@dataclass
class Outcome:
    mutant: Mutant
    status: str  # killed, survived, anchor missing, error
    detail: str
    seconds: float


def copy_tree(dest: Path) -> None:
    def ignore(folder: str, names: list[str]) -> set[str]:
        return {n for n in names if n in SKIP or n.endswith(".egg-info")}

    shutil.copytree(ROOT, dest, ignore=ignore, symlinks=True)


def missing_anchors(source: str, edits: tuple[Edit, ...]) -> list[str]:
    """The anchors not found as often as their edit expects."""
    return [e.anchor for e in edits
            if (source.count(e.anchor) == 0 if e.count == 0 else source.count(e.anchor) != e.count)]


def mutate(source: str, edits: tuple[Edit, ...]) -> str | None:
    """The module's text with every edit applied, or None when an anchor is missing (or found too often)."""
    if missing_anchors(source, edits):
        return None
    for e in edits:
        source = source.replace(e.anchor, e.replacement)
    return source


def run_tests(scratch: Path, tests: tuple[str, ...]) -> tuple[int, str]:
    env = {**os.environ, "PYTHONPATH": str(scratch), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "WANDB_MODE": "disabled", "PYTHONDONTWRITEBYTECODE": "1", "COLUMNS": "400"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-rfE", "-p", "no:cacheprovider", "-m", "not slow", *tests]
    out = subprocess.run(cmd, cwd=scratch, env=env, capture_output=True, text=True, timeout=900)
    return out.returncode, out.stdout + out.stderr


def first_failure(output: str, width: int = 160) -> str:
    """The first failed test of pytest's short summary, with the start of its message."""
    for line in output.splitlines():
        m = re.match(r"(FAILED|ERROR) (\S+)(?: - (.*))?", line)
        if m:
            return m.group(2) + (f" ({m.group(3)[:width]})" if m.group(3) else "")
    return output.strip().splitlines()[-1] if output.strip() else "(no output)"


def check_copy(scratch: Path) -> None:
    """The tests must import the copy's package, not the one installed in the environment."""
    env = {**os.environ, "PYTHONPATH": str(scratch)}
    where = subprocess.run([sys.executable, "-c", "import unizero_mt; print(unizero_mt.__file__)"], cwd=scratch,
                           env=env, capture_output=True, text=True).stdout.strip()
    if not where.startswith(str(scratch)):
        raise CatalogueError(f"the scratch copy's tests import unizero_mt from {where}, not from {scratch}")


def run(mutants: list[Mutant], log: Callable[[str], None] = print) -> list[Outcome]:
    """Each mutant against its tests in one scratch copy; CatalogueError when the unchanged copy fails them."""
    outcomes: list[Outcome] = []
    with tempfile.TemporaryDirectory(prefix="mutants-") as tmp:
        scratch = Path(tmp) / "repo"
        copy_tree(scratch)
        check_copy(scratch)
        tests = tuple(dict.fromkeys(t for m in mutants for t in m.tests))
        started = time.monotonic()
        rc, output = run_tests(scratch, tests)
        if rc != 0:
            log(output[-4000:])
            raise CatalogueError(f"the unchanged copy fails its tests ({first_failure(output)}): no mutant can be "
                                 "judged")
        log(f"unchanged copy: {len(tests)} test selections pass ({time.monotonic() - started:.0f} s)")
        for m in mutants:
            started = time.monotonic()
            path = scratch / m.module
            original = path.read_text()
            changed = mutate(original, m.edits)
            if changed is None:
                outcome = Outcome(m, "anchor missing",
                                  f"{m.module}: {' | '.join(map(repr, missing_anchors(original, m.edits)))}", 0.0)
            else:
                path.write_text(changed)
                try:
                    rc, output = run_tests(scratch, m.tests)
                finally:
                    path.write_text(original)
                if rc == 0:
                    outcome = Outcome(m, "survived", "its tests pass", time.monotonic() - started)
                elif rc in (1, 2):  # test failures, or errors while collecting (a mutant that breaks an import)
                    outcome = Outcome(m, "killed", first_failure(output), time.monotonic() - started)
                else:
                    outcome = Outcome(m, "error", f"pytest exit status {rc}: {first_failure(output)}",
                                      time.monotonic() - started)
            outcomes.append(outcome)
            log(f"{outcome.status:>14}  {m.name:<40} {outcome.detail}  ({outcome.seconds:.0f} s)")
    return outcomes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help="run these mutants only")
    parser.add_argument("--list", action="store_true", help="print the catalogue and exit")
    args = parser.parse_args(argv)
    by_name = {m.name: m for m in CATALOGUE}
    if args.list:
        for m in CATALOGUE:
            print(f"{m.name:<40} {m.module:<38} {m.defect}\n{'':<40} caught by {', '.join(m.tests)}")
        return 0
    unknown = sorted(set(args.only or []) - set(by_name))
    if unknown:
        parser.error(f"no such mutant: {', '.join(unknown)}")
    chosen = [by_name[n] for n in args.only] if args.only else list(CATALOGUE)
    started = time.monotonic()
    try:
        outcomes = run(chosen)
    except CatalogueError as err:
        print(err)
        return 2
    survived = [o.mutant.name for o in outcomes if o.status == "survived"]
    broken = [o.mutant.name for o in outcomes if o.status in ("anchor missing", "error")]
    killed = sum(o.status == "killed" for o in outcomes)
    print(f"{killed}/{len(outcomes)} mutants killed in {time.monotonic() - started:.0f} s"
          + (f"; survived: {', '.join(survived)}" if survived else "")
          + (f"; anchor missing or error: {', '.join(broken)}" if broken else ""))
    return 1 if survived else 2 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
