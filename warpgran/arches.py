"""The clogging arch of a hopper world and its opening angles (SPEC §4; pure numpy).

The arch is the lowest chain of mutually touching grains spanning the outlet from the left inclined wall to
the right one (To, Lai & Pak, PRL 86, 71, 2001; Arevalo, Maza & Pugnaloni, PRE 74, 021303, 2006). Here:

1. the contact graph of the grains near the outlet (centres below ``search_height``), with a virtual node for
   each inclined wall (a grain touching any of its wall particles is linked to it); two bodies touch when
   their surfaces are closer than ``tolerance``;
2. the lowest spanning chain: grains are admitted in order of height until the two wall nodes connect (the
   chain whose highest grain is lowest), then the path from left to right through the admitted grains with
   the fewest grains, ties broken by the lowest sum of heights (Dijkstra);
3. the opening angle at each interior grain k of the chain (N_phi = N_g - 2 of them): the angle from the bond
   to grain k-1 counter-clockwise to the bond to grain k+1, which for a chain ordered left to right is the
   angle on the outlet side; a convex dome has every phi < 180 degrees, a "defect" phi > 180 (Lozano et al.,
   PRL 109, 068001, 2012).
"""

import dataclasses
import enum
import heapq

import numpy as np

__all__ = ["Arch", "find_arch", "opening_angles", "UnclogMode", "chain_gap", "unclog_mode", "CHAIN_GAP"]


@dataclasses.dataclass(frozen=True)
class Arch:
    """``grains`` the chain's grain indices from left to right (N_g); ``angles`` the N_g - 2 opening angles
    in degrees; ``height`` the chain's highest centre. ``spans`` is False when no chain links the walls (then
    grains and angles are empty)."""

    grains: np.ndarray
    angles: np.ndarray
    height: float
    spans: bool


def opening_angles(points: np.ndarray) -> np.ndarray:
    """Opening angles (degrees) at the interior points of a chain ordered left to right: the
    counter-clockwise angle from (p_{k-1} - p_k) to (p_{k+1} - p_k), in (0, 360)."""
    p = np.asarray(points, dtype=np.float64)
    a = p[:-2] - p[1:-1]
    b = p[2:] - p[1:-1]
    ang = np.degrees(np.arctan2(b[:, 1], b[:, 0]) - np.arctan2(a[:, 1], a[:, 0]))
    return np.mod(ang, 360.0)


def find_arch(x: np.ndarray, radius: np.ndarray, wall_x: np.ndarray, wall_radius: np.ndarray, *,
              outlet_center: float, search_height: float = 8.0, tolerance: float = 1e-3) -> Arch:
    """The clogging arch of one world (see module docstring). ``x`` (n, 2) and ``radius`` (n,) its active
    grains; ``wall_x``, ``wall_radius`` its wall particles (inclined walls; those left of ``outlet_center``
    form the left wall)."""
    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(radius, dtype=np.float64)
    near = np.flatnonzero(x[:, 1] < search_height)
    xn, rn = x[near], r[near]
    n = len(near)
    d = np.linalg.norm(xn[:, None] - xn[None], axis=-1)
    touch = d < rn[:, None] + rn[None] + tolerance
    np.fill_diagonal(touch, False)
    wx, wr = np.asarray(wall_x, dtype=np.float64), np.asarray(wall_radius, dtype=np.float64)
    dw = np.linalg.norm(xn[:, None] - wx[None], axis=-1) < rn[:, None] + wr[None] + tolerance
    left_side = wx[:, 0] < outlet_center
    on_left = (dw & left_side[None]).any(axis=1)
    on_right = (dw & ~left_side[None]).any(axis=1)
    L, R = n, n + 1
    adj = [np.flatnonzero(touch[i]).tolist() for i in range(n)] + [np.flatnonzero(on_left).tolist(),
                                                                   np.flatnonzero(on_right).tolist()]
    for i in adj[L]:
        adj[i].append(L)
    for i in adj[R]:
        adj[i].append(R)
    # 2. admit grains by height until the walls connect (union-find)
    parent = list(range(n + 2))

    def root(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    admitted = np.zeros(n + 2, dtype=bool)
    admitted[[L, R]] = True
    level = None
    for i in np.argsort(xn[:, 1], kind="stable"):
        admitted[i] = True
        for j in adj[i]:
            if admitted[j]:
                parent[root(i)] = root(j)
        if root(L) == root(R):
            level = xn[i, 1]
            break
    if level is None:
        return Arch(np.array([], dtype=np.int64), np.array([]), float("nan"), False)
    # fewest grains, then lowest total height, through admitted grains (Dijkstra on (count, height))
    best = {L: (0, 0.0)}
    prev = {}
    heap = [(0, 0.0, L)]
    while heap:
        c, h, u = heapq.heappop(heap)
        if best.get(u, (np.inf, np.inf)) < (c, h) or u == R:
            if u == R:
                break
            continue
        for v in adj[u]:
            if not admitted[v] or v == L:
                continue
            cost = (c + (v < n), h + (xn[v, 1] if v < n else 0.0))
            if cost < best.get(v, (np.inf, np.inf)):
                best[v] = cost
                prev[v] = u
                heapq.heappush(heap, (cost[0], cost[1], v))
    chain = []
    u = prev[R]
    while u != L:
        chain.append(u)
        u = prev[u]
    chain = np.array(chain[::-1], dtype=np.int64)
    return Arch(near[chain], opening_angles(xn[chain]), float(xn[chain, 1].max()), True)



class UnclogMode(enum.IntEnum):
    """How a clog ended, read from ``replicas/unclog_gap`` of a results file (docs/results.md)."""

    NOT_RECORDED = -1  # censored, failed, or a file written before the gap was recorded
    COLLAPSE = 0  # the arch broke: some chain neighbours no longer touch
    SLIDE = 1  # the arch left the outlet whole: every chain neighbour still touches


CHAIN_GAP = 0.1
"""Largest surface gap (d1) at which two chain neighbours of an arch still count as touching when the mode of
an unclogging is read (:func:`unclog_mode`). A resting arch's grains overlap (~1e-3 d1); the gaps measured at
unclogging are in docs/statistics.md."""


def chain_gap(x: np.ndarray, radius: np.ndarray) -> float:
    """The largest surface gap (d1; negative: all overlap) between chain neighbours of an arch: ``x`` (N_g, 2)
    and ``radius`` (N_g,) of its grains, left to right as stored with the clog. Read at the first look at which
    a grain centre is below the outlet, it tells how the clog ended (:func:`unclog_mode`)."""
    x = np.asarray(x, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radius, dtype=np.float64).ravel()
    if len(x) != len(r) or len(x) < 2:
        raise ValueError(f"chain_gap: need the positions and radii of the same >= 2 arch grains, got {len(x)} and "
                         f"{len(r)}")
    return float((np.linalg.norm(np.diff(x, axis=0), axis=1) - (r[:-1] + r[1:])).max())


def unclog_mode(gap, *, threshold: float = CHAIN_GAP):
    """The mode of unclogging for the chain gap(s) :func:`chain_gap` read at the unclogging (NaN: not
    recorded): SLIDE when every pair of chain neighbours still touches (gap <= ``threshold``), the arch having
    gone through the outlet in one piece, slid off its walls; COLLAPSE when some pair is apart, the arch having
    broken (Lozano et al., PRE 91, 062203, 2015, tell arches that break from arches pushed out whole). Returns
    a :class:`UnclogMode` for a scalar, an int8 array of them for an array."""
    g = np.asarray(gap, dtype=np.float64)
    mode = np.where(np.isnan(g), UnclogMode.NOT_RECORDED,
                    np.where(g <= threshold, UnclogMode.SLIDE, UnclogMode.COLLAPSE)).astype(np.int8)
    return UnclogMode(int(mode)) if mode.ndim == 0 else mode
