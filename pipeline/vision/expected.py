"""Which of a frame's two lights is this arm's LED: the check against where forward kinematics expects it.

The platform is a dual arm and each tool can carry an LED: the other arm's, as bright and as blurred as this
one's, can pass within tens of pixels of it, and one frame alone cannot tell them apart. Ingest keeps, per
frame, the detector's choice and its runner-up (``led_u/v``, ``led_alt_u/v``) and the FK hint: where the
nominal arm's FK through the recording's camera pose puts the LED (``led_hint_u/v``). The hint itself misses
by 19-46 px before calibration, but what it misses by (the residual, detection minus hint) comes from the
camera pose and the arm's geometry (and the servo lag): a smooth function of where the FK point is (its pixel and
depth) and how fast it moves, while the other arm's LED, on its own path, has a residual that fits no such
function. Ingest keeps the FK point's depth too (``led_hint_depth_m``). So:

1. a model of the residual, fitted from stiff to flexible (``_STAGES``: affine in the hint's pixel plus its
   velocity, then quadratic, cubic, then with inverse-depth terms), each stage refitted ``FIT_ITERATIONS``
   times to each frame's candidate nearer the model, keeping the ``FIT_KEEP`` nearest and none beyond three
   times their median (a stretch on the other light must not bend the model to it); two starts (the
   detector's choices; the runner-ups where there are some), the one with more frames within ``INLIER_PX``
   wins;
2. what the model still misses changes smoothly in time and this arm's LED is there in most frames: the
   densest cluster (``CLUSTER_PX``) of every candidate's miss over ``LOCAL_FRAMES`` frames either side is
   added back (the other light's misses spread as it moves); a second cluster at least ``TIE_SHARE`` as
   dense leaves the place in doubt (a frame with two lights there is then ambiguous);
3. a candidate within ``MATCH_PX`` of the expected place matches: the one that matches is the LED (the
   runner-up is taken when only it matches); when both match the frame is ``ambiguous``; when both candidates
   miss, or a frame's only candidate is farther than ``SINGLE_MISS_PX`` (this arm's LED hidden while the
   other shows), it is ``off_expected``; a frame with two lights and no hint is ambiguous. Ambiguous and
   off-expected frames are made not found (status ``led_not_found``), counted in the recording's detection
   figures and said in its problems.

Frames without a hint (no joint samples within 100 ms on both sides, the LED projected off the image) are
left as they are, and so is a recording with fewer than ``MIN_FRAMES`` frames holding two lights that both moved
since the frame before (``MOVING_PX``): with no second light on its own path there is nothing to tell apart (a
static false LED is the static check's), and the model's misses would only cost true frames.

Once the arm and the camera are calibrated, the gate's pass after the calibration checks the same frames again
against where the calibrated FK through the calibrated camera puts the LED, a few px off the true LED
(:func:`calibrated_choice`, pipeline.stages.gate; docs/method.md, "The other arm's LED").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

# The model of the residual (see _features and _STAGES), fitted robustly.
FIT_ITERATIONS = 12
FIT_KEEP = 0.8  # share of the frames (their nearer candidates) each refit keeps
INLIER_PX = 2.0  # of two fits, the one with more frames holding a candidate this near it wins
MIN_FRAMES = 30  # fewer frames with a hint, or with two moving lights: no check
MOVING_PX = 1.5  # two lights that both moved more than this (and less than MOVING_MAX_PX) since the frame
MOVING_MAX_PX = 20.0  # before (at most MOVING_MAX_DT_S earlier) are this arm's LED and a second light on its own path
MOVING_MAX_DT_S = 0.1
LOCAL_FRAMES = 8  # the model's miss is taken from this many frames either side
CLUSTER_PX = 3.0  # misses within this of each other are one cluster
TIE_SHARE = 0.7  # a second cluster this dense (relative to the first) leaves the expected place in doubt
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


def _features(
    hint: NDArray[np.float64], t: NDArray[np.float64], width: float, height: float, depth: NDArray[np.float64]
) -> NDArray:
    """[N, 19]: the cubic terms of the hint's place (1, x, y, ..., y^3; scaled to about [-1, 1]), the hint's
    velocity (px/s / 100), and inverse depth terms (w, wx, wy, w^2, wx^2, wxy, wy^2; w = the FK point's inverse
    depth relative to its median, minus 1; 0 without depths)."""
    x = (hint[:, 0] - width / 2) / (width / 2)
    y = (hint[:, 1] - height / 2) / (height / 2)
    if len(t) >= 2:
        vel = np.stack([np.gradient(hint[:, 0], t), np.gradient(hint[:, 1], t)], axis=1) / 100.0
    else:
        vel = np.zeros_like(hint)
    terms = [np.ones_like(x), x, y, x * x, x * y, y * y, x**3, x * x * y, x * y * y, y**3]
    # inverse depth about its median (the camera's and the arm's errors shift the pixel by less, farther off)
    w = np.nan_to_num(1.0 / depth, nan=0.0, posinf=0.0)
    w = w / max(float(np.median(w)), 1e-9) - 1.0 if np.any(w) else w
    depth_terms = [w, w * x, w * y, w * w, w * x * x, w * x * y, w * y * y]
    return np.stack([*terms, vel[:, 0], vel[:, 1], *depth_terms], axis=1)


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
        # (and none beyond 3 times the median: a stretch on the other light must not bend the model to it)
        keep = best <= min(np.quantile(best, FIT_KEEP), max(3.0 * float(np.median(best)), 1.0))
    return coef, float(np.median(best[keep]))


def _two_moving_lights(
    chosen: NDArray[np.float64], runner: NDArray[np.float64], has: NDArray[np.bool_], stamps_ns: NDArray[np.int64]
) -> int:
    """Frames holding two lights that both moved (more than MOVING_PX, less than MOVING_MAX_PX) since the frame
    before with two (at most MOVING_MAX_DT_S earlier), the two paired by the nearer match: a second light on its
    own path. A static false LED (a glint on a red object: the static check's) stays put and counts for nothing."""
    idx = np.flatnonzero(has)
    if idx.size < 2:
        return 0
    idx = idx[np.argsort(np.asarray(stamps_ns)[idx], kind="stable")]
    dt = np.diff(np.asarray(stamps_ns, dtype=np.int64)[idx]) * 1e-9
    c0, c1, r0, r1 = chosen[idx][:-1], chosen[idx][1:], runner[idx][:-1], runner[idx][1:]
    straight = np.stack([np.hypot(*(c1 - c0).T), np.hypot(*(r1 - r0).T)], axis=1)
    crossed = np.stack([np.hypot(*(r1 - c0).T), np.hypot(*(c1 - r0).T)], axis=1)
    steps = np.where((straight.sum(axis=1) <= crossed.sum(axis=1))[:, None], straight, crossed)
    moved = (steps > MOVING_PX).all(axis=1) & (steps < MOVING_MAX_PX).all(axis=1)
    return int(np.count_nonzero((dt <= MOVING_MAX_DT_S) & moved))


# The model's terms from stiff to flexible (columns of _features): affine and velocity, then quadratic, then
# cubic, then with inverse depth (linear, then quadratic). A stiff model cannot bend to follow the other light
# over part of the workspace; each stage starts from the one before's choice of candidates.
_STAGES = (
    (0, 1, 2, 10, 11),
    (0, 1, 2, 3, 4, 5, 10, 11),
    tuple(range(12)),
    tuple(range(15)),
    tuple(range(19)),
)


def _coarse_to_fine(features: NDArray, cands: NDArray, start: NDArray) -> tuple[NDArray, float]:
    """The model's prediction [N, 2] and its score (minus the frames with a candidate within INLIER_PX of it),
    fitted stage by stage (_STAGES)."""
    target = start
    for stage in _STAGES:
        coef, _ = _fit(features[:, stage], cands, target)
        pred = features[:, stage] @ coef
        dist = np.hypot(cands[..., 0] - pred[:, None, 0], cands[..., 1] - pred[:, None, 1])
        near = np.argmin(np.where(np.isfinite(dist), dist, np.inf), axis=1)
        target = cands[np.arange(len(cands)), near]
    # the score: how many frames have a candidate on the model (fewer is worse)
    best = dist[np.arange(len(cands)), near]
    return pred, -float(np.count_nonzero(best <= INLIER_PX))


def expected_position_checks(
    u: NDArray[np.float64],
    v: NDArray[np.float64],
    found: NDArray[np.bool_],
    alt_u: NDArray[np.float64],
    alt_v: NDArray[np.float64],
    hint_u: NDArray[np.float64],
    hint_v: NDArray[np.float64],
    stamps_ns: NDArray[np.int64],
    hint_depth_m: NDArray[np.float64] | None = None,
) -> ExpectedCheck:
    """The check against the FK hint's residual (see the module's docstring); ``alt_u/v`` NaN: no runner-up."""
    n = len(found)
    found = np.asarray(found, dtype=bool)
    hint = np.stack([np.asarray(hint_u, np.float64), np.asarray(hint_v, np.float64)], axis=1)
    has_hint = np.isfinite(hint).all(axis=1)
    chosen = np.stack([np.asarray(u, np.float64), np.asarray(v, np.float64)], axis=1) - hint
    runner_raw = np.stack([np.asarray(alt_u, np.float64), np.asarray(alt_v, np.float64)], axis=1)
    runner = runner_raw - hint
    ok0 = found & has_hint & np.isfinite(chosen).all(axis=1)
    ok1 = ok0 & np.isfinite(runner).all(axis=1)
    take_alt = np.zeros(n, dtype=bool)
    ambiguous = np.zeros(n, dtype=bool)
    off = np.zeros(n, dtype=bool)
    checked = np.zeros(n, dtype=bool)
    if not ok0.any():
        return ExpectedCheck(take_alt, ambiguous, off, checked)
    rows = np.flatnonzero(ok0)
    chosen_raw = chosen + hint
    if rows.size < MIN_FRAMES or _two_moving_lights(chosen_raw, runner_raw, ok1, stamps_ns) < MIN_FRAMES:
        return ExpectedCheck(take_alt, ambiguous, off, checked)
    t = (np.asarray(stamps_ns, dtype=np.int64)[rows] - int(np.min(stamps_ns))) * 1e-9
    order = np.argsort(t, kind="stable")
    rows, t = rows[order], t[order]
    span = hint[rows]
    width = max(float(np.nanmax(span[:, 0]) - np.nanmin(span[:, 0])), 1.0) + 2 * float(np.nanmin(span[:, 0]))
    height = max(float(np.nanmax(span[:, 1]) - np.nanmin(span[:, 1])), 1.0) + 2 * float(np.nanmin(span[:, 1]))
    depth = np.full(n, np.nan) if hint_depth_m is None else np.asarray(hint_depth_m, dtype=np.float64)
    features = _features(span, t, width, height, depth[rows])
    cands = np.stack([chosen[rows], np.where(ok1[rows, None], runner[rows], np.nan)], axis=1)  # [M, 2, 2]
    # two starts (the detector's choices; the runner-ups where there are some): the better fit wins
    runner_first = np.where(ok1[rows, None], cands[:, 1], cands[:, 0])
    fits = [_coarse_to_fine(features, cands, cands[:, 0]), _coarse_to_fine(features, cands, runner_first)]
    pred = min(fits, key=lambda fit: fit[1])[0]
    # what the model misses changes smoothly in time, and this arm's LED is there in most frames: the densest
    # cluster of every candidate's miss over the frames around (the other light's misses spread as it moves
    # on its own path) gives the local correction; a second cluster nearly as dense leaves it in doubt
    miss = cands - pred[:, None, :]  # [M, 2, 2], NaN: no runner-up
    local = np.zeros((len(rows), 2))
    doubt = np.zeros(len(rows), dtype=bool)
    for k in range(len(rows)):
        lo, hi = max(k - LOCAL_FRAMES, 0), min(k + LOCAL_FRAMES + 1, len(rows))
        pts = miss[lo:hi].reshape(-1, 2)
        pts = pts[np.isfinite(pts[:, 0]) & (np.hypot(pts[:, 0], pts[:, 1]) <= SINGLE_MISS_PX + MATCH_PX)]
        if not len(pts):
            continue
        d = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
        counts = (d <= CLUSTER_PX).sum(axis=1)
        # the densest, and of equals the smallest miss (first of those: the frames' order)
        seed = int(np.lexsort((np.hypot(pts[:, 0], pts[:, 1]), -counts))[0])
        local[k] = np.median(pts[d[seed] <= CLUSTER_PX], axis=0)
        others = d[seed] > 2.0 * CLUSTER_PX
        doubt[k] = bool(others.any()) and counts[others].max() >= TIE_SHARE * counts[seed]
    expected = pred + local
    d = np.hypot(cands[..., 0] - expected[:, None, 0], cands[..., 1] - expected[:, None, 1])
    m0 = d[:, 0] <= MATCH_PX
    m1 = np.isfinite(d[:, 1]) & (d[:, 1] <= MATCH_PX)
    single = ~np.isfinite(d[:, 1])
    both = np.isfinite(d[:, 1])
    checked[rows] = True
    ambiguous[rows] = (m0 & m1) | (doubt & both)
    take_alt[rows] = m1 & ~m0 & ~ambiguous[rows]
    off[rows] = ~m0 & ~m1 & ~ambiguous[rows] & (~single | (d[:, 0] > SINGLE_MISS_PX))
    # two lights in a frame the check cannot reach (no hint): nothing tells them apart
    ambiguous |= found & ~has_hint & np.isfinite(runner_raw).all(axis=1)
    return ExpectedCheck(take_alt, ambiguous, off, checked)


# The check against the calibrated references (the gate's pass after the calibration).
CALIBRATED_NEAR_PX = 10.0  # at 640 px wide (scaled with the width): a light this near where the calibrated FK puts
# the LED is on it. The true LED misses that place by p99.9 3.2-4.8 px per session (bench/second_led.py, seeds 1 3 5
# 6 7; pooled 7.6 px, at most 8.3), the other arm's LED never came nearer than 14.1 px (docs/method.md)
CALIBRATED_WIDTH_PX = 640


@dataclass(frozen=True)
class CalibratedChoice:
    """Per-frame outcome of :func:`calibrated_choice` (arrays [N]).

    ``pick``: the candidate that is this arm's LED (0: ``a``, 1: ``b``; -1: none); ``ambiguous``: both
    candidates are near the expected place; ``off_expected``: a candidate, but none near it; ``checked``: the frame
    had an expected place and a candidate."""

    pick: NDArray[np.int64]
    ambiguous: NDArray[np.bool_]
    off_expected: NDArray[np.bool_]
    checked: NDArray[np.bool_]


def calibrated_near_px(width: int) -> float:
    """:data:`CALIBRATED_NEAR_PX` for an image ``width`` px wide (the misses scale with the focal length)."""
    return CALIBRATED_NEAR_PX * float(width) / CALIBRATED_WIDTH_PX


def calibrated_choice(
    expected_uv: NDArray[np.float64], a_uv: NDArray[np.float64], b_uv: NDArray[np.float64], near_px: float
) -> CalibratedChoice:
    """Which of a frame's two lights (``a_uv``, ``b_uv`` [N, 2], NaN: none) is this arm's LED, once the arm and the
    camera are calibrated: where the calibrated FK through the calibrated camera puts the LED (``expected_uv``
    [N, 2], NaN: none) misses the true LED by a few px, so the one candidate within ``near_px`` of it is the LED;
    both within it: ambiguous; neither: off expected (this arm's LED is not among them: hidden, or pushed out of
    the top two by a third light)."""
    exp = np.asarray(expected_uv, dtype=np.float64).reshape(-1, 2)
    a = np.asarray(a_uv, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(b_uv, dtype=np.float64).reshape(-1, 2)
    with np.errstate(invalid="ignore"):
        da = np.hypot(*(a - exp).T)
        db = np.hypot(*(b - exp).T)
    near_a = np.isfinite(da) & (da <= near_px)
    near_b = np.isfinite(db) & (db <= near_px)
    checked = np.isfinite(exp).all(axis=1) & (np.isfinite(a).all(axis=1) | np.isfinite(b).all(axis=1))
    pick = np.full(len(exp), -1, dtype=np.int64)
    pick[near_a & ~near_b] = 0
    pick[near_b & ~near_a] = 1
    return CalibratedChoice(
        pick=pick, ambiguous=near_a & near_b, off_expected=checked & ~near_a & ~near_b, checked=checked
    )
