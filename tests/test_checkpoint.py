"""Checkpoints: a re-save at the same step never replaces the directory ``latest`` names."""
import numpy as np
import torch

from unizero_mt import checkpoint
from unizero_mt.data.replay import TaskReplay


def test_second_save_at_the_same_step_gets_a_new_directory(tmp_path, monkeypatch):
    replay = TaskReplay(8, 2, 3, 0)
    first = checkpoint.save(tmp_path, 16, {"weights": torch.zeros(2)}, [replay], {"rng": 1})
    assert checkpoint.latest(tmp_path) == first and first.name == "step_000000016"

    root = checkpoint.checkpoint_dir(tmp_path)
    published = []
    real_replace = checkpoint.os.replace

    def replace_and_check(src, dst):
        # whenever something is renamed into place, the directory `latest` names must be whole
        published.append((root / (root / "latest").read_text() / "state.pt").exists())
        return real_replace(src, dst)

    monkeypatch.setattr(checkpoint.os, "replace", replace_and_check)
    replay.written[:] = 5
    second = checkpoint.save(tmp_path, 16, {"weights": torch.ones(2)}, [replay], {"rng": 2})
    monkeypatch.undo()
    assert published and all(published)
    assert second.name == "step_000000016_r1" and checkpoint.latest(tmp_path) == second
    assert not first.exists()
    assert torch.equal(checkpoint.load_state(second, torch.device("cpu"))["weights"], torch.ones(2))
    restored = TaskReplay(8, 2, 3, 0)
    checkpoint.load_replays(second, [restored])
    np.testing.assert_array_equal(restored.written, [5, 5])
