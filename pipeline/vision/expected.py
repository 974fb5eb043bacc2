"""Which of a frame's two lights is this arm's LED: the check against where forward kinematics expects it.

The platform is a dual arm and each tool can carry an LED: the other arm's, as bright and as blurred as this
one's, can pass within tens of pixels of it, and one frame alone cannot tell them apart. Ingest keeps, per
frame, the detector's choice and its runner-up (``led_u/v``, ``led_alt_u/v``) and the FK hint: where the
nominal arm's FK through the recording's camera pose puts the LED (``led_hint_u/v``). The hint itself misses
by 19-46 px before calibration, but what it misses by (the residual, detection minus hint) comes from the
camera pose and the arm's geometry (and the servo lag): it is a smooth function of where the hint is and how
fast it moves, while the other arm's LED, on its own path, has a residual that fits no such function. So:

1. a model of the residual, quadratic in the hint's place in the image plus the hint's velocity, fitted to
   each frame's candidate nearer the model, refitted ``FIT_ITERATIONS`` times on the ``FIT_KEEP`` nearest
   (two starts: the detector's choices, and the runner-ups where there are some; the better fit wins);
2. what the model misses changes smoothly in time: the median miss over ``LOCAL_FRAMES`` frames either side
   (misses beyond ``SINGLE_MISS_PX`` left out) is added back, giving where the LED is expected in the frame;
3. a candidate within ``MATCH_PX`` of that place matches: the one that matches is the LED (the runner-up is
   taken when only it matches); when both match the frame is ``ambiguous``; when both candidates miss, or a
   frame's only candidate is farther than ``SINGLE_MISS_PX`` (this arm's LED hidden while the other shows),
   it is ``off_expected``. Both kinds are made not found (status ``led_not_found``), counted in the
   recording's detection figures and said in its problems.

Frames without a hint (no joint samples within 100 ms on both sides, the LED projected off the image) are
left as they are, and so is a recording with fewer than ``MIN_FRAMES`` frames holding a runner-up: with no
second light seen there is nothing to tell apart (and the model's misses at the workspace's edges would
only cost true frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# The model of the residual: quadratic in the hint's place in the image, plus its velocity (servo lag).
FIT_ITERATIONS = 12
FIT_KEEP = 0.8  # share of the frames (their nearer candidates) each refit keeps
MIN_FRAMES = 30  # fewer frames with a hint, or with a runner-up: no check
LOCAL_FRAMES = 5  # the model's error is smoothed over this many frames either side
MATCH_PX = 5.0  # a candidate within this of the expected place matches
SINGLE_MISS_PX = 12.0  # a frame's only candidate this far off the expected place is not the LED


@dataclass(frozen=True)
class ExpectedCheck:
    """Per-frame outcome of :func:`expected_position_checks` (arrays [N] in the order given).

    ``take_alt``: the runner-up is the LED (the detector's choice was the other light); ``ambiguous``: both
    candidates match the expected position, or the expected position itself is in doubt; ``off_expected``:
    found, but no candidate is where the LED is expected; ``checked``: the frame had an expected position."""

    take_alt: NDArray[np.bool_]
    ambiguous: NDArray[np.bool_]
    off_expected: NDArray[np.bool_]
    checked: NDArray[np.bool_]


def _features(hint: NDArray[np.float64], t: NDArray[np.float64], width: float, height: float) -> NDArray:
    """[N, 8]: 1, x, y, x^2, xy, y^2 of the hint (scaled to about [-1, 1]) and the hint's velocity (px/s / 100)."""
    x = (hint[:, 0] - width / 2) / (width / 2)
    y = (hint[:, 1] - height / 2) / (height / 2)
    if len(t) >= 2:
        vel = np.stack([np.gradient(hint[:, 0], t), np.gradient(hint[:, 1], t)], axis=1) / 100.0
    else:
        vel = np.zeros_like(hint)
    return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y, vel[:, 0], vel[:, 1]], axis=1)


def _fit(features: NDArray, cands: NDArray, start: NDArray) -> tuple[NDArray, float]:
    """A robust least-squares model of the residual (iteratively: each frame's candidate nearer the model,
    the FIT_KEEP nearest of those refitted), from the residuals ``start`` [N, 2]; its coefficients and the
    median distance of the kept frames."""
    target = start
    keep = np.ones(len(features), dtype=bool)
    coef = np.zeros((features.shape[1], 2))
    for _ in range(FIT_ITERATIONS):
        coef, *_ = np.linalg.lstsq(features[keep], target[keep], rcond=None)
        pred = features @ coef
        dist = np.hypot(cands[..., 0] - pred[:, None, 0], cands[..., 1] - pred[:, None, 1])  # [N, 2], NaN: none
        near = np.nanargmin(np.where(np.isfinite(dist), dist, np.inf), axis=1)
        target = cands[np.arange(len(cands)), near]
        best = dist[np.arange(len(cands)), near]
        keep = best <= np.quantile(best, FIT_KEEP)
    return coef, float(np.median(best[keep]))


def expected_position_checks(
    u: NDArray[np.float64],
    v: NDArray[np.float64],
    found: NDArray[np.bool_],
    alt_u: NDArray[np.float64],
    alt_v: NDArray[np.float64],
    hint_u: NDArray[np.float64],
    hint_v: NDArray[np.float64],
    stamps_ns: NDArray[np.int64],
) -> ExpectedCheck:
    """The check against the FK hint's residual (see the module's docstring); ``alt_u/v`` NaN: no runner-up."""
    n = len(found)
    found = np.asarray(found, dtype=bool)
    hint = np.stack([np.asarray(hint_u, np.float64), np.asarray(hint_v, np.float64)], axis=1)
    has_hint = np.isfinite(hint).all(axis=1)
    chosen = np.stack([np.asarray(u, np.float64), np.asarray(v, np.float64)], axis=1) - hint
    runner = np.stack([np.asarray(alt_u, np.float64), np.asarray(alt_v, np.float64)], axis=1) - hint
    ok0 = found & has_hint & np.isfinite(chosen).all(axis=1)
    ok1 = ok0 & np.isfinite(runner).all(axis=1)
    take_alt = np.zeros(n, dtype=bool)
    ambiguous = np.zeros(n, dtype=bool)
    off = np.zeros(n, dtype=bool)
    checked = np.zeros(n, dtype=bool)
    if not ok0.any():
        return ExpectedCheck(take_alt, ambiguous, off, checked)
    rows = np.flatnonzero(ok0)
    if rows.size < MIN_FRAMES or np.count_nonzero(ok1) < MIN_FRAMES:  # (no second light seen: nothing to tell)
        return ExpectedCheck(take_alt, ambiguous, off, checked)
    t = (np.asarray(stamps_ns, dtype=np.int64)[rows] - int(np.min(stamps_ns))) * 1e-9
    order = np.argsort(t, kind="stable")
    rows, t = rows[order], t[order]
    span = hint[rows]
    width = max(float(np.nanmax(span[:, 0]) - np.nanmin(span[:, 0])), 1.0) + 2 * float(np.nanmin(span[:, 0]))
    height = max(float(np.nanmax(span[:, 1]) - np.nanmin(span[:, 1])), 1.0) + 2 * float(np.nanmin(span[:, 1]))
    features = _features(span, t, width, height)
    cands = np.stack([chosen[rows], np.where(ok1[rows, None], runner[rows], np.nan)], axis=1)  # [M, 2, 2]
    # two starts (the detector's choices; the runner-ups where there are some): the better fit wins
    runner_first = np.where(ok1[rows, None], cands[:, 1], cands[:, 0])
    fits = [_fit(features, cands, cands[:, 0]), _fit(features, cands, runner_first)]
    coef = min(fits, key=lambda fit: fit[1])[0]
    pred = features @ coef
    dist = np.hypot(cands[..., 0] - pred[:, None, 0], cands[..., 1] - pred[:, None, 1])
    near = np.nanargmin(np.where(np.isfinite(dist), dist, np.inf), axis=1)
    # what the model misses changes smoothly in time: its median over the frames around, from their nearer
    # candidates, is added back
    # (misses beyond SINGLE_MISS_PX are another light's, while the LED is hidden: left out)
    miss = cands[np.arange(len(rows)), near] - pred
    miss[np.hypot(miss[:, 0], miss[:, 1]) > SINGLE_MISS_PX] = np.nan
    local = np.zeros_like(miss)
    for k in range(len(rows)):
        lo, hi = max(k - LOCAL_FRAMES, 0), min(k + LOCAL_FRAMES + 1, len(rows))
        near_k = miss[lo:hi]
        near_k = near_k[np.isfinite(near_k[:, 0])]
        if len(near_k):
            local[k] = np.median(near_k, axis=0)
    expected = pred + local
    d = np.hypot(cands[..., 0] - expected[:, None, 0], cands[..., 1] - expected[:, None, 1])
    m0 = d[:, 0] <= MATCH_PX
    m1 = np.isfinite(d[:, 1]) & (d[:, 1] <= MATCH_PX)
    single = ~np.isfinite(d[:, 1])
    checked[rows] = True
    ambiguous[rows] = m0 & m1
    take_alt[rows] = m1 & ~m0
    off[rows] = ~m0 & ~m1 & (~single | (d[:, 0] > SINGLE_MISS_PX))
    return ExpectedCheck(take_alt, ambiguous, off, checked)


def _expected_at(times: NDArray[np.float64], res: NDArray[np.float64], at: float) -> NDArray[np.float64]:
    """The members' residual at time ``at``: a straight line over time (least squares), or their median when
    they span too little time to fit one."""
    span = float(times.max() - times.min()) if times.size else 0.0
    if times.size < 3 or span < 0.1:
        return np.median(res, axis=0)
    design = np.stack([np.ones_like(times), times - at], axis=1)
    coef, *_ = np.linalg.lstsq(design, res, rcond=None)
    return coef[0]
