"""The seed offsets are part of every run's results: these are the values runs so far were made with."""
from unizero_mt.seeds import collect_seed, eval_seed, rank_seed, task_env_seed


def test_seed_offsets_keep_their_values():
    assert rank_seed(3, 0) == 3 and rank_seed(3, 2) == 3 + 2 * 7919
    assert collect_seed(15841, 3200) == 19041
    assert eval_seed(7922) == 7922 + 1_000_000
    assert task_env_seed(19041, 0) == 19041 and task_env_seed(19041, 3) == 22041
