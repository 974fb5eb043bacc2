"""DepthPairer: its expire fast path (only the oldest pending frames looked at while frames come in
log-time order) pairs exactly as a full scan after every message does."""

from __future__ import annotations

import random

import pytest

from pipeline.sync.stamps import DepthPairer


class ScanningPairer(DepthPairer):
    """The reference: the same pairing rules with the fast path off, every pending frame looked at on every
    ``expire`` (the full scan DepthPairer falls back to once frames come out of order)."""

    def _anything_before(self, cutoff: int) -> bool:
        return True


def _stream(rng: random.Random, n: int, in_order: bool) -> list[tuple[str, int, int]]:
    """(kind, header stamp, log time) of a camera's color and depth frames: drops, repeats, jitter, and
    log times in order or (``in_order=False``) shuffled a little."""
    events = []
    period = 33_000_000
    for i in range(n):
        stamp = i * period
        for kind in ("color", "depth"):
            if rng.random() < 0.15:
                continue  # dropped
            s = stamp + (rng.choice((0, 0, 0, 2_000_000, -3_000_000)) if kind == "depth" else 0)
            log = stamp + rng.randrange(0, 80_000_000)  # transport delay up to 80 ms
            events.append((kind, s, log))
            if rng.random() < 0.05:
                events.append((kind, s, log + rng.randrange(1, 5_000_000)))  # a repeated stamp
    events.sort(key=lambda e: e[2])
    if not in_order:
        for _ in range(n // 5):
            i = rng.randrange(len(events) - 1)
            events[i], events[i + 1] = events[i + 1], events[i]
    return events


def _pairs(cls: type, events: list[tuple[str, int, int]], max_pending: int) -> list[tuple[int, int, int]]:
    out: list[tuple[int, int, int]] = []
    pairer = cls(10_000_000, 50_000_000, lambda idx, depth, stamp: out.append((idx, depth, stamp)), max_pending)
    color = 0
    for kind, stamp, log in events:
        if kind == "color":
            pairer.add_color(color, stamp, log)
            color += 1
        else:
            pairer.add_depth(stamp, stamp // 1000 + log % 7, log)  # a payload that tells frames apart
        pairer.expire(log)
    pairer.expire(0, final=True)
    return out


@pytest.mark.parametrize("in_order", [True, False])
@pytest.mark.parametrize("max_pending", [64, 3])
def test_pairs_as_a_full_scan_does(in_order: bool, max_pending: int) -> None:
    for seed in range(20):
        events = _stream(random.Random(seed), 300, in_order)
        expected = _pairs(ScanningPairer, events, max_pending)
        assert len(expected) > 100
        assert _pairs(DepthPairer, events, max_pending) == expected, f"seed {seed}"
