"""Exact out-of-sequence processing: a time-sorted history window with state checkpoints.

002 Sec. 5: measurements "can arrive in the wrong time order, since they can be reordered thanks to the
time-stamp". We make that exact. Items (one sensor scan each) are keyed by ``(t, agent, seq)``; the filter
state is advanced by ``step(state, item)`` strictly in key order. When an item arrives whose key is behind
the newest processed key, the state is restored from the last checkpoint before it and every buffered item
after that checkpoint is re-run in key order, so the final state is *the same computation* as in-order
processing (bit-identical, including association and initiation decisions of a multi-target tracker).

An item older than ``window_s`` behind "now" is rejected as too late: counted, state untouched. "Now" is the
caller's clock when it gives one (``push_many(items, now=...)``: the live fusion server passes its own
NTP-corrected clock, so no sender's stamp can move the horizon and make other senders' data too late), else
the newest item time (offline replay, where the measurements are the only clock).
Cost: a late item re-runs the items since its checkpoint; checkpoints every ``checkpoint_period_s``.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from typing import Any, Protocol


class Clonable(Protocol):
    def clone(self) -> Clonable: ...


IN_ORDER, LATE, TOO_LATE, DUPLICATE = "in_order", "late", "too_late", "duplicate"
_BASE_KEY: tuple = (-math.inf,)


class ReorderingWindow:
    """Holds the state, the time-sorted window of items and the checkpoints (one owner thread).

    ``step(state, item)`` mutates ``state`` in place; ``state.clone()`` returns an independent copy.
    """

    def __init__(
        self,
        state: Clonable,
        step: Callable[[Any, Any], None],
        window_s: float = 3.0,
        checkpoint_period_s: float = 0.25,
    ):
        if not (window_s > 0 and checkpoint_period_s > 0):
            raise ValueError("window_s and checkpoint_period_s must be > 0")
        self.state = state
        self.step = step
        self.window_s = float(window_s)
        self.checkpoint_period_s = float(checkpoint_period_s)
        self._keys: list[tuple] = []  # sorted keys of buffered items
        self._items: list[Any] = []
        self._ck_keys: list[tuple] = [_BASE_KEY]
        self._ck_states: list[Clonable] = [state.clone()]
        self._last_key: tuple = _BASE_KEY
        self._last_ck_t = -math.inf
        self._now = None  # the caller's clock (s) at the last push, when it gives one
        self.counters = {IN_ORDER: 0, LATE: 0, TOO_LATE: 0, DUPLICATE: 0, "rollbacks": 0, "replayed": 0}

    @property
    def newest_t(self) -> float:
        return self._last_key[0]

    @property
    def last_key(self) -> tuple:
        """Key of the newest item processed (the state is the state after it)."""
        return self._last_key

    def horizon_t(self) -> float:
        """Items with t below this are too late: ``window_s`` before the caller's clock, or before the newest
        item when the caller gives no clock."""
        return (self.newest_t if self._now is None else self._now) - self.window_s

    def classify(self, key: tuple) -> str:
        if key[0] < self.horizon_t() or key <= self._ck_keys[0]:  # (at or before the base: cannot be re-run)
            return TOO_LATE
        i = bisect.bisect_left(self._keys, key)
        if i < len(self._keys) and self._keys[i] == key:
            return DUPLICATE
        return IN_ORDER if key > self._last_key else LATE

    def push(self, key: tuple, item: Any, now: float | None = None) -> str:
        """Insert one item and bring the state up to date. Returns its class (in_order, late, ...)."""
        return self.push_many([(key, item)], now)[0]

    def push_many(self, items: list[tuple[tuple, Any]], now: float | None = None) -> list[str]:
        """Insert several items, then bring the state up to date with at most one rollback.

        Same final state as pushing them one by one when none is too late (the window is a function of
        the set of items; the horizon only moves after the batch).
        ``now``: the caller's clock (s) for the too-late horizon (module doc); None: the newest item time.
        Returns the class of each item.
        """
        if now is not None and math.isfinite(now):
            self._now = float(now)
        kinds = []
        earliest = None
        new_keys = []
        for key, item in items:
            kind = self.classify(key)
            self.counters[kind] += 1
            kinds.append(kind)
            if kind in (TOO_LATE, DUPLICATE):
                continue
            i = bisect.bisect_left(self._keys, key)
            self._keys.insert(i, key)
            self._items.insert(i, item)
            new_keys.append(key)
            if earliest is None or key < earliest:
                earliest = key
        if earliest is None:
            return kinds
        try:
            if earliest > self._last_key:
                self._run(bisect.bisect_left(self._keys, earliest))
            else:
                self.counters["rollbacks"] += 1
                n_new = sum(k not in (TOO_LATE, DUPLICATE) for k in kinds)
                self.counters["replayed"] += self._rerun_from(earliest) - n_new
        except Exception:
            # ``step`` raised on one of these items: take them out again and rebuild the state without them
            # (the other items ran before, so they run again), then let the caller count the failure.
            for key in new_keys:
                i = bisect.bisect_left(self._keys, key)
                del self._keys[i], self._items[i]
            for kind in kinds:  # the batch did not happen
                self.counters[kind] -= 1
            self._rerun_from(earliest)
            raise
        self._prune()
        return kinds

    def _rerun_from(self, earliest: tuple) -> int:
        """Restore the last checkpoint strictly before ``earliest`` and re-run every item after it; returns
        how many items ran."""
        c = bisect.bisect_left(self._ck_keys, earliest) - 1  # last checkpoint strictly before
        ck_key = self._ck_keys[c]
        self.state = self._ck_states[c].clone()
        del self._ck_keys[c + 1 :], self._ck_states[c + 1 :]
        self._last_ck_t = ck_key[0]
        self._last_key = ck_key
        start = bisect.bisect_right(self._keys, ck_key)
        self._run(start)
        return len(self._keys) - start

    def _run(self, start: int) -> None:
        for j in range(start, len(self._keys)):
            key = self._keys[j]
            self.step(self.state, self._items[j])
            self._last_key = key
            if key[0] >= self._last_ck_t + self.checkpoint_period_s:
                self._ck_keys.append(key)
                self._ck_states.append(self.state.clone())
                self._last_ck_t = key[0]

    def _prune(self) -> None:
        """Keep the last checkpoint before the horizon as the base; drop what is older."""
        h = self.horizon_t()
        c = bisect.bisect_left(self._ck_keys, (h,)) - 1
        if c > 0:
            del self._ck_keys[:c], self._ck_states[:c]
        base = self._ck_keys[0]
        n = bisect.bisect_right(self._keys, base)
        if n:
            del self._keys[:n], self._items[:n]

    def __len__(self) -> int:
        return len(self._keys)

    # -- persistence (fusion_server/snapshot.py) ---------------------------------------------------------
    def export(self, max_items: int) -> tuple[tuple, Clonable, list[tuple[tuple, Any]]]:
        """``(base_key, base_state, items)`` from which :meth:`restore` rebuilds this window exactly: the
        earliest checkpoint with at most ``max_items`` buffered items after it (its state and those items).
        When even the newest checkpoint has more after it, the current state with no items (late items
        from before it are then too late after a restore). The states returned are independent copies."""
        keys = self._keys
        for ck_key, ck_state in zip(self._ck_keys, self._ck_states):
            start = bisect.bisect_right(keys, ck_key)
            if len(keys) - start <= max_items:
                return ck_key, ck_state.clone(), list(zip(keys[start:], self._items[start:]))
        return self._last_key, self.state.clone(), []

    def restore(self, base_key: tuple, base_state: Clonable, items: list[tuple[tuple, Any]],
                now: float | None = None) -> None:
        """Replace the whole window by ``base_state`` (the state after the item keyed ``base_key``) followed by
        ``items`` (keys after ``base_key``), re-run in key order: the same state as before :meth:`export`
        (the same computation). Counters restart at 0."""
        by_key = {k: it for k, it in items if k > base_key}  # (one item per key, as in the window)
        self._keys = sorted(by_key)
        self._items = [by_key[k] for k in self._keys]
        self._ck_keys, self._ck_states = [base_key], [base_state.clone()]
        self.state = base_state.clone()
        self._last_key = base_key
        self._last_ck_t = base_key[0]
        self._now = float(now) if now is not None and math.isfinite(now) else None
        self.counters = dict.fromkeys(self.counters, 0)
        self._run(0)
