"""Plain-Python references of the Rust kernels, written from docs/design.md alone.

They are slow and obvious on purpose: the property tests compare the Rust core against them.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter

import numpy as np

# Cell steps of the 8 headings, eighths of a turn clockwise from +i (docs/design.md §2).
HEADINGS = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
MOVE_OFFSET = {0: 0, 3: 2, 1: 4, 2: 6}  # MoveAhead, MoveRight, MoveBack, MoveLeft


def flat(shape, s):
    _, w, ny, npitch = shape
    i, j, y, p = s
    return ((i * w + j) * ny + y) * npitch + p


def unflat(shape, k):
    _, w, ny, npitch = shape
    p = k % npitch
    k //= npitch
    y = k % ny
    k //= ny
    return (k // w, k % w, y, p)


def step(reachable, n_yaw, n_pitch, s, action):
    """The state reached by `action` from `s`, or None when illegal."""
    h, w = reachable.shape
    i, j, y, p = s

    def ok(a, b):
        return 0 <= a < h and 0 <= b < w and bool(reachable[a, b])

    if action == 4:
        return (i, j, (y - 1) % n_yaw, p)
    if action == 5:
        return (i, j, (y + 1) % n_yaw, p)
    if action == 6:
        return (i, j, y, p - 1) if p > 0 else None
    if action == 7:
        return (i, j, y, p + 1) if p + 1 < n_pitch else None
    di, dj = HEADINGS[(y * (8 // n_yaw) + MOVE_OFFSET[action]) % 8]
    ni, nj = i + di, j + dj
    if not ok(ni, nj):
        return None
    if di and dj and not (ok(ni, j) and ok(i, nj)):
        return None
    return (ni, nj, y, p)


def plan(reachable, n_yaw, n_pitch, ucb, visited, start, candidates):
    """Returns (alpha list, key of every settled state) with the design's lexicographic key."""
    shape = (*reachable.shape, n_yaw, n_pitch)
    reach_vals = [
        ucb[s]
        for s in np.ndindex(*shape)
        if reachable[s[0], s[1]]
    ]
    lo, hi = min(reach_vals), max(reach_vals)
    scale = 1.0 / (hi - lo) if hi > lo else 0.0

    def weight(s):
        if visited[s[0], s[1]]:
            return 1.0
        return (1.0 - (ucb[s] - lo) * scale) / 2.0

    best = {start: (0.0, 0, 0.0)}
    done = set()
    heap = [(0.0, 0, 0.0, flat(shape, start))]
    while heap:
        cost, steps, neg, k = heapq.heappop(heap)
        s = unflat(shape, k)
        if s in done:
            continue
        done.add(s)
        for a in range(8):
            n = step(reachable, n_yaw, n_pitch, s, a)
            if n is None or n in done:
                continue
            key = (cost + weight(n), steps + 1, neg - ucb[n])
            if n not in best or key < best[n]:
                best[n] = key
                heapq.heappush(heap, (*key, flat(shape, n)))
    alpha = []
    for c in candidates:
        if c == start or c not in done:
            alpha.append(-math.inf)
        else:
            _, steps, neg = best[c]
            alpha.append(-neg / steps)
    return alpha, best


def discrepancy(boxes_a, classes_a, boxes_b, classes_b, region_a, region_b, min_size, border):
    def restrict(boxes, classes, r):
        n, k = Counter(), Counter()
        for (x0, y0, x1, y1), c in zip(boxes, classes, strict=True):
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            if not (r[0] <= cx <= r[2] and r[1] <= cy <= r[3]):
                continue
            n[c] += 1
            small = min(x1 - x0, y1 - y0) < min_size
            edge = min(x0 - r[0], r[2] - x1, y0 - r[1], r[3] - y1) < border
            if small or edge:
                k[c] += 1
        return n, k

    na, ka = restrict(boxes_a, classes_a, region_a)
    nb, kb = restrict(boxes_b, classes_b, region_b)
    total = 0
    for c in set(na) | set(nb):
        if na[c] >= nb[c]:
            total += max(0, na[c] - nb[c] - ka[c])
        else:
            total += max(0, nb[c] - na[c] - kb[c])
    return total


def ccms(classes, scores, features, offsets, min_score=0.05):
    """Straightforward numpy CCMS, image pair by image pair."""
    features = features.astype(np.float64)
    norms = np.linalg.norm(features, axis=1, keepdims=True)
    unit = np.divide(features, norms, out=np.zeros_like(features), where=norms > 0)
    m = len(offsets) - 1
    images = []
    for i in range(m):
        rows = np.arange(offsets[i], offsets[i + 1])
        rows = rows[scores[rows] > min_score]
        images.append(rows)

    def directed(a, b):
        num = 0.0
        for k in a:
            same = b[classes[b] == classes[k]]
            best = float(np.max(unit[same] @ unit[k])) if len(same) else -1.0
            num += float(scores[k]) * best
        return num / float(np.sum(scores[a].astype(np.float64)))

    out = np.zeros((m, m))
    for i in range(m):
        for j in range(m):
            a, b = images[i], images[j]
            if len(a) == 0 and len(b) == 0:
                out[i, j] = 1.0
            elif len(a) == 0 or len(b) == 0:
                out[i, j] = -1.0
            else:
                out[i, j] = 0.5 * (directed(a, b) + directed(b, a))
    return out


def count_score(predictions):
    """Count: the number of boxes of each frame."""
    return [float(len(boxes)) for boxes, _ in predictions]


def entropy_score(predictions):
    """Entropy: the sum over a frame's boxes of the Shannon entropy (nats) of each box's
    class-probability vector, normalised to sum 1 (an all-zero vector counts 0)."""
    out = []
    for _, probs in predictions:
        total = 0.0
        for row in probs:
            row = [max(0.0, float(p)) for p in row]
            s = sum(row)
            if s <= 0:
                continue
            # A probability too small to survive the division (a subnormal) counts 0.
            total -= sum(q * math.log(q) for q in (p / s for p in row) if q > 0)
        out.append(total)
    return out


def oracle_score(truth_classes, class_ap):
    """Oracle: the sum over a frame's ground-truth objects of 1 - AP of their class (NaN AP
    counts 0)."""
    gap = [1.0 - (0.0 if a != a else a) for a in class_ap]
    return [float(sum(gap[c] for c in classes)) for classes in truth_classes]
