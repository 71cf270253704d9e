import itertools

import pytest
import torch
from tensordict import TensorDict

from imanip.data.sampling import KeyframeSampler
from imanip.data.memory import ReplayMemory
from imanip.data.selectors import (
    EpisodeSelector, HardSampleSelector, HerdingSelector, RandomSelector, ReservoirSelector, SampleStats,
    TemporalReplaySelector, farthest_distance_sampling,
)
from imanip.data.selectors.herding import herding


def _stats(n_per_kf=(10, 6, 3), seed=0):
    g = torch.Generator().manual_seed(seed)
    kf = torch.cat([torch.full((n,), i) for i, n in enumerate(n_per_kf)])
    ep = torch.cat([torch.arange(n) for n in n_per_kf])
    return SampleStats(kf, ep, loss=torch.rand(len(kf), generator=g), features=torch.randn(len(kf), 5, generator=g))


def test_temporal_replay_picks_the_two_extremes_first():
    values = torch.tensor([0.3, 0.9, 0.1, 0.5, 0.45, 0.7])
    first_two = farthest_distance_sampling(values, 2)
    assert set(first_two.tolist()) == {1, 2}  # 0.9 and 0.1
    stats = SampleStats(torch.zeros(6, dtype=torch.long), torch.arange(6), loss=values)
    assert set(TemporalReplaySelector(per_keyframe=2).select(stats).tolist()) == {1, 2}


def test_temporal_replay_is_optimal_on_small_sets():
    """The greedy choice reaches the best summed pairwise distance for K=2 on 1-D sets."""
    g = torch.Generator().manual_seed(3)
    for _ in range(5):
        v = torch.rand(7, generator=g)
        pick = farthest_distance_sampling(v, 2)
        best = max(abs(v[i] - v[j]) for i, j in itertools.combinations(range(7), 2))
        assert torch.isclose(abs(v[pick[0]] - v[pick[1]]), best)


def test_exactly_k_per_keyframe():
    stats = _stats()
    for k in (1, 2, 3):
        idx = TemporalReplaySelector(per_keyframe=k).select(stats)
        counts = torch.bincount(stats.keyframe_idx[idx], minlength=3)
        assert counts.tolist() == [k, k, k]
        assert len(set(idx.tolist())) == len(idx)


def test_herding_agrees_with_brute_force():
    """Each herding step picks the sample minimising the distance of the running mean."""
    g = torch.Generator().manual_seed(1)
    f = torch.randn(6, 3, generator=g)
    chosen = herding(f, 3).tolist()
    fn = f / f.norm(dim=1, keepdim=True)
    mu = fn.mean(0)
    brute = []
    for k in range(1, 4):
        rest = [i for i in range(6) if i not in brute]
        brute.append(min(rest, key=lambda i: float((mu - (fn[brute].sum(0) + fn[i]) / k).norm())))
    assert chosen == brute


def test_other_selectors_respect_the_budget():
    stats = _stats()
    budget = 2 * 3
    for sel in (RandomSelector(2), HerdingSelector(2), HardSampleSelector(2), ReservoirSelector(2)):
        idx = sel.select(stats)
        assert len(idx) == budget and len(set(idx.tolist())) == budget
    hard = HardSampleSelector(2).select(stats)
    assert set(hard.tolist()) == set(torch.topk(stats.loss, budget).indices.tolist())
    ep = EpisodeSelector(2).select(stats)
    assert len(ep) > 0 and len(stats.episode[ep].unique()) >= 1


def test_selector_without_its_statistics_is_named():
    stats = SampleStats(torch.zeros(3, dtype=torch.long), torch.arange(3))
    with pytest.raises(ValueError, match="'loss'"):
        TemporalReplaySelector().select(stats)


def _rows(n, skill_id, keyframes):
    return TensorDict(
        {"x": torch.randn(n, 2), "keyframe_idx": torch.tensor(keyframes), "episode": torch.zeros(n, dtype=torch.long)},
        [n],
    )


def test_balanced_sampler_on_a_skewed_memory_and_state_round_trip(tmp_path):
    mem = ReplayMemory(capacity=1000, seed=0)
    kfs = [0] * 303 + [1] * 175 + [2] * 54 + [3] * 33 + [4] * 35
    mem.add(_rows(len(kfs), 0, kfs), ["a"] * len(kfs), "skill_a", 0)
    batch = mem.sample(5000)
    share = torch.bincount(batch["keyframe_idx"], minlength=5).double() / 5000
    assert torch.allclose(share, torch.full((5,), 0.2, dtype=torch.float64), atol=0.03)
    assert batch["instruction"].tolist() == ["a"] * 5000 and "instruction_id" not in batch.keys()
    mem.add(_rows(10, 1, [0] * 10), ["b"] * 10, "skill_b", 1)
    batch = mem.sample(4000)  # each skill half the draws, whatever its size
    assert abs((batch["skill_id"] == 1).double().mean().item() - 0.5) < 0.03
    assert {t for t, k in zip(batch["instruction"].tolist(), batch["skill_id"].tolist()) if k == 1} == {"b"}
    mem.save(tmp_path / "mem")
    again = ReplayMemory.load(tmp_path / "mem")
    assert len(again) == len(mem) and again.counts() == mem.counts()
    a, b = mem.sample(8), again.sample(8)
    assert torch.equal(a["x"], b["x"]) and a["instruction"].tolist() == b["instruction"].tolist(), \
        "sampler state travels with the memory"


def test_the_memorys_sampler_is_swapped_in_one_line():
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement

    mem = ReplayMemory(capacity=100, sampler=SamplerWithoutReplacement())
    mem.add(_rows(12, 0, [0] * 11 + [1]), ["a"] * 12, "skill_a", 0)
    seen = torch.cat([mem.sample(4)["x"] for _ in range(3)])
    assert len({tuple(r) for r in seen.tolist()}) == 12, "one pass without replacement covers every exemplar once"


def test_mixed_batches_keep_their_shares_and_each_sources_sampler():
    from imanip.data.batches import MixedBatches

    new, old = ReplayMemory(capacity=50, seed=1), ReplayMemory(capacity=50, seed=2)
    new.add(_rows(10, 0, list(range(10))), ["new"] * 10, "n", 0)
    old.add(_rows(6, 1, [0, 1, 2, 0, 1, 2]), ["old"] * 6, "o", 1)
    mixed = MixedBatches([new, old], [0.75, 0.25])
    assert mixed.counts(4) == [3, 1] and mixed.counts(1) == [1, 0] and mixed.counts(2) == [1, 1]
    batch = mixed.sample(8)
    assert batch["instruction"].tolist() == ["new"] * 6 + ["old"] * 2
    state = mixed.state_dict()
    first = mixed.sample(8)["x"]
    mixed.load_state_dict(state)
    assert torch.equal(mixed.sample(8)["x"], first)
    assert MixedBatches([new, ReplayMemory(capacity=5)], [0.5, 0.5]).counts(4) == [4, 0], "an empty memory gives nothing"
    with pytest.raises(RuntimeError, match="no source with a positive share holds rows"):
        MixedBatches([ReplayMemory(capacity=5), old], [1.0, 0.0]).sample(4)


def _disk_bytes(path):
    return sum(f.stat().st_blocks * 512 for f in path.rglob("*") if f.is_file())


def test_saved_memory_grows_with_its_contents_not_its_capacity(tmp_path):
    small, large = ReplayMemory(capacity=100, seed=0), ReplayMemory(capacity=200_000, seed=0)
    for mem in (small, large):
        mem.add(_rows(20, 0, [0] * 20), ["a"] * 20, "skill_a", 0)
    small.save(tmp_path / "small")
    large.save(tmp_path / "large")
    assert _disk_bytes(tmp_path / "large") < 2 * _disk_bytes(tmp_path / "small") + 65536
    again = ReplayMemory.load(tmp_path / "large")
    assert again.capacity == 200_000 and len(again) == 20
    assert torch.equal(again.sample(5)["x"], large.sample(5)["x"])


def test_sampler_state_dict_round_trip():
    s = KeyframeSampler(seed=5)
    state = s.state_dict()
    t = KeyframeSampler(seed=99)
    t.load_state_dict(state)
    assert torch.equal(s.generator.get_state(), t.generator.get_state())
