"""Reproducible augmentation and the DataLoader factory (SPEC §2.2, docs/design.md).

``AugmentedDataset(base, transform, seed)`` draws sample i of epoch e from
``np.random.default_rng([seed, e, i])``: augmentations do not depend on the number of workers
or on which worker loads what, differ between samples, workers and epochs, and the same seed
reproduces the same batches. The epoch travels with the indices (the sampler yields
(epoch, i) pairs), so it is right even with persistent workers.
"""

from __future__ import annotations

import functools
import multiprocessing
import random
from collections.abc import Callable, Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler

import elasticwarp
from fashionnet._checks import check_int
from fashionnet.transforms import Transform

WORKER_SEED_MODULUS = 2**32


class AugmentedDataset(Dataset):
    """``base[i]`` passed through ``transform`` with a per-(seed, epoch, i) rng.

    ``transform`` is a fashionnet Transform (given the rng) or any callable on a sample dict
    (then it runs on the global RNGs, which the loader seeds per worker). Indexing with an int
    uses the epoch set by ``set_epoch``; indexing with (epoch, i) uses that epoch.
    """

    def __init__(self, base, transform: Callable | None, seed: int = 0):
        seed = check_int("seed", seed, 0)
        if transform is not None and not callable(transform):
            raise TypeError(f"transform must be callable, got {transform!r}")
        self.base, self.transform, self.seed = base, transform, seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = check_int("epoch", epoch, 0)

    def __len__(self) -> int:
        return len(self.base)

    def rng(self, index: int, epoch: int | None = None) -> np.random.Generator:
        """The rng that augments sample ``index`` in ``epoch`` (default: the current epoch)."""
        return np.random.default_rng([self.seed, self.epoch if epoch is None else epoch, index])

    def __getitem__(self, key):
        epoch, index = key if isinstance(key, tuple) else (self.epoch, key)
        sample = self.base[index]
        if self.transform is None:
            return sample
        if isinstance(self.transform, Transform):
            return self.transform(sample, self.rng(index, epoch))
        return self.transform(sample)


class EpochSampler(Sampler):
    """Yields (epoch, index) pairs: shuffled by a generator seeded from (seed, epoch), or
    the rank's share of a DistributedSampler; ``set_epoch`` reshuffles deterministically."""

    def __init__(self, dataset, *, shuffle: bool, seed: int, distributed: bool = False,
                 rank: int | None = None, world_size: int | None = None,
                 drop_last: bool = False):  # fmt: skip
        self.size, self.shuffle, self.seed, self.epoch = len(dataset), shuffle, seed, 0
        self.inner = None
        if distributed:
            self.inner = DistributedSampler(
                dataset, num_replicas=world_size, rank=rank, shuffle=shuffle, seed=seed,
                drop_last=drop_last,
            )  # fmt: skip

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        if self.inner is not None:
            self.inner.set_epoch(self.epoch)

    def indices(self) -> list[int]:
        if self.inner is not None:
            return list(self.inner)
        if not self.shuffle:
            return list(range(self.size))
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        return torch.randperm(self.size, generator=generator).tolist()

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return iter([(self.epoch, i) for i in self.indices()])

    def __len__(self) -> int:
        return len(self.inner) if self.inner is not None else self.size


class _EpochIndexed(Dataset):
    """Adapter so a plain dataset accepts the sampler's (epoch, index) pairs."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key):
        return self.dataset[key[1]]


def seed_worker(worker_id: int, base_seed: int) -> None:
    """Seed numpy's, Python's and torch's global RNGs from (base_seed, worker id), and give
    elasticwarp one thread in the worker, as DataLoader gives torch one (the workers are the
    parallelism; a pool per worker would oversubscribe the cores)."""
    elasticwarp.set_num_threads(1)
    seed = int(np.random.SeedSequence([base_seed, worker_id]).generate_state(1)[0])
    np.random.seed(seed % WORKER_SEED_MODULUS)  # noqa: NPY002 (for user transforms)
    random.seed(seed)
    torch.manual_seed(seed)


class FashionLoader(DataLoader):
    """A DataLoader whose ``set_epoch(e)`` reaches the sampler (and so the augmentations)."""

    def set_epoch(self, epoch: int) -> None:
        self.sampler.set_epoch(epoch)
        if isinstance(self.dataset, AugmentedDataset):
            self.dataset.set_epoch(epoch)


def make_loader(
    dataset,
    *,
    batch_size: int,
    shuffle: bool,
    seed: int,
    num_workers: int = 0,
    distributed: bool = False,
    drop_last: bool = False,
    pin_memory: bool = False,
    rank: int | None = None,
    world_size: int | None = None,
    persistent_workers: bool | None = None,
) -> FashionLoader:
    """DataLoader over ``dataset`` (an AugmentedDataset or any map-style dataset).

    Shuffling and worker RNGs derive from ``seed``; ``distributed`` uses a
    DistributedSampler (rank / world size from torch.distributed unless given). Workers use
    the "fork" context where available and stay alive across epochs by default.
    """
    batch_size = check_int("batch_size", batch_size, 1)
    num_workers = check_int("num_workers", num_workers, 0)
    seed = check_int("seed", seed, 0)
    sampler = EpochSampler(dataset, shuffle=shuffle, seed=seed, distributed=distributed,
                           rank=rank, world_size=world_size, drop_last=drop_last)  # fmt: skip
    indexed = dataset if isinstance(dataset, AugmentedDataset) else _EpochIndexed(dataset)
    options = {}
    if num_workers > 0:
        if "fork" in multiprocessing.get_all_start_methods():
            options["multiprocessing_context"] = "fork"
        options["persistent_workers"] = True if persistent_workers is None else persistent_workers
        options["worker_init_fn"] = functools.partial(seed_worker, base_seed=seed)
    loader = FashionLoader(
        indexed, batch_size=batch_size, sampler=sampler, num_workers=num_workers,
        drop_last=drop_last, pin_memory=pin_memory,
        generator=torch.Generator().manual_seed(seed), **options,
    )  # fmt: skip
    return loader
