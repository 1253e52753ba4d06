"""The data path of the trainer: seeded, resumable, sharded batches, coupled off the critical path.

Every batch is a pure function of ``(seed, epoch, batch index)`` and the rank's slice:
the epoch's order is a permutation seeded by (seed, epoch), the noise z1 of a batch is
drawn from a generator seeded by (seed, epoch, index). So the data-order position of a
run is just ``(epoch, index)``, a resumed run rebuilds exactly the batches it would have
seen, and batches can be built ahead of time — in a thread or in worker processes —
without any shared random state.

Under DDP the GLOBAL batch ``index`` is the same on every rank; rank r takes the r-th
contiguous slice of it (``torch.tensor_split`` order). With a coupler every rank draws
the whole global batch's noise with the one-process seed, couples the whole batch and
keeps its slice, so the union of the ranks' coupled batches IS the single-process
batch: N ranks train what one process trains, and a run can be resumed with another
world size (same global ``batch_size``).
"""

from __future__ import annotations

import queue
import signal
import threading
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Optional

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler, TensorDataset
from torch.utils.data._utils.collate import default_collate

from flowkit.types import Batch

# streams of derived seeds
ORDER, NOISE, OBJECTIVE = 1, 2, 3


def derive_seed(seed: int, stream: int, *keys: int) -> int:
    """A 63-bit seed mixed from ``seed``, a stream id and integer keys (independent streams)."""
    words = np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, stream, *[int(k) for k in keys]]).generate_state(2)
    return int((int(words[0]) << 32 | int(words[1])) & 0x7FFFFFFFFFFFFFFF)


def seeded_generator(seed: int, device: str | torch.device = "cpu") -> torch.Generator:
    g = torch.Generator(device=device)
    g.manual_seed(seed)
    return g


@dataclass
class Position:
    """Where the data stream stands: the next batch to use is batch ``index`` of ``epoch``."""

    epoch: int = 0
    index: int = 0


class BatchSource:
    """Builds batch ``index`` of ``epoch`` for one rank, optionally coupled with noise.

    Args:
        data: a tensor (rows are items), a tuple/list of tensors with equal first
            dimension (e.g. ``(z0, labels)``), a ``TensorDataset`` or any map-style
            ``Dataset`` (items collated with torch's ``default_collate``).
        batch_size: GLOBAL batch size.
        drop_last / shuffle / seed: see :class:`TrainConfig`.
        rank / world_size: this process's slice of each global batch.
        coupler: when given, a batch is ``z0`` or ``(z0, labels)``; the source draws
            ``z1 ~ N(0, I)``, pairs them (within labels when given) and returns a
            :class:`flowkit.types.Batch`.
    """

    def __init__(
        self,
        data: Any,
        batch_size: int,
        drop_last: bool = True,
        shuffle: bool = True,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        coupler: Any = None,
    ) -> None:
        self.tensors: Optional[tuple[torch.Tensor, ...]] = None
        self.single = False
        if isinstance(data, torch.Tensor):
            self.tensors, self.single = (data,), True
        elif isinstance(data, TensorDataset):
            self.tensors = tuple(data.tensors)
        elif isinstance(data, (tuple, list)) and data and all(isinstance(t, torch.Tensor) for t in data):
            self.tensors = tuple(data)
        elif not (hasattr(data, "__getitem__") and hasattr(data, "__len__")):
            raise TypeError(
                f"data must be a tensor, a tuple of tensors or a map-style Dataset, got {type(data).__name__}"
            )
        if self.tensors is not None:
            n0 = self.tensors[0].shape[0]
            for i, t in enumerate(self.tensors):
                if t.shape[0] != n0:
                    raise ValueError(f"data tensor {i} has {t.shape[0]} rows but tensor 0 has {n0}")
        self.data = data
        self.n = int(self.tensors[0].shape[0]) if self.tensors is not None else len(data)
        self.batch_size = batch_size
        self.drop_last = drop_last
        self.shuffle = shuffle
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.coupler = coupler
        if batch_size % world_size:
            raise ValueError(f"batch_size {batch_size} (global) must be divisible by the world size {world_size}")
        full, rest = divmod(self.n, batch_size)
        self.steps_per_epoch = full if (drop_last or rest == 0) else full + 1
        if self.steps_per_epoch == 0:
            raise ValueError(f"batch_size {batch_size} is larger than the data ({self.n} items) and drop_last is set")
        if not drop_last and 0 < rest < world_size:
            raise ValueError(f"the last batch has {rest} items, fewer than the {world_size} ranks; set drop_last")
        self._order_epoch = -1
        self._order: Optional[torch.Tensor] = None

    @property
    def on_cpu(self) -> bool:
        """False when the data tensors live on a GPU (worker processes cannot use them)."""
        return self.tensors is None or all(t.device.type == "cpu" for t in self.tensors)

    def order(self, epoch: int) -> torch.Tensor:
        if epoch != self._order_epoch:
            if self.shuffle:
                g = seeded_generator(derive_seed(self.seed, ORDER, epoch))
                self._order = torch.randperm(self.n, generator=g)
            else:
                self._order = torch.arange(self.n)
            self._order_epoch = epoch
        assert self._order is not None
        return self._order

    def global_indices(self, epoch: int, index: int) -> torch.Tensor:
        """Dataset rows of the whole global batch ``index`` of ``epoch`` (every rank's)."""
        if not 0 <= index < self.steps_per_epoch:
            raise IndexError(f"batch index {index} outside 0..{self.steps_per_epoch - 1}")
        return self.order(epoch)[index * self.batch_size : (index + 1) * self.batch_size]

    def equal_slices(self, index: int) -> bool:
        """Whether every rank's part of global batch ``index`` has the same number of rows."""
        return min(self.batch_size, self.n - index * self.batch_size) % self.world_size == 0

    def indices(self, epoch: int, index: int) -> torch.Tensor:
        """Dataset rows of this rank's part of global batch ``index`` of ``epoch``."""
        return torch.tensor_split(self.global_indices(epoch, index), self.world_size)[self.rank]

    def gather(self, idx: torch.Tensor) -> Any:
        if self.tensors is not None:
            parts = [t[idx] for t in self.tensors]
            return parts[0] if self.single else parts
        return default_collate([self.data[i] for i in idx.tolist()])

    def build(self, epoch: int, index: int) -> Any:
        """The batch the step at position (epoch, index) trains on, for this rank."""
        if self.coupler is None:
            return self.gather(self.indices(epoch, index))
        # Every rank couples the WHOLE global batch (rows, labels, the one-process noise
        # seed) and keeps its slice. The coupling is repeated on each rank instead of
        # being done once and scattered: it needs no communication, keeps the prefetch
        # threads and worker processes free of collectives, and every rank computes the
        # same pairing from the same inputs, so the ranks cannot disagree.
        items = self.gather(self.global_indices(epoch, index))
        g = seeded_generator(noise_seed(self.seed, epoch, index))
        return rank_rows(couple(self.coupler, items, g), self.rank, self.world_size)


def noise_seed(seed: int, epoch: int, index: int) -> int:
    """The seed of global batch ``index`` of ``epoch``'s noise z1, the same on every rank.

    The trailing key 0 is the one a single process has always used, so its batches stay
    bitwise what they were.
    """
    return derive_seed(seed, NOISE, epoch, index, 0)


def rank_rows(batch: Batch, rank: int, world_size: int) -> Batch:
    """Rank ``rank``'s contiguous slice (``torch.tensor_split`` order) of a global ``batch``.

    Example:
        >>> b = rank_rows(Batch(torch.arange(5.), torch.zeros(5), torch.arange(5)), 1, 2)
        >>> b.z0.tolist(), b.cond.tolist()
        ([3.0, 4.0], [3, 4])
    """
    if world_size == 1:
        return batch

    def part(x: Optional[torch.Tensor]) -> Optional[torch.Tensor]:
        return None if x is None else torch.tensor_split(x, world_size)[rank]

    return Batch(part(batch.z0), part(batch.z1), part(batch.cond))


def couple(coupler: Any, items: Any, generator: torch.Generator) -> Batch:
    """Draw z1 ~ N(0, I) like z0 and pair; ``items`` is z0 or (z0, labels)."""
    z0, z1, labels = with_noise(items, generator)
    if labels is None:
        a, b = coupler.pair(z0, z1, generator=generator)
        return Batch(a, b, None)
    a, b, y = coupler.pair(z0, z1, y0=labels, generator=generator)
    return Batch(a, b, y)


def with_noise(items: Any, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, Optional[torch.Tensor]]:
    """``(z0, z1, labels)``: ``items`` (z0 or (z0, labels)) with z1 ~ N(0, I) drawn like z0.

    Example:
        >>> z0, z1, labels = with_noise(torch.zeros(3, 2), seeded_generator(0))
        >>> tuple(z1.shape), labels is None
        ((3, 2), True)
    """
    labels = None
    if isinstance(items, (tuple, list)):
        if len(items) == 1:
            z0 = items[0]
        elif len(items) == 2:
            z0, labels = items
        else:
            raise ValueError(f"with a coupler each data item must be z0 or (z0, labels), got {len(items)} fields")
    else:
        z0 = items
    if not isinstance(z0, torch.Tensor) or not z0.is_floating_point():
        raise ValueError(f"with a coupler the data z0 must be a floating tensor, got {type(z0).__name__}")
    # drawn on the CPU whatever the data's device: the same numbers on every machine
    z1 = torch.randn(z0.shape, generator=generator, dtype=z0.dtype).to(z0.device)
    return z0, z1, labels


class _PositionSampler(Sampler):
    """Yields (epoch, index) from a start position onwards, forever."""

    def __init__(self, start: Position, steps_per_epoch: int) -> None:
        self.start = start
        self.steps_per_epoch = steps_per_epoch

    def __iter__(self) -> Iterator[tuple[int, int]]:
        epoch, index = self.start.epoch, self.start.index
        while True:
            yield (epoch, index)
            index += 1
            if index == self.steps_per_epoch:
                epoch, index = epoch + 1, 0


class _BuildDataset(Dataset):
    def __init__(self, build: Callable[..., Any]) -> None:
        self.build = build

    def __getitem__(self, key: tuple[int, ...]) -> Any:
        return self.build(*key)


def stream_batches(source: BatchSource, start: Position, mode: str, workers: int, seed: int) -> Iterator[Any]:
    """Batches from ``start`` onwards, in order, forever.

    Args:
        mode: "inline" (built when asked), "thread" (one background thread builds the
            next batches) or "process" (``workers`` DataLoader worker processes).
    """
    return stream_built(source.build, _PositionSampler(start, source.steps_per_epoch), mode, workers, seed)


def stream_built(
    build: Callable[..., Any], keys: Iterable[tuple[int, ...]], mode: str, workers: int, seed: int
) -> Iterator[Any]:
    """``build(*key)`` for every key of ``keys``, in order, built ``mode`` (see :func:`stream_batches`).

    ``build`` must pickle (a bound method of a picklable object) for ``mode="process"``.
    """
    if mode == "inline":
        return (build(*key) for key in keys)
    if mode == "thread":
        return _threaded((build(*key) for key in keys), depth=2)
    if mode == "process":
        loader = DataLoader(
            _BuildDataset(build),
            batch_size=None,
            sampler=keys,
            num_workers=workers,
            prefetch_factor=2,
            # a generator of our own: otherwise the loader draws its worker seed from the
            # global torch RNG, which would shift dropout noise after a resume
            generator=seeded_generator(seed),
            worker_init_fn=_ignore_stop_signals,
        )
        return iter(loader)
    raise ValueError(f"unknown prefetch mode {mode!r}")


def _ignore_stop_signals(worker_id: int) -> None:
    """Workers leave SIGINT/SIGTERM to the main process: Ctrl-C reaches the whole process
    group, and a worker dying on it would fail the step the main process still finishes
    before checkpointing. Workers exit when the main process shuts the loader down."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


class _threaded:
    """Run an iterator in a daemon thread, ``depth`` items ahead; errors re-raised in order."""

    _END = object()

    def __init__(self, it: Iterator[Any], depth: int) -> None:
        self._q: "queue.Queue[Any]" = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(it,), daemon=True, name="flowkit-prefetch")
        self._thread.start()

    def _run(self, it: Iterator[Any]) -> None:
        try:
            for item in it:
                while not self._stop.is_set():
                    try:
                        self._q.put(("ok", item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
        except BaseException as exc:  # handed to the consumer, never swallowed
            self._q.put(("error", exc))
            return
        self._q.put(("end", None))

    def __iter__(self) -> "_threaded":
        return self

    def __next__(self) -> Any:
        kind, item = self._q.get()
        if kind == "ok":
            return item
        if kind == "error":
            raise item
        raise StopIteration

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def iterable_batches(data: Any, start: Position, coupler: Any, seed: int, rank: int) -> Iterator[tuple[Position, Any]]:
    """For plain iterables (e.g. a DataLoader): pass batches through, skipping the
    ``start.index`` batches of the start epoch that a resumed run has already used.

    Bitwise resumption then depends on the iterable repeating its order per epoch.
    """
    epoch, index = start.epoch, 0
    while True:
        produced = False
        for item in data:
            produced = True
            if epoch == start.epoch and index < start.index:
                index += 1
                continue
            if coupler is not None:
                # the ranks' batches of a plain iterable are their own: coupled per rank
                g = seeded_generator(derive_seed(seed, NOISE, epoch, index, rank))
                item = couple(coupler, item, g)
            yield Position(epoch, index), item
            index += 1
        if not produced:
            raise ValueError("data iterable yielded no batch in an epoch")
        epoch, index = epoch + 1, 0


def with_positions(stream: Any, start: Position, spe: int) -> Iterator[tuple[Position, Any]]:
    """``(position, batch)`` pairs of a stream that starts at ``start``, ``spe`` batches an epoch."""
    epoch, index = start.epoch, start.index
    try:
        for batch in stream:
            yield Position(epoch, index), batch
            index += 1
            if index == spe:
                epoch, index = epoch + 1, 0
    finally:
        close_stream(stream)


def close_stream(it: Any) -> None:
    """Shut a batch stream down (a generator's ``close``, a DataLoader's workers)."""
    for name in ("close", "_shutdown_workers"):
        fn = getattr(it, name, None)
        if fn is not None:
            fn()


def to_device(obj: Any, device: torch.device) -> Any:
    """A batch (tensor, :class:`Batch`, or list / tuple / dict of them) moved to ``device``."""
    if isinstance(obj, torch.Tensor):
        return obj.to(device, non_blocking=True)
    if isinstance(obj, Batch):
        return obj.to(device)
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_device(v, device) for v in obj)
    if isinstance(obj, dict):
        return {k: to_device(v, device) for k, v in obj.items()}
    return obj
