"""KMP: kernelized movement primitives (Huang, Rozo, Silvério, Caldwell, IJRR 2019), in TCP space.

Learning (:meth:`KMPBaseline.fit`):

1. Each demonstration's 8 joint waypoints go through FK with the task tool's TCP; the 8 TCP points,
   at phases i/7, are made a dense path of ``n_phase`` points over phase t in [0, 1]
   (:func:`demo_tcp_paths`: by default a cubic spline of the TCP points per demonstration, which keeps
   the avoid TCP in its plane; ``dense="joint"``: FK of the joint-linear interpolation, the path the
   success check executes, with its 1-5 mm bulges off the avoid plane).
2. A Gaussian mixture on (t, x, y, z) by EM (:func:`gmm_fit`: uniform-phase initialisation,
   regularised covariances), then GMR (:func:`gmr`) gives the reference trajectory: the mean
   mu_n (3,) and covariance Sigma_n (3, 3) at ``n_ref`` phases t_n (the paper's reference database
   {t_n, mu_n, Sigma_n}).

Generation (:meth:`KMPBaseline.generate`):

3. The desired points (start TCP at t = 0, goal TCP at t = 1, each via-point of
   :func:`~editmp.baselines.base.conditioning` at its phase, under the baseline's ``protocol``:
   "paper" gives none for avoid and chair) go into the database with covariance
   ``via_var`` * I (tiny): each one replaces the reference point at (nearly) the same phase, or is
   appended (:func:`insert_points`, the paper's rule for trajectory modulation with via-points).
4. The KMP mean (position only): E[xi(t*)] = k* (K + lam Sigma)^-1 mu, with the
   kernel k(t, t') = exp(-l (t - t')^2) and the block kernel matrix K = [k(t_i, t_j) I_3]_ij
   (:func:`kmp_predict`), at ``n_pred`` phases.
5. The predicted TCP path, resampled by phase to 8 points (:func:`resample_waypoints`), is lifted to
   joints by IK at the task's TCP orientation (``Conditioning.rotation``): waypoint 0 is the scene's
   start exactly, each later IK is seeded with the previous solution. An IK failure raises
   :class:`BaselineFailed`.

What is approximated, or differs from the paper:

- Position only: the paper's xi stacks position and velocity, and each block of its kernel matrix
  holds k and its time derivatives (by finite differences); here xi is the TCP position alone, so
  the blocks are k(t_i, t_j) I_3 (the paper's block form with the velocity blocks dropped).
- The orientation is not learned: every IK holds the task's fixed orientation. For chair that is
  the yaw-0 tool-down one (the task leaves the yaw free); the chair demonstrations turn their TCP yaw
  (over chair_high.npz: -2.0 to 0.1 rad), so our wrist_3 differs from their mean by up to about 1 rad
  while the TCP position follows them.
- Only the mean is predicted (the KMP covariance is not needed to make a movement).
- The parameter ``length_scale`` is the paper's l in exp(-l (t - t')^2), an inverse squared width
  [1/phase^2]: larger is narrower (more local adaptation around a via-point).
- No collision or obstacle information is used beyond the via-points (as in the paper's comparison).

Usage::

    from editmp.baselines.kmp import KMPBaseline
    kmp = KMPBaseline().fit(load_demos("out/demos/avoid_high.npz"))
    tau = kmp.generate(scene)  # (8, 6) [rad], or BaselineFailed
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.interpolate import CubicSpline
from scipy.special import logsumexp

from safety import InvalidInputError, Scene, UnreachableError, fk_batch, get_tool, ik, pose

from .base import (
    Baseline,
    BaselineFailed,
    T,
    check_fit_demos,
    check_protocol,
    conditioning,
    resample_waypoints,
    task_rotation,
)

__all__ = [
    "GMM",
    "KMPBaseline",
    "demo_tcp_paths",
    "gmm_fit",
    "gmr",
    "insert_points",
    "kmp_kernel",
    "kmp_predict",
]


# ---------------------------------------------------------------------------------------------- GMM
@dataclass(frozen=True)
class GMM:
    """A Gaussian mixture: weights (K,), means (K, D), covs (K, D, D); the mean log-likelihood per
    sample of the data it was fitted on (at the returned parameters), and the EM iterations (M-steps) run."""

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    log_likelihood: float = float("nan")
    n_iter: int = 0

    def __repr__(self) -> str:
        return (f"GMM(n_components={len(self.weights)}, dim={self.means.shape[1]}, "
                f"log_likelihood={self.log_likelihood:.4g}, n_iter={self.n_iter})")


def _log_gauss(X: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(x | mean, cov) for each row of X (n, D); cov (D, D) positive definite."""
    L = np.linalg.cholesky(cov)
    # (D, n): L^-1 (x - mean). D is small: the inverse is cheap; einsum, since a threaded BLAS matmul
    # with an (n, D) output was measured 5-10x slower on a shared 2-core machine
    z = np.einsum("ed,nd->en", np.linalg.inv(L), X - mean)
    return -0.5 * np.einsum("dn,dn->n", z, z) - np.log(np.diag(L)).sum() - 0.5 * X.shape[1] * np.log(2 * np.pi)


def gmm_fit(X, n_components: int, n_iter: int = 50, reg: float = 1e-6, tol: float = 1e-7,
            phase_dim: int = 0) -> GMM:
    """Fit a Gaussian mixture to X (n, D) by EM.

    Initialisation: uniform in phase (pbdlib's time-based init): the samples are split into
    ``n_components`` equal bins of column ``phase_dim``; each component starts at its bin's mean and
    covariance, weighted by its bin's share. Every covariance gets ``reg`` * I added (after each
    M-step too) so that it stays positive definite (units: those of X squared). EM stops after
    ``n_iter`` iterations or when the mean log-likelihood rises by less than ``tol``.

    Raises:
        InvalidInputError: X not (n, D) finite with n >= n_components, or bad n_components / reg.
    """
    X = np.asarray(X, float)
    if X.ndim != 2 or not np.all(np.isfinite(X)):
        raise InvalidInputError("X", "finite samples of shape (n, D)", f"shape {X.shape}")
    n, D = X.shape
    if not (isinstance(n_components, (int, np.integer)) and 1 <= n_components <= n):
        raise InvalidInputError("n_components", f"an integer in [1, {n}]", n_components)
    if not reg > 0:
        raise InvalidInputError("reg", "a positive covariance regulariser", reg)
    K, I = int(n_components), np.eye(D)
    edges = np.linspace(X[:, phase_dim].min(), X[:, phase_dim].max(), K + 1)
    idx = np.clip(np.searchsorted(edges, X[:, phase_dim], side="right") - 1, 0, K - 1)
    weights, means, covs = np.empty(K), np.empty((K, D)), np.empty((K, D, D))
    for k in range(K):
        Xk = X[idx == k]
        if len(Xk) < 2:  # an empty bin (uneven phases): start from all the data
            Xk = X
        weights[k], means[k] = len(Xk), Xk.mean(0)
        covs[k] = np.cov(Xk.T, bias=True).reshape(D, D) + reg * I
    weights /= weights.sum()

    def e_step():
        # log-domain posteriors of the components; the mean log-likelihood
        logp = np.stack([np.log(weights[k]) + _log_gauss(X, means[k], covs[k]) for k in range(K)], axis=1)
        mx = logp.max(1)
        lse = mx + np.log(np.exp(logp - mx[:, None]).sum(1))
        return np.exp(logp - lse[:, None]), float(lse.mean())

    ll_old, done = -np.inf, 0
    for _ in range(n_iter):
        R, ll = e_step()
        if ll - ll_old < tol:
            break
        ll_old, done = ll, done + 1
        # M-step
        Nk = R.sum(0) + 1e-12
        weights = Nk / n
        means = (R.T @ X) / Nk[:, None]
        for k in range(K):
            Y = X - means[k]
            covs[k] = (R[:, k, None] * Y).T @ Y / Nk[k] + reg * I
    return GMM(weights, means, covs, e_step()[1], done)


def gmr(gmm: GMM, t, in_dims=(0,)) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian mixture regression: the conditional of the output dims given the input dims.

    For each input x (row of ``t``; a 1-D ``t`` is one input dim), with h_k(x) the posterior of
    component k given x, the component conditionals mu_k(x) = mu_k^o + S_k^oi (S_k^ii)^-1 (x - mu_k^i),
    S_k = S_k^oo - S_k^oi (S_k^ii)^-1 S_k^io, and the moment-matched mixture:
    mu(x) = sum h_k mu_k(x), Sigma(x) = sum h_k (S_k + mu_k mu_k^T) - mu mu^T.

    Returns:
        mu: array, shape (n, O); Sigma: array, shape (n, O, O).
    """
    x = np.asarray(t, float)
    x = x[:, None] if x.ndim == 1 else x
    i = np.asarray(in_dims, int)
    D = gmm.means.shape[1]
    o = np.setdiff1d(np.arange(D), i)
    if x.ndim != 2 or x.shape[1] != len(i) or len(o) == 0:
        raise InvalidInputError("t", f"inputs of shape (n, {len(i)}) for a {D}-D mixture", f"shape {x.shape}")
    K = len(gmm.weights)
    logh = np.empty((len(x), K))
    mus = np.empty((K, len(x), len(o)))
    Ss = np.empty((K, len(o), len(o)))
    for k in range(K):
        m, S = gmm.means[k], gmm.covs[k]
        Sii, Soi = S[np.ix_(i, i)], S[np.ix_(o, i)]
        G = np.linalg.solve(Sii, Soi.T).T  # S_oi S_ii^-1, (O, I)
        logh[:, k] = np.log(gmm.weights[k]) + _log_gauss(x, m[i], Sii)
        mus[k] = m[o] + (x - m[i]) @ G.T
        Ss[k] = S[np.ix_(o, o)] - G @ Soi.T
    h = np.exp(logh - logsumexp(logh, axis=1, keepdims=True))  # (n, K)
    mu = np.einsum("nk,kno->no", h, mus)
    second = np.einsum("nk,kab->nab", h, Ss) + np.einsum("nk,kna,knb->nab", h, mus, mus)
    Sigma = second - mu[:, :, None] * mu[:, None, :]
    return mu, 0.5 * (Sigma + np.swapaxes(Sigma, 1, 2))


# ---------------------------------------------------------------------------------------------- KMP
def kmp_kernel(t1, t2, length_scale: float) -> np.ndarray:
    """k(t, t') = exp(-l (t - t')^2) for every pair, shape (len(t1), len(t2)); l = ``length_scale``."""
    t1, t2 = np.asarray(t1, float).ravel(), np.asarray(t2, float).ravel()
    return np.exp(-length_scale * (t1[:, None] - t2[None, :]) ** 2)


def _check_db(t, mu, Sigma):
    t, mu, Sigma = np.asarray(t, float).ravel(), np.asarray(mu, float), np.asarray(Sigma, float)
    mu = mu[:, None] if mu.ndim == 1 else mu
    if Sigma.ndim == 1:
        Sigma = Sigma[:, None, None]
    N = len(t)
    if mu.shape[0] != N or Sigma.shape != (N, mu.shape[1], mu.shape[1]):
        raise InvalidInputError("database", f"t (N,), mu (N, O), Sigma (N, O, O) with N = {N}",
                                f"mu {mu.shape}, Sigma {Sigma.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(mu)) and np.all(np.isfinite(Sigma))):
        raise InvalidInputError("database", "finite phases, means and covariances", "NaN or inf")
    return t, mu, Sigma


def insert_points(t_ref, mu_ref, Sigma_ref, t_new, mu_new, Sigma_new, replace_tol: float | None = None):
    """The reference database with desired points inserted (paper Sec. 4.1).

    Each desired point (t_new[m], mu_new[m], Sigma_new[m]) replaces the reference point nearest in
    phase if it lies within ``replace_tol`` of it (default: a quarter of the reference spacing), else
    it is appended. Shapes as :func:`kmp_predict`'s database; ``Sigma_new`` may be one (O, O) matrix
    for all. Returns (t, mu, Sigma) of the new database (copies).
    """
    t, mu, Sigma = (a.copy() for a in _check_db(t_ref, mu_ref, Sigma_ref))
    tn = np.atleast_1d(np.asarray(t_new, float)).ravel()
    mn = np.asarray(mu_new, float).reshape(len(tn), mu.shape[1])
    Sn = np.asarray(Sigma_new, float)
    Sn = np.broadcast_to(Sn, (len(tn),) + Sigma.shape[1:]) if Sn.ndim == 2 else Sn
    _check_db(tn, mn, Sn)
    if replace_tol is None:
        replace_tol = 0.25 * (np.ptp(t) / max(len(t) - 1, 1))
    for tm, mm, Sm in zip(tn, mn, Sn):
        j = int(np.argmin(np.abs(t - tm)))
        if abs(t[j] - tm) <= replace_tol:
            t[j], mu[j], Sigma[j] = tm, mm, Sm
        else:
            t, mu, Sigma = np.append(t, tm), np.vstack([mu, mm]), np.concatenate([Sigma, Sm[None]])
    return t, mu, Sigma


def kmp_predict(t_ref, mu_ref, Sigma_ref, t_query, length_scale: float, lam: float) -> np.ndarray:
    """The KMP mean at ``t_query``: E[xi(t*)] = k* (K + lam Sigma)^-1 mu (paper Eq. (21)).

    Args:
        t_ref: array, shape (N,): the database's phases. mu_ref: array, shape (N, O) (or (N,)).
        Sigma_ref: array, shape (N, O, O) (or (N,) variances for O = 1).
        t_query: array, shape (n,). length_scale: l of the kernel exp(-l (t - t')^2) [1/phase^2].
        lam: the regulariser lambda > 0 that weighs the covariances.

    K is the (N O, N O) block matrix [k(t_i, t_j) I_O], Sigma = blockdiag(Sigma_1..Sigma_N),
    k* = [k(t*, t_j) I_O]_j, mu the stacked means.

    Returns:
        array, shape (n, O).
    """
    t, mu, Sigma = _check_db(t_ref, mu_ref, Sigma_ref)
    if not (length_scale > 0 and lam > 0):
        raise InvalidInputError("length_scale, lam", "positive numbers", (length_scale, lam))
    N, O = mu.shape
    A = np.kron(kmp_kernel(t, t, length_scale), np.eye(O)) + lam * scipy.linalg.block_diag(*Sigma)
    alpha = scipy.linalg.solve(A, mu.ravel(), assume_a="pos")
    # k* alpha with k* = kron(k(t*, t), I_O): row block j of alpha is point j's O coefficients
    return kmp_kernel(t_query, t, length_scale) @ alpha.reshape(N, O)


# ---------------------------------------------------------------------------------------------- demos
def demo_tcp_paths(joints, tcp, n_phase: int = 100, dense: str = "tcp") -> tuple[np.ndarray, np.ndarray]:
    """Dense TCP paths of demonstrations (N, 8, 6) [rad] over phase.

    ``dense="tcp"``: a cubic spline (not-a-knot) through each demonstration's 8 TCP points at phases
    i/7; ``"joint"``: FK of the joint-linear interpolation of its waypoints.

    Returns:
        t: array, shape (n_phase,), uniform in [0, 1]; X: array, shape (N, n_phase, 3) [m].
    """
    joints = np.asarray(joints, float)
    if joints.ndim != 3 or joints.shape[1:] != (T, 6):
        raise InvalidInputError("joints", f"demonstrations of shape (N, {T}, 6)", f"shape {joints.shape}")
    if not (isinstance(n_phase, (int, np.integer)) and n_phase >= 2):
        raise InvalidInputError("n_phase", "an integer >= 2", n_phase)
    t = np.linspace(0.0, 1.0, n_phase)
    s = np.linspace(0.0, 1.0, T)
    if dense == "tcp":
        P = fk_batch(joints, tcp)[..., :3, 3]
        return t, CubicSpline(s, P, axis=1)(t)
    if dense == "joint":
        Q = np.stack([np.stack([np.interp(t, s, q[:, j]) for j in range(6)], axis=1) for q in joints])
        return t, fk_batch(Q, tcp)[..., :3, 3]
    raise InvalidInputError("dense", "'tcp' or 'joint'", dense)


# ---------------------------------------------------------------------------------------------- baseline
class KMPBaseline(Baseline):
    """KMP in TCP space with start, goal and via-point adaptation, IK to joints (module docstring).

    Args:
        n_components: GMM components.
        length_scale: l of exp(-l (t - t')^2) [1/phase^2].
        lam: lambda, the weight of the covariances in the KMP mean.
        n_ref: reference points from GMR.
        n_pred: phases the KMP mean is predicted at.
        n_phase: dense phases per demonstration for the GMM.
        dense: "tcp" or "joint" (see :func:`demo_tcp_paths`).
        via_var: variance [m^2] of each desired point (start, goal, via).
        n_iter: EM iterations of :func:`gmm_fit`.
        reg: covariance regulariser [m^2] of :func:`gmm_fit`.
        protocol: ``"via"`` (default): the task's via-points are desired points too; ``"paper"``: start
            and goal only (the rectangle's points in both). The fit does not depend on it.

    Fitted attributes: ``gmm_``, ``t_ref_`` (N,), ``mu_ref_`` (N, 3), ``Sigma_ref_`` (N, 3, 3),
    ``mean_demo_`` (8, 6), ``tcp_`` (4, 4), ``rotation_`` (3, 3) the task's TCP orientation, ``fit_seconds_``.
    """

    name = "KMP"
    takes_via = True

    def __init__(self, n_components: int = 12, length_scale: float = 5.0, lam: float = 30.0, n_ref: int = 50,
                 n_pred: int = 200, n_phase: int = 100, dense: str = "tcp", via_var: float = 1e-8,
                 n_iter: int = 50, reg: float = 1e-6, protocol: str = "via"):
        ok = {"n_components": n_components >= 1, "length_scale": length_scale > 0, "lam": lam > 0,
              "n_ref": n_ref >= 2, "n_pred": n_pred >= T, "n_phase": n_phase >= T, "dense": dense in ("tcp", "joint"),
              "via_var": via_var > 0, "n_iter": n_iter >= 1, "reg": reg > 0}
        given = {"n_components": n_components, "length_scale": length_scale, "lam": lam, "n_ref": n_ref,
                 "n_pred": n_pred, "n_phase": n_phase, "dense": dense, "via_var": via_var, "n_iter": n_iter, "reg": reg}
        for k, good in ok.items():
            if not good:
                raise InvalidInputError(k, "a valid value (see KMPBaseline's docstring)", given[k])
        self.n_components, self.length_scale, self.lam = int(n_components), float(length_scale), float(lam)
        self.n_ref, self.n_pred, self.n_phase, self.dense = int(n_ref), int(n_pred), int(n_phase), dense
        self.via_var, self.n_iter, self.reg = float(via_var), int(n_iter), float(reg)
        self.protocol = check_protocol(protocol)
        self.task = None

    def __repr__(self) -> str:
        return (f"KMPBaseline(n_components={self.n_components}, length_scale={self.length_scale}, lam={self.lam}, "
                f"n_ref={self.n_ref}, dense={self.dense!r}, protocol={self.protocol!r}, task={self.task!r})")

    def fit(self, demos) -> KMPBaseline:
        """Learn the reference trajectory from a :class:`~editmp.demos.Demos` of one task.

        Raises:
            InvalidInputError: not a demonstration set with its task (a bare array has no task/tool).
        """
        from editmp.tasks import get_task

        task = getattr(demos, "task", None)
        if task is None:
            raise InvalidInputError("demos", "a Demos with its scenes or task (KMP needs the task's tool)",
                                    type(demos).__name__)
        joints = check_fit_demos(demos, task)
        t0 = time.perf_counter()
        tcp = np.asarray(get_tool(get_task(task).tool).tcp, float)
        t, X = demo_tcp_paths(joints, tcp, self.n_phase, self.dense)
        data = np.concatenate([np.broadcast_to(t, X.shape[:2])[..., None], X], axis=2).reshape(-1, 4)
        self.gmm_ = gmm_fit(data, self.n_components, self.n_iter, self.reg)
        self.t_ref_ = np.linspace(0.0, 1.0, self.n_ref)
        self.mu_ref_, self.Sigma_ref_ = gmr(self.gmm_, self.t_ref_)
        self.mean_demo_ = joints.mean(0)
        self.tcp_ = tcp
        self.rotation_ = task_rotation(task)
        self.task = task
        self.fit_seconds_ = time.perf_counter() - t0
        return self

    def predict(self, points) -> tuple[np.ndarray, np.ndarray]:
        """The KMP mean through desired points: phases (n_pred,) and TCP positions (n_pred, 3) [m].

        ``points``: (phase, xyz (3,)) pairs, each inserted with covariance ``via_var`` * I
        (:func:`insert_points`); none: the reference trajectory itself, smoothed by the KMP.

        Raises:
            BaselineFailed: not fitted. InvalidInputError: bad points.
        """
        if self.task is None:
            raise BaselineFailed(f"{self.name} is not fitted: call fit(demos) first")
        t_db, mu_db, S_db = self.t_ref_, self.mu_ref_, self.Sigma_ref_
        points = list(points)
        if points:
            try:
                ph = np.array([float(p[0]) for p in points])
                xyz = np.stack([np.asarray(p[1], float).reshape(3) for p in points])
            except (TypeError, ValueError, IndexError):
                raise InvalidInputError("points", "(phase, xyz (3,)) pairs", points) from None
            if not np.all((ph >= 0) & (ph <= 1)):
                raise InvalidInputError("points", "phases in [0, 1]", ph.tolist())
            t_db, mu_db, S_db = insert_points(t_db, mu_db, S_db, ph, xyz, self.via_var * np.eye(3))
        tq = np.linspace(0.0, 1.0, self.n_pred)
        return tq, kmp_predict(t_db, mu_db, S_db, tq, self.length_scale, self.lam)

    @staticmethod
    def desired_points(c) -> list:
        """The desired points of a :class:`~editmp.baselines.base.Conditioning`: start TCP at phase 0,
        goal TCP at phase 1, and its via-points."""
        return [(0.0, c.start_xyz), (1.0, c.goal_xyz)] + [(float(ph), np.asarray(x, float)) for ph, x in c.via]

    def predict_tcp(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """The adapted KMP mean for ``scene`` (start, goal, the protocol's via-points): phases (n_pred,),
        TCP (n_pred, 3) [m].

        Raises:
            BaselineFailed: not fitted, or the scene's conditioning failed (goal / via-point IK).
            InvalidInputError: a scene of another task.
        """
        self._check_scene(scene)
        return self.predict(self.desired_points(conditioning(scene, self.mean_demo_, self.protocol)))

    def generate(self, scene: Scene) -> np.ndarray:
        """8 joint waypoints (8, 6) [rad]: the KMP path resampled to 8 phases, IK chained from the start.

        Raises:
            BaselineFailed: not fitted, conditioning or IK failed. InvalidInputError: wrong task.
        """
        self._check_scene(scene)
        c = conditioning(scene, self.mean_demo_, self.protocol)
        _, X = self.predict(self.desired_points(c))
        return self.lift(c.start_q, X, c.rotation, c.tcp)

    def lift(self, start_q, X, rotation, tcp=None) -> np.ndarray:
        """Joint waypoints (8, 6) [rad] of a dense TCP path X (m, 3) [m]: X resampled to 8 phases,
        waypoint 0 = ``start_q`` exactly, waypoint i by IK at ``rotation`` (3, 3) seeded with waypoint i - 1.

        Raises:
            BaselineFailed: an IK failed (unreachable, or out of the joint limits).
        """
        tcp = self.tcp_ if tcp is None else tcp
        W = resample_waypoints(X, T)
        out = [np.asarray(start_q, float)]
        for i in range(1, T):
            try:
                out.append(ik(pose(rotation, W[i]), out[-1], tcp=tcp))
            except UnreachableError as e:
                raise BaselineFailed(f"IK of KMP waypoint {i} at {np.round(W[i], 4).tolist()} failed: {e}") from None
        return np.stack(out)
