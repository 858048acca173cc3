import types

import goal_draws
import metaworld


def test_a_kept_draw_is_the_draw_itself_and_a_damaged_file_is_drawn_again(tmp_path):
    original = metaworld.MT1.__wrapped__  # the class conftest replaced by its keeping builder
    fresh = original("reach-v3", seed=7)
    module = types.SimpleNamespace(MT1=original, MT10=metaworld.MT10.__wrapped__, MT50=metaworld.MT50.__wrapped__)
    goal_draws.keep_draws(module, tmp_path)
    drawn = module.MT1("reach-v3", seed=7)  # drawn, then written
    (stored,) = tmp_path.glob("metaworld-*/MT1-reach-v3-7.pickle")
    kept_again = types.SimpleNamespace(**vars(module))
    goal_draws.keep_draws(kept_again, tmp_path)
    assert kept_again.MT1 is module.MT1  # already keeping: not wrapped twice
    other = types.SimpleNamespace(MT1=original, MT10=original, MT50=original)
    goal_draws.keep_draws(other, tmp_path)
    loaded = other.MT1("reach-v3", seed=7)  # a new process's builder: read from the file
    for benchmark in (drawn, loaded):
        assert type(benchmark) is original
        assert benchmark.train_tasks == fresh.train_tasks
        assert list(benchmark.train_classes) == list(fresh.train_classes) == ["reach-v3"]
    assert other.MT1("reach-v3", seed=None).train_tasks != fresh.train_tasks  # unseeded: drawn anew, at random
    stored.write_bytes(b"torn")
    again = types.SimpleNamespace(MT1=original, MT10=original, MT50=original)
    goal_draws.keep_draws(again, tmp_path)
    assert again.MT1("reach-v3", seed=7).train_tasks == fresh.train_tasks  # a damaged file: drawn again
    assert stored.read_bytes() != b"torn"
