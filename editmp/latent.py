"""The latent dimension a set of demonstrations asks for: the affine bound and the default choice.

The *affine bound* of a demonstration set: for each k, the share of demonstrations that the best
k-dimensional affine subspace of their TCP paths (8 waypoints x 3 coordinates, PCA) reproduces
within each coverage threshold, by the mean per-waypoint TCP distance that coverage counts
(:mod:`editmp.coverage`). A generator with a k-dimensional latent can do better than its best
affine fit, but the bound shows how many independent directions the demonstrations vary in.

``editmp train`` takes its latent dimension from it (:func:`choose_latent`): k_bound, the smallest k
whose bound reaches the coverage target (:data:`COVERAGE_TARGET`: 99.6 % within 10 mm and 90 %
within 5 mm, the target the shipped models were trained to), times :data:`HEADROOM`, rounded up to a
multiple of :data:`MULTIPLE`. Why the headroom: a GAN trained for minutes does not reach its affine
bound. Measured on the 512 high-variance demonstrations per task (``benchmarks/ablate_latent.py``,
``benchmarks/results/ablation_latent.json``, k = 4 .. 16 in steps of 2): the bound reaches the
target at k <= 4 for the rectangle, k in (10, 12] for avoid and k in (12, 14] for chair, while 15 minutes of training reached
it with a latent of 8, 16 and 32 (chair with 16: 94.9 / 39.6 %, with 24: 99.8 / 79.3 %, with 32:
100 / 95.9 %). Twice the bound, rounded up to a multiple of 8, gives 8, 24 and 32 (the shipped
models: 8, 16, 32).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safety import InvalidInputError, tcp_positions

__all__ = ["AffineBound", "LatentChoice", "affine_bound", "affine_bound_tcp", "choose_latent", "COVERAGE_TARGET",
           "HEADROOM", "MULTIPLE"]

#: (threshold [m], share) pairs the bound must reach: the shipped models' coverage target
COVERAGE_TARGET = ((0.010, 0.996), (0.005, 0.90))
HEADROOM = 2.0  #: the latent is this many times the affine bound's k ...
MULTIPLE = 8  #: ... rounded up to a multiple of this


@dataclass(frozen=True)
class AffineBound:
    """The affine bound of a demonstration set.

    ks: the dimensions k (0 .. min(24, N - 1)); thresholds [m]; shares: (len(ks), len(thresholds)),
    the share of demonstrations within each threshold of their k-dimensional fit; median: (len(ks),)
    the median distance [m]; n: the number of demonstrations.
    """

    ks: tuple[int, ...]
    thresholds: tuple[float, ...]
    shares: np.ndarray
    median: np.ndarray
    n: int

    def share(self, k: int, threshold: float) -> float:
        """The share within ``threshold`` [m] at dimension k (k beyond the last: the last, an exact fit)."""
        i = self.ks.index(min(int(k), self.ks[-1]))
        return float(self.shares[i, self.thresholds.index(threshold)])

    def to_dict(self, ks=None) -> dict:
        """{str(k): {"cov10": ..., "cov5": ..., "median_mm": ...}} (the shares named by threshold in mm)."""
        out = {}
        for i, k in enumerate(self.ks):
            if ks is not None and k not in ks:
                continue
            d = {f"cov{t * 1e3:g}": float(self.shares[i, j]) for j, t in enumerate(self.thresholds)}
            d["median_mm"] = float(self.median[i] * 1e3)
            out[str(k)] = d
        return out


@dataclass(frozen=True)
class LatentChoice:
    """The latent dimension chosen for a set: ``latent``, from ``k_bound`` (the smallest k whose
    affine bound reaches ``target``), ``headroom`` and ``multiple``; the ``bound`` itself."""

    latent: int
    k_bound: int
    bound: AffineBound
    target: tuple
    headroom: float
    multiple: int

    def summary(self) -> str:
        tgt = " and ".join(f"{s * 100:g} % within {t * 1e3:g} mm" for t, s in self.target)
        at = ", ".join(f"{self.bound.share(self.k_bound, t) * 100:.1f} % within {t * 1e3:g} mm" for t, _ in self.target)
        prev = ""
        if self.k_bound > 0:
            prev = "; k = {}: {}".format(self.k_bound - 1, ", ".join(
                f"{self.bound.share(self.k_bound - 1, t) * 100:.1f} %" for t, _ in self.target))
        return (f"latent dimension {self.latent}: the demonstrations' affine bound (the best k-dimensional affine "
                f"fit of their {self.bound.n} TCP paths) reaches {tgt} at k = {self.k_bound} ({at}{prev}); "
                f"{self.headroom:g} x {self.k_bound}, rounded up to a multiple of {self.multiple}")


def affine_bound_tcp(P, thresholds=(0.010, 0.005)) -> AffineBound:
    """The affine bound of TCP paths ``P`` (N, 8, 3) [m] (see the module docstring).

    Raises:
        InvalidInputError: P not finite of shape (N, 8, 3) with N >= 2, thresholds not > 0.
    """
    P = np.asarray(P, float)
    if P.ndim != 3 or P.shape[1:] != (8, 3) or len(P) < 2 or not np.all(np.isfinite(P)):
        raise InvalidInputError("P", "finite TCP paths of shape (N, 8, 3), N >= 2", getattr(P, "shape", P))
    thresholds = tuple(float(t) for t in thresholds)
    if not thresholds or any(not t > 0 for t in thresholds):
        raise InvalidInputError("thresholds", "distances > 0 [m]", thresholds)
    N = len(P)
    X = P.reshape(N, 24)
    Xm = X - X.mean(0)
    _, _, Vt = np.linalg.svd(Xm, full_matrices=False)
    C = Xm @ Vt.T  # (N, r): coordinates along the principal directions
    ks = tuple(range(0, min(24, N - 1) + 1))
    shares = np.empty((len(ks), len(thresholds)))
    median = np.empty(len(ks))
    for i, k in enumerate(ks):
        R = Xm - C[:, :k] @ Vt[:k]
        err = np.linalg.norm(R.reshape(N, 8, 3), axis=2).mean(1)
        shares[i] = [(err < t).mean() for t in thresholds]
        median[i] = np.median(err)
    return AffineBound(ks, thresholds, shares, median, N)


def affine_bound(joints, tcp=None, thresholds=(0.010, 0.005)) -> AffineBound:
    """The affine bound of demonstrations ``joints`` (N, 8, 6) [rad], by the TCP paths of ``tcp``
    (4, 4) in tool0 (default tool0 itself)."""
    joints = np.asarray(joints, float)
    if joints.ndim != 3 or joints.shape[1:] != (8, 6):
        raise InvalidInputError("joints", "demonstrations of shape (N, 8, 6)", f"shape {joints.shape}")
    return affine_bound_tcp(tcp_positions(joints, tcp), thresholds)


def choose_latent(joints=None, tcp=None, *, P=None, target=COVERAGE_TARGET, headroom: float = HEADROOM,
                  multiple: int = MULTIPLE) -> LatentChoice:
    """The latent dimension for demonstrations ``joints`` (N, 8, 6) with the tool's ``tcp`` (or TCP
    paths ``P`` (N, 8, 3)): ``max(multiple, ceil(headroom * k_bound / multiple) * multiple)``, where
    k_bound is the smallest k whose affine bound reaches every (threshold, share) of ``target``
    (an exact fit, k = min(24, N - 1), when none smaller does). ``headroom=1, multiple=1``: k_bound.

    Raises:
        InvalidInputError: bad demonstrations, target, headroom or multiple.
    """
    if not (isinstance(headroom, (int, float)) and math.isfinite(headroom) and headroom >= 1):
        raise InvalidInputError("headroom", "a factor >= 1", headroom)
    if isinstance(multiple, bool) or not isinstance(multiple, int) or multiple < 1:
        raise InvalidInputError("multiple", "an integer >= 1", multiple)
    try:
        target = tuple((float(t), float(s)) for t, s in target)
    except (TypeError, ValueError):
        raise InvalidInputError("target", "(threshold [m], share) pairs", target) from None
    if not target or any(not (t > 0 and 0 < s <= 1) for t, s in target):
        raise InvalidInputError("target", "(threshold > 0 [m], share in (0, 1]) pairs", target)
    thresholds = tuple(t for t, _ in target)
    if P is not None:
        bound = affine_bound_tcp(P, thresholds)
    elif joints is not None:
        bound = affine_bound(joints, tcp, thresholds)
    else:
        raise InvalidInputError("joints", "demonstrations (N, 8, 6) or TCP paths P (N, 8, 3)", None)
    k_bound = bound.ks[-1]
    for i, k in enumerate(bound.ks):
        if all(bound.shares[i, j] >= s for j, (_, s) in enumerate(target)):
            k_bound = k
            break
    latent = max(multiple, int(math.ceil(headroom * k_bound / multiple - 1e-9)) * multiple)
    return LatentChoice(latent, k_bound, bound, target, float(headroom), multiple)
