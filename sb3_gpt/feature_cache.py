"""``FeatureCache``: a frozen backbone's features, remembered by the content of the observation.

With ``GPTQPolicy(freeze_backbone=True)`` (the regularised fine-tuning of the ``occluded`` preset) the backbone is
a fixed function, yet a DQN gradient step runs it on the replay batch and on its next observations, and ``predict``
runs it again on every new observation. Most of that is repeated work: each transition's observation was already
encoded when the agent acted on it, and its next observation is the next transition's observation. The cache keeps
the features of every observation encoded, keyed by its bytes, so a replay batch costs a lookup and the encoding of
what was never seen (the first random steps, terminal observations).

Contract:

- The features returned are the backbone's on these exact bytes, computed earlier possibly in a batch of another
  size: equal up to float rounding (about 1e-7 relative: matrix products add in another order at other sizes), not
  bit for bit.
- Valid for one set of weights. The cache keeps a copy of the weights its entries were computed with; a backbone
  whose parameters changed since its last lookup (their version counters, which every in-place write bumps:
  ``load_state_dict``, an optimizer step, SB3's target update) is compared with that copy, and where they differ
  the entries are dropped. So the target network, which SB3 overwrites with the (same, frozen) online weights
  every ``target_update_interval``, shares the online network's cache.
- It returns no gradient: :class:`~sb3_gpt.policy.GPTFeaturesExtractor` uses it only where none could reach the
  backbone (gradients off, or no backbone parameter requires one).
- Keys are two 64-bit hashes of the observation's bytes (Python's of the bytes, and a multiply-add hash of its
  64-bit words): two different observations share a key with a probability of about ``2^-64`` per pair.
- At most ``capacity`` entries (the oldest are overwritten first); storage grows as entries arrive.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch as th

DEFAULT_CAPACITY = 1 << 18  # 262,144 observations: a 100k-transition replay buffer and its next observations
_FIRST_ROWS = 1024


class FeatureCache:
    """The features of a frozen backbone by observation content. See the module docstring.

    :param capacity: the most observations remembered (``>= 1``)
    """

    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity < 1:
            raise ValueError(f"FeatureCache capacity must be a positive int, got {capacity!r}")
        self.capacity = capacity
        self._slots: dict[tuple[int, int], int] = {}
        self._keys: list[tuple[int, int]] = []  # the key in each slot
        self._store: th.Tensor | None = None
        self._next = 0  # the slot the next new entry takes (a ring once full)
        self._weights: list[th.Tensor] | None = None  # what the entries were computed with
        self._seen_versions: dict[int, tuple[int, ...]] = {}  # a backbone's first parameter's id -> the versions
        # of its parameters when last checked
        self._word_weights: np.ndarray | None = None
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._slots)

    def clear(self) -> None:
        """Forget every entry and the weights they belong to."""
        self._slots.clear()
        self._keys.clear()
        self._store, self._next, self._weights = None, 0, None
        self._seen_versions.clear()

    def features(self, parameters: Sequence[th.Tensor], observations: th.Tensor,
                 compute: Callable[[th.Tensor], th.Tensor]) -> th.Tensor:
        """``compute(observations)``, from the cache where these observations were seen with these weights.

        :param parameters: the backbone's parameters, all that ``compute`` depends on besides the observations
            (checked against the entries' weights)
        :param observations: ``(B, ...)``
        :param compute: the backbone's features of a batch, ``(M, ...) -> (M, D)``, for the ones not cached
        :return: ``(B, D)``, on ``observations``' device, without gradient
        """
        self._check_weights(parameters)
        keys = self._keys_of(observations)
        slots = [self._slots.get(key, -1) for key in keys]
        new: dict[tuple[int, int], int] = {}  # each unseen key once (a batch may hold an observation twice)
        for i, slot in enumerate(slots):
            if slot < 0:
                new.setdefault(keys[i], i)
        misses = sum(slot < 0 for slot in slots)
        self.hits += len(keys) - misses
        self.misses += misses
        if not new:
            return self._store[th.as_tensor(slots, device=self._store.device)].to(observations.device)
        with th.no_grad():
            computed = compute(observations[th.as_tensor(list(new.values()), device=observations.device)]).detach()
        if self._store is None:
            self._store = _normal_empty((min(_FIRST_ROWS, self.capacity), computed.shape[1]), computed)
        out = th.empty((len(keys), computed.shape[1]), dtype=computed.dtype, device=computed.device)
        hit = [i for i, slot in enumerate(slots) if slot >= 0]
        if hit:  # read before new entries may overwrite these slots
            out[th.as_tensor(hit, device=out.device)] = self._store[
                th.as_tensor([slots[i] for i in hit], device=self._store.device)].to(out.device)
        row_of = {key: row for row, key in enumerate(new)}
        missing = [i for i, slot in enumerate(slots) if slot < 0]
        out[th.as_tensor(missing, device=out.device)] = computed[
            th.as_tensor([row_of[keys[i]] for i in missing], device=computed.device)]
        for row, key in enumerate(new):
            self._insert(key, computed[row])
        return out

    def _insert(self, key: tuple[int, int], features: th.Tensor) -> None:
        slot = self._next
        if slot == len(self._keys):  # not yet full: a new slot, storage doubled when it runs out
            if slot == len(self._store):
                grown = _normal_empty((min(2 * len(self._store), self.capacity), self._store.shape[1]), self._store)
                grown[:slot] = self._store
                self._store = grown
            self._keys.append(key)
        else:  # full: the oldest entry goes
            del self._slots[self._keys[slot]]
            self._keys[slot] = key
        self._store[slot] = features
        self._slots[key] = slot
        self._next = (slot + 1) % self.capacity

    def _keys_of(self, observations: th.Tensor) -> list[tuple[int, int]]:
        rows = np.ascontiguousarray(observations.detach().cpu().numpy()).reshape(len(observations), -1)
        raw = rows.view(np.uint8)
        pad = (-raw.shape[1]) % 8
        if pad:
            raw = np.concatenate([raw, np.zeros((len(raw), pad), np.uint8)], axis=1)
        words = raw.view(np.uint64)
        if self._word_weights is None or len(self._word_weights) != words.shape[1]:
            # odd multipliers, from a fixed seed so that runs are reproducible
            rng = np.random.default_rng(0x5EED)
            self._word_weights = rng.integers(0, 2**63, words.shape[1], dtype=np.uint64) * np.uint64(2) + np.uint64(1)
        with np.errstate(over="ignore"):
            second = (words * self._word_weights).sum(axis=1, dtype=np.uint64)
        return [(hash(row.tobytes()), int(h)) for row, h in zip(raw, second)]

    def _check_weights(self, params: Sequence[th.Tensor]) -> None:
        versions = tuple(p._version for p in params)
        owner = id(params[0]) if params else 0  # a backbone is known by its first parameter
        if self._seen_versions.get(owner) == versions:
            return
        if self._weights is not None and (len(self._weights) != len(params) or not all(
                w.shape == p.shape and th.equal(w, p.detach().to(w.device)) for w, p in zip(self._weights, params))):
            self.clear()  # other weights: every entry is stale
        if self._weights is None:
            self._weights = [p.detach().clone() for p in params]
        self._seen_versions[owner] = versions


def _normal_empty(shape: tuple[int, int], like: th.Tensor) -> th.Tensor:
    """An uninitialised tensor of ``like``'s dtype and device that is never an inference tensor, so entries made
    inside ``torch.inference_mode`` (``predict``) can be written into it later outside it (a gradient step)."""
    with th.inference_mode(False):
        return th.empty(shape, dtype=like.dtype, device=like.device)
