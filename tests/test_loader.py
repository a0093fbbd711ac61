"""Loader: per-sample/worker/epoch augmentation streams, reproducibility, DistributedSampler."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from refusals import assert_refusal

import elasticwarp
from fashionnet.data import open_dataset
from fashionnet.data.synthetic import generate
from fashionnet.inputs import evaluation_set
from fashionnet.loader import AugmentedDataset, EpochSampler, make_loader, seed_worker
from fashionnet.transforms import preset

N, SIZE, INPUT = 16, 64, 32


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = generate(tmp_path_factory.mktemp("syn"), N, "upright", seed=0, size=SIZE)
    return open_dataset(root, "deepfashion")


def _augment(base, seed=7):
    transform = preset("R+EW", INPUT, rotation_p=1.0, elastic_p=1.0, alpha=60.0, sigma=8.0)
    return AugmentedDataset(base, transform, seed=seed)


class _SameImage(torch.utils.data.Dataset):
    """Every index returns sample 0: differences come from the augmentation alone."""

    def __init__(self, base, n):
        self.base, self.n = base, n

    def __len__(self):
        return self.n

    def __getitem__(self, index):
        return self.base[0]


def _batches(loader, epochs=(0,)):
    out = []
    for epoch in epochs:
        loader.set_epoch(epoch)
        out += [b for b in loader]
    return out


EVALUATION_KEYS = ("image", "landmarks", "visible", "bbox")  # no heatmaps in evaluation


def _assert_same(a, b, keys=("image", "landmarks", "visible", "heatmaps")):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x["path"] == y["path"]
        for key in keys:
            torch.testing.assert_close(x[key], y[key], rtol=0, atol=0)


def test_workers_draw_different_augmentations(base):
    dataset = _augment(_SameImage(base, 4))
    loader = make_loader(dataset, batch_size=1, shuffle=False, seed=3, num_workers=2)
    images = [b["image"][0] for b in _batches(loader)]
    # samples 0 and 1 are loaded by different workers from the same base image
    for i in range(len(images)):
        for j in range(i):
            assert not torch.equal(images[i], images[j])
    next_epoch = [b["image"][0] for b in _batches(loader, epochs=(1,))]
    assert not torch.equal(next_epoch[0], images[0])


def test_global_rng_transforms_differ_between_workers(base):
    def noisy(sample):
        return {"value": torch.tensor(np.random.rand())}  # noqa: NPY002 (global RNG on purpose)

    dataset = AugmentedDataset(_SameImage(base, 4), noisy, seed=0)
    loader = make_loader(dataset, batch_size=2, shuffle=False, seed=3, num_workers=2)
    first, second = (b["value"] for b in loader)
    assert not torch.equal(first, second)
    again = [b["value"] for b in make_loader(dataset, batch_size=2, shuffle=False, seed=3,
                                             num_workers=2)]  # fmt: skip
    torch.testing.assert_close(again[0], first)


def test_same_seed_same_batches_for_any_worker_count(base):
    def run(workers, seed=11):
        loader = make_loader(_augment(base), batch_size=4, shuffle=True, seed=seed,
                             num_workers=workers)  # fmt: skip
        return _batches(loader, epochs=(0, 1))

    serial = run(0)
    _assert_same(serial, run(0))
    _assert_same(serial, run(2))
    other = run(0, seed=12)
    assert other[0]["path"] != serial[0]["path"] or not torch.equal(
        other[0]["image"], serial[0]["image"]
    )
    # shuffling changes between epochs, deterministically
    assert [b["path"] for b in serial[:4]] != [b["path"] for b in serial[4:]]


def test_augmentation_does_not_depend_on_order(base):
    dataset = _augment(base)
    forward = dataset[(0, 5)]
    for i in range(N):
        dataset[(0, i)]
    torch.testing.assert_close(dataset[(0, 5)]["image"], forward["image"])
    assert not torch.equal(dataset[(1, 5)]["image"], forward["image"])


def test_distributed_sampler_split_covers_the_dataset(base):
    dataset = _augment(base)
    shards = []
    for rank in range(3):
        sampler = EpochSampler(dataset, shuffle=True, seed=1, distributed=True, rank=rank,
                               world_size=3)  # fmt: skip
        sampler.set_epoch(2)
        shards.append([i for _, i in sampler])
        assert all(e == 2 for e, _ in sampler)
    assert set().union(*map(set, shards)) == set(range(N))
    assert len({len(s) for s in shards}) == 1
    loader = make_loader(dataset, batch_size=3, shuffle=True, seed=1, distributed=True, rank=1,
                         world_size=3)  # fmt: skip
    loader.set_epoch(2)
    paths = [p for b in loader for p in b["path"]]
    assert paths == [base.records[i]["path"] for i in shards[1]]


def test_bad_arguments(base):
    with pytest.raises(ValueError, match="batch_size"):
        make_loader(base, batch_size=0, shuffle=False, seed=0)
    with pytest.raises(ValueError, match="seed"):
        AugmentedDataset(base, None, seed=-3)


def test_evaluation_batches_are_the_same_for_any_worker_count_and_draw_from_a_seeded_rng(
    base, monkeypatch
):
    def run(workers):
        loader = make_loader(evaluation_set(base, INPUT), batch_size=4, shuffle=False, seed=0,
                             num_workers=workers)  # fmt: skip
        return _batches(loader)

    serial = run(0)
    _assert_same(serial, run(0), EVALUATION_KEYS)
    _assert_same(serial, run(2), EVALUATION_KEYS)

    def refuse(*args, **kwargs):
        raise AssertionError("numpy's global RNG was drawn from")

    for name in ("random", "rand", "randint", "uniform", "normal", "randn", "random_sample"):
        monkeypatch.setattr(np.random, name, refuse)
    _assert_same(serial, run(0), EVALUATION_KEYS)
    augmented = make_loader(_augment(base), batch_size=4, shuffle=True, seed=3)
    assert len(_batches(augmented)) == N // 4


def test_iterating_never_draws_from_torch_global_rng(base):
    """The workers' base seed comes from the loader's own seeded generator, so a pass over
    the data leaves torch's global RNG (model init, dropout) where it was."""
    loader = make_loader(_SameImage(base, 4), batch_size=2, shuffle=True, seed=5)
    torch.manual_seed(123)
    before = torch.get_rng_state()
    assert len(_batches(loader, epochs=(0, 1))) == 4
    assert torch.equal(torch.get_rng_state(), before)


class _Threads(torch.utils.data.Dataset):
    """Reports the elasticwarp thread count of the process that loads each item."""

    def __len__(self) -> int:
        return 4

    def __getitem__(self, index):
        return elasticwarp.get_num_threads()


def test_workers_run_elasticwarp_on_one_thread_and_the_main_process_keeps_its_setting():
    before = elasticwarp.get_num_threads()
    elasticwarp.set_num_threads(2)
    try:
        loader = make_loader(_Threads(), batch_size=2, shuffle=False, seed=0, num_workers=2)
        assert [int(v) for batch in loader for v in batch] == [1, 1, 1, 1]
        main = make_loader(_Threads(), batch_size=2, shuffle=False, seed=0)
        assert [int(v) for batch in main for v in batch] == [2, 2, 2, 2]
        assert elasticwarp.get_num_threads() == 2
    finally:
        elasticwarp.set_num_threads(before)


def test_seed_worker_seeds_every_global_rng_from_base_seed_and_worker_id():
    """In the process (mutmut cannot see the workers): numpy, Python and torch's global RNGs
    are seeded with the SeedSequence([base_seed, worker_id]) word (numpy: modulo 2**32)."""
    import random

    saved = np.random.get_state(), random.getstate(), torch.get_rng_state()  # noqa: NPY002
    try:
        seed = int(np.random.SeedSequence([9, 1]).generate_state(1)[0])
        seed_worker(1, 9)
        assert torch.initial_seed() == seed
        drawn = np.random.random(), random.random()  # noqa: NPY002 (the global streams)
        assert drawn == (np.random.RandomState(seed % 2**32).random(), random.Random(seed).random())
        seed_worker(2, 9)
        assert np.random.random() != drawn[0]  # noqa: NPY002
    finally:
        np.random.set_state(saved[0])  # noqa: NPY002
        random.setstate(saved[1])
        torch.set_rng_state(saved[2])


def test_defaults_and_argument_messages(base):
    loader = make_loader(base, batch_size=2, shuffle=False, seed=0)
    assert loader.num_workers == 0 and len(loader) == N // 2
    with pytest.raises(ValueError, match="^batch_size must be an int >= 1, got 0$"):
        make_loader(base, batch_size=0, shuffle=False, seed=0)
    with pytest.raises(TypeError, match="^transform must be callable, got 3$"):
        AugmentedDataset(base, 3)
    with pytest.raises(ValueError, match="^epoch must be an int >= 0, got -1$"):
        AugmentedDataset(base, None).set_epoch(-1)


@pytest.mark.parametrize(
    ("call", "kind", "message"),
    [
        (lambda b: make_loader(b, batch_size=2, shuffle=False, seed=0, num_workers=-1),
         ValueError, "num_workers must be an int >= 0, got -1"),
        (lambda b: make_loader(b, batch_size=2, shuffle=False, seed=1.5), ValueError,
         "seed must be an int >= 0, got 1.5"),
        (lambda b: make_loader(b, batch_size=True, shuffle=False, seed=0), ValueError,
         "batch_size must be an int >= 1, got True"),
        (lambda b: AugmentedDataset(b, None, seed=-3), ValueError,
         "seed must be an int >= 0, got -3"),
        (lambda b: AugmentedDataset(b, "R+EW"), TypeError,
         "transform must be callable, got 'R+EW'"),
    ],
)  # fmt: skip
def test_every_refusal_names_the_argument_and_what_it_got(base, call, kind, message):
    assert_refusal(lambda: call(base), kind, message)


def test_without_a_transform_or_with_a_plain_callable_samples_pass_as_given(base):
    plain = AugmentedDataset(base, None)
    assert len(plain) == N and plain[3]["path"] == base[3]["path"]
    assert plain[(5, 3)]["path"] == base[3]["path"]
    tagged = AugmentedDataset(base, lambda sample: {**sample, "tag": sample["path"]})
    assert tagged[(2, 4)]["tag"] == base[4]["path"]
    loader = make_loader(base, batch_size=4, shuffle=False, seed=0)
    assert len(loader.dataset) == N and len(loader) == N // 4
    assert [p for b in loader for p in b["path"]] == [base[i]["path"] for i in range(N)]


def test_default_seed_is_zero_and_the_rng_follows_seed_epoch_and_index(base):
    dataset = AugmentedDataset(base, None)
    assert dataset.seed == 0 and dataset.epoch == 0
    expected = np.random.default_rng([0, 0, 7]).random()
    assert dataset.rng(7).random() == expected
    dataset.set_epoch(3)
    assert dataset.rng(7).random() == np.random.default_rng([0, 3, 7]).random()
    assert dataset.rng(7, epoch=0).random() == expected


def test_worker_options_and_loader_settings_reach_the_dataloader(base):
    workers = make_loader(base, batch_size=2, shuffle=False, seed=4, num_workers=1,
                          drop_last=True, pin_memory=True)  # fmt: skip
    assert workers.persistent_workers is True and workers.drop_last and workers.pin_memory
    assert workers.worker_init_fn.func is seed_worker
    assert workers.worker_init_fn.keywords == {"base_seed": 4}
    assert workers.multiprocessing_context.get_start_method() == "fork"
    transient = make_loader(base, batch_size=2, shuffle=False, seed=0, num_workers=1,
                            persistent_workers=False)  # fmt: skip
    assert transient.persistent_workers is False
    serial = make_loader(base, batch_size=3, shuffle=False, seed=0)
    assert serial.worker_init_fn is None and not serial.persistent_workers
    assert not serial.drop_last and not serial.pin_memory and len(serial) == -(-N // 3)


def test_epoch_sampler_order_and_its_distributed_drop_last(base):
    plain = EpochSampler(base, shuffle=False, seed=0)
    assert list(plain) == [(0, i) for i in range(N)] and len(plain) == N
    shuffled = EpochSampler(base, shuffle=True, seed=2)
    first = shuffled.indices()
    assert sorted(first) == list(range(N)) and first != list(range(N))
    assert EpochSampler(base, shuffle=True, seed=2).indices() == first
    shuffled.set_epoch(1)
    assert shuffled.indices() != first and sorted(shuffled.indices()) == list(range(N))
    assert EpochSampler(base, shuffle=True, seed=3).indices() != first
    kept = EpochSampler(base, shuffle=False, seed=0, distributed=True, rank=0, world_size=3)
    dropped = EpochSampler(base, shuffle=False, seed=0, distributed=True, rank=0, world_size=3,
                           drop_last=True)  # fmt: skip
    assert (len(kept), len(dropped)) == (6, 5)  # 16 samples over 3 ranks: padded or cut


def test_values_at_each_documented_limit_are_accepted(base):
    loader = make_loader(base, batch_size=1, shuffle=False, seed=0, num_workers=0)
    assert len(loader) == N and loader.batch_size == 1
    dataset = AugmentedDataset(base, None, seed=0)
    dataset.set_epoch(0)
    assert dataset.epoch == 0
