"""ProMP, DMP and AdaptProMP baselines in joint space (``movement_primitives`` 0.9.1).

All three learn from the demonstrations' 8 joint waypoints, each made a dense path of ``steps``
(default 200) time steps the way the paper did: here the :class:`postproc.path.JointPath` cubic
spline through the 8 waypoints at uniform knots s_i = i/7, sampled at ``steps`` uniform s in [0, 1]
(so phase = s, and waypoint i sits at phase i/7). The output is the dense result resampled to 8
waypoints at phases i/7 (:func:`~editmp.baselines.base.resample_waypoints`).

- :class:`ProMPBaseline` ("ProMP"): ``ProMP(n_dims=6, n_weights_per_dim).imitate(Ts, Ys)`` (the
  library's EM learning), then, for a scene, the weight distribution conditioned
  (``condition_position``, observation covariance ``via_std**2 I``) on the start at phase 0, the goal
  at phase 1 and every via-point of :func:`~editmp.baselines.base.conditioning` at its phase (under
  its ``protocol``: "paper" gives none for avoid and chair); the conditioned mean trajectory is the
  movement, its waypoint 0 set to exactly the start.
- :class:`DMPBaseline` ("DMP"): a joint-space ``movement_primitives.dmp.DMP`` imitating the mean
  demonstration, run from the scene's start to its goal configuration. No via-points, under either
  protocol.
- :class:`AdaptProMPBaseline` ("AdaptProMP"): the conditioned ProMP, its weight mean then adapted
  away from the scene's boxes (a penalty method in the spirit of Gomez-Gonzalez et al., T-RO 2020;
  see the class docstring for what is simplified).

Usage::

    from editmp.demos import load_demos
    from editmp.baselines.promp import ProMPBaseline
    b = ProMPBaseline().fit(load_demos("out/demos/avoid_high.npz"))
    tau = b.generate(scene)            # (8, 6) [rad]; raises BaselineFailed

Every baseline here also has ``generate_from(cond)``, the same for a given
:class:`~editmp.baselines.base.Conditioning` (what ``generate`` builds from the scene, seeded with
the mean demonstration), so that a caller can condition on start/goal of its own choosing.
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np

from safety import InvalidInputError

from .base import (
    Baseline,
    BaselineFailed,
    Conditioning,
    T,
    check_fit_demos,
    check_protocol,
    conditioning,
    resample_waypoints,
)

__all__ = ["AdaptProMPBaseline", "BoxClearance", "DMPBaseline", "ProMPBaseline", "dense_demos"]

_TASKS = ("rectangle", "avoid", "chair")


def dense_demos(joints: np.ndarray, steps: int = 200) -> np.ndarray:
    """Dense paths (N, steps, 6) [rad] of waypoints (N, 8, 6): the cubic spline through them at knots i/7.

    The spline (:class:`postproc.path.JointPath`, not-a-knot ends) is linear in the waypoints, so the
    dense mean equals the dense path of the mean waypoints.
    """
    from postproc.path import JointPath

    joints = np.asarray(joints, float)
    knots = np.linspace(0.0, 1.0, T)
    s = np.linspace(0.0, 1.0, steps)
    return np.stack([JointPath(W, knots)(s) for W in joints])


def _one_blas_thread():
    """A context that runs BLAS/LAPACK on one thread (threadpoolctl, if installed; else a no-op).

    The library's EM and the conditioning do many small (6 n_w)-sized pinv/inv/eigh calls, which a
    multi-threaded OpenBLAS runs up to ~20x slower on a loaded machine (measured: an EM fit of 20
    demonstrations 52 s against 2.2 s on one thread). Results are the same either way.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - performance only
        return contextlib.nullcontext()
    return threadpool_limits(1, user_api="blas")


def _check_int(name: str, v, lo: int) -> int:
    if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < lo:
        raise InvalidInputError(name, f"an integer >= {lo}", v)
    return int(v)


def _check_pos(name: str, v) -> float:
    if not isinstance(v, (int, float, np.floating, np.integer)) or isinstance(v, bool) or not np.isfinite(v) or v <= 0:
        raise InvalidInputError(name, "a positive finite number", v)
    return float(v)


def _fit_task(demos) -> str:
    task = getattr(demos, "task", None)
    if task not in _TASKS:
        raise InvalidInputError("demos", "a Demos of task rectangle, avoid or chair (with its scenes or meta)",
                                f"task {task!r}")
    return task


def _check_cond(b: Baseline, cond) -> Conditioning:
    if not isinstance(cond, Conditioning):
        raise InvalidInputError("cond", "a Conditioning (editmp.baselines.conditioning)", type(cond).__name__)
    if b.task is None:
        raise BaselineFailed(f"{b.name} is not fitted: call fit(demos) first")
    if cond.task != b.task:
        raise InvalidInputError("cond.task", f"a conditioning of task {b.task!r} (what {b.name} learned)", cond.task)
    for field in ("start_q", "goal_q"):
        v = np.asarray(getattr(cond, field), float)
        if v.shape != (6,) or not np.all(np.isfinite(v)):
            raise InvalidInputError(f"cond.{field}", "a finite joint configuration of shape (6,)", f"{v.shape}")
    return cond


def _finish(tau: np.ndarray, start: np.ndarray, name: str) -> np.ndarray:
    tau = np.array(tau, float)
    tau[0] = start
    if tau.shape != (T, 6) or not np.all(np.isfinite(tau)):
        raise BaselineFailed(f"{name} produced a non-finite movement")
    return tau


# ---------------------------------------------------------------------------------------------- ProMP
class ProMPBaseline(Baseline):
    """Probabilistic movement primitive (Paraschos et al. 2013) in joint space, conditioned on the scene.

    Args:
        n_weights_per_dim: normalised RBF weights per joint (``movement_primitives.promp.ProMP``),
            default 20 (with 10 the fit misses the dense demonstrations by up to ~0.03 rad at the ends).
        steps: time steps of the dense demonstrations and of the conditioned mean, default 200.
        via_std: standard deviation [rad] of each conditioning observation (start, goal, via-points):
            the observation covariance passed to ``condition_position`` is ``via_std**2 * I``.
            Default 0.005. Why not smaller: every demonstration starts at the same configuration
            (avoid's S, chair's home), so the learned variance at phase 0 is ~0 while the RBF mean misses
            the start by the fit error (~0.005 rad); a near-exact observation there (1e-3) makes the
            update amplify that miss along weakly determined weight directions and bends the interior
            by ~0.1 rad even when conditioning on the demonstrations' own mean start and goal. Why not
            larger: the goal is then met less exactly (measured, goal TCP error: <= 0.7 mm with 512
            demonstrations, <= 5 mm with 20; 12 mm with 20 at 0.01).
        learning: ``"em"`` (default): ``ProMP.imitate`` (the library's EM, Lazaric & Ghavamzadeh
            2010); it keeps a dense (6 steps)^2 matrix per demonstration, about 11 MB each at 200 steps
            (6.4 GB and ~30 s for 512 demonstrations). ``"regression"``: per-demonstration least
            squares weights (what ``ProMP.weights`` computes, for all demonstrations in one solve) and
            their sample mean and covariance (plus ``1e-10 I``): the maximum-likelihood ProMP of
            Paraschos et al., about a second and little memory for any N.
        protocol: ``"via"`` (default): condition on the task's via-points too; ``"paper"``: on start
            and goal only (the rectangle's points in both; :func:`~editmp.baselines.base.conditioning`).
            The fit does not depend on it (:meth:`with_protocol` switches a fitted ProMP).

    Fitted attributes: ``promp_`` (the learned ProMP), ``mean_demo_`` (8, 6) the demonstrations' mean
    waypoints (the IK seed of :func:`~editmp.baselines.base.conditioning`), ``task``.

    The conditioned mean is a smooth path near (the observations have ``via_std``) the start, the
    via-points and the goal; nothing keeps it clear of obstacles (that is the point of the baseline).
    Waypoint 0 is then set to exactly the start.
    """

    name = "ProMP"
    takes_via = True

    def __init__(self, n_weights_per_dim: int = 20, steps: int = 200, via_std: float = 0.005,
                 learning: str = "em", protocol: str = "via"):
        self.n_weights_per_dim = _check_int("n_weights_per_dim", n_weights_per_dim, 2)
        self.steps = _check_int("steps", steps, T)
        self.via_std = _check_pos("via_std", via_std)
        if learning not in ("em", "regression"):
            raise InvalidInputError("learning", "'em' or 'regression'", learning)
        self.learning = learning
        self.protocol = check_protocol(protocol)
        self.task = None
        self.promp_ = None
        self.mean_demo_ = None

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(n_weights_per_dim={self.n_weights_per_dim}, steps={self.steps}, "
                f"via_std={self.via_std}, learning={self.learning!r}, protocol={self.protocol!r}, task={self.task!r})")

    # ---------------------------------------------------------------- learning
    def fit(self, demos) -> ProMPBaseline:
        """Learn the weight distribution from a :class:`~editmp.demos.Demos` (N >= 2, one task)."""
        with _one_blas_thread():
            return self._fit(demos)

    def _fit(self, demos) -> ProMPBaseline:
        from movement_primitives.promp import ProMP

        joints = check_fit_demos(demos)
        task = _fit_task(demos)
        Ys = dense_demos(joints, self.steps)
        s = np.linspace(0.0, 1.0, self.steps)
        promp = ProMP(n_dims=6, n_weights_per_dim=self.n_weights_per_dim)
        if self.learning == "em":
            promp.imitate(np.tile(s, (len(Ys), 1)), Ys)
        else:
            # ProMP.weights for every demonstration at once (one design matrix, one pseudo-inverse)
            A = promp._rbfs_nd_sequence(s.copy()).T  # (6 steps, 6 n_weights_per_dim)
            P = np.linalg.pinv(A.T @ A + 1e-12 * np.eye(A.shape[1])) @ A.T
            W = np.einsum("wk,nk->nw", P, Ys.transpose(0, 2, 1).reshape(len(Ys), -1))
            cov = np.cov(W.T, bias=True) + 1e-10 * np.eye(W.shape[1])
            promp.from_weight_distribution(W.mean(0), cov)
        self.promp_, self.mean_demo_, self.task = promp, joints.mean(0), task
        self._s = s
        return self

    # ---------------------------------------------------------------- conditioning
    def observations(self, cond: Conditioning) -> list:
        """The conditioning observations [(phase, q (6,))]: start at 0, the via-points of ``cond``, goal at 1."""
        via = [(float(ph), np.asarray(q, float)) for ph, q in cond.via_q]
        return [(0.0, np.asarray(cond.start_q, float))] + via + [(1.0, np.asarray(cond.goal_q, float))]

    def conditioned(self, cond: Conditioning, end_std: float | None = None):
        """The ProMP (``movement_primitives.promp.ProMP``) conditioned on :meth:`observations`.

        Each observation has covariance ``via_std**2 I``; ``end_std`` [rad], if given, replaces via_std
        for the start and the goal.
        """
        _check_cond(self, cond)
        p = self.promp_
        for ph, q in self.observations(cond):
            std = end_std if end_std is not None and ph in (0.0, 1.0) else self.via_std
            p = p.condition_position(q, y_cov=std ** 2 * np.eye(6), t=ph, t_max=1.0)
        return p

    def dense_mean(self, promp=None) -> np.ndarray:
        """Mean trajectory (steps, 6) [rad] of ``promp`` (default: the learned, unconditioned one)."""
        if self.promp_ is None:
            raise BaselineFailed(f"{self.name} is not fitted: call fit(demos) first")
        return (self.promp_ if promp is None else promp).mean_trajectory(self._s.copy())

    def generate_from(self, cond: Conditioning) -> np.ndarray:
        """8 waypoints (8, 6) [rad] of the mean of the ProMP conditioned on ``cond``."""
        with _one_blas_thread():
            return self._generate_from(cond)

    def _generate_from(self, cond: Conditioning) -> np.ndarray:
        p = self.conditioned(cond)
        return _finish(resample_waypoints(self.dense_mean(p)), cond.start_q, self.name)

    def generate(self, scene) -> np.ndarray:
        """8 joint waypoints (8, 6) [rad] for ``scene``; raises BaselineFailed (not fitted, IK failed)."""
        self._check_scene(scene)
        return self.generate_from(conditioning(scene, seed=self.mean_demo_, protocol=self.protocol))


# ---------------------------------------------------------------------------------------------- DMP
class DMPBaseline(Baseline):
    """Dynamical movement primitive (Ijspeert et al. 2013) in joint space, from start to goal.

    ``fit`` imitates the *mean* dense demonstration with ``movement_primitives.dmp.DMP`` (execution
    time 1, dt = 1/(steps-1), ``n_weights_per_dim`` forcing-term weights per joint, ridge
    ``regularization``). The library's forcing term is not scaled by (goal - start), so its target
    forces, and the ridge-regression weights, are linear in the demonstration: the weights of the mean
    demonstration are exactly the average of per-demonstration weights (the test holds this).

    ``generate`` sets start = the scene's start configuration and goal = its goal configuration
    (:func:`~editmp.baselines.base.conditioning`), runs the DMP open loop for the execution time and
    resamples the rollout to 8 waypoints. A DMP is a point-to-point primitive: it **cannot take
    via-points**, so the task's via-points (avoid's corridor, chair's apex, rectangle's corners) are
    not used, and it knows nothing of obstacles. The library's ``open_loop`` starts at rest (zero
    velocity) where the spline of the demonstrations does not, so even from the demonstrations' own
    start and goal the rollout lags the mean by ~0.03 rad at waypoint 1. Its rollout at t = 1 is near,
    not exactly at, the goal (the attractor is still converging, < 1 mm at the TCP measured; kept).

    Fitted attributes: ``dmp_``, ``mean_demo_`` (8, 6), ``task``.
    """

    name = "DMP"

    def __init__(self, n_weights_per_dim: int = 20, steps: int = 200, regularization: float = 0.0):
        self.n_weights_per_dim = _check_int("n_weights_per_dim", n_weights_per_dim, 2)
        self.steps = _check_int("steps", steps, T)
        if not isinstance(regularization, (int, float)) or not np.isfinite(regularization) or regularization < 0:
            raise InvalidInputError("regularization", "a finite number >= 0", regularization)
        self.regularization = float(regularization)
        self.task = None
        self.dmp_ = None
        self.mean_demo_ = None

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(n_weights_per_dim={self.n_weights_per_dim}, steps={self.steps}, "
                f"regularization={self.regularization}, task={self.task!r})")

    def _new_dmp(self):
        from movement_primitives.dmp import DMP

        return DMP(n_dims=6, execution_time=1.0, dt=1.0 / (self.steps - 1), n_weights_per_dim=self.n_weights_per_dim)

    def fit(self, demos) -> DMPBaseline:
        """Imitate the mean of a :class:`~editmp.demos.Demos` (N >= 2, one task)."""
        joints = check_fit_demos(demos)
        task = _fit_task(demos)
        Y = dense_demos(joints, self.steps).mean(0)
        dmp = self._new_dmp()
        dmp.imitate(np.linspace(0.0, 1.0, self.steps), Y, regularization_coefficient=self.regularization)
        self.dmp_, self.mean_demo_, self.task = dmp, joints.mean(0), task
        return self

    def rollout(self, start_q, goal_q) -> np.ndarray:
        """Dense rollout (steps, 6) [rad] from start_q to goal_q, at times i/(steps-1)."""
        if self.dmp_ is None:
            raise BaselineFailed(f"{self.name} is not fitted: call fit(demos) first")
        self.dmp_.configure(start_y=np.asarray(start_q, float), goal_y=np.asarray(goal_q, float))
        t, Y = self.dmp_.open_loop()
        # np.arange(0, 1 + dt, dt) may end at 1 or one step beyond it: sample at the wanted times
        ts = np.linspace(0.0, 1.0, self.steps)
        return np.stack([np.interp(ts, t, Y[:, j]) for j in range(6)], axis=1)

    def generate_from(self, cond: Conditioning) -> np.ndarray:
        """8 waypoints (8, 6) [rad] of the DMP run from cond.start_q to cond.goal_q (via-points unused)."""
        _check_cond(self, cond)
        return _finish(resample_waypoints(self.rollout(cond.start_q, cond.goal_q)), cond.start_q, self.name)

    def generate(self, scene) -> np.ndarray:
        """8 joint waypoints (8, 6) [rad] for ``scene``; raises BaselineFailed (not fitted, IK of the goal)."""
        self._check_scene(scene)
        return self.generate_from(conditioning(scene, seed=self.mean_demo_))


# ---------------------------------------------------------------------------------------------- AdaptProMP
@functools.lru_cache(maxsize=8)
def _robot_geometry(tool: str):
    from safety import robot_geometry

    return robot_geometry(tool)


class BoxClearance:
    """Lower bounds on the distance [m] of every moving robot body (tool included) to a set of boxes.

    Each body is covered by its spheres (:func:`safety.robot_geometry`, the same covers as
    :meth:`safety.CollisionChecker.lower_bounds`, whose union contains the body); the signed distance of
    a sphere to a box is the point-box signed distance of its centre minus its radius, and a body's
    bound is the smallest over its spheres. The bound is conservative (<= fcl's exact distance; e.g.
    about 10 mm below it for the avoid cube). ``base_link`` (fixed) is left out. Vectorised over
    configurations: :meth:`__call__` of Q (..., 6) gives (..., n_bodies, n_boxes).
    """

    def __init__(self, boxes, tool: str):
        from safety import load_ur5

        self.robot = load_ur5()
        g = _robot_geometry(tool)
        bodies = [b for b in g.bodies if b.joint > 0]
        self.body_names = tuple(b.name for b in bodies)
        self.boxes = tuple(boxes)
        self.box_names = tuple(b.name for b in self.boxes)
        # spheres in their joint frame, grouped by joint
        self._groups = []  # (joint index into joint_poses 0..5, local centres (k, 3), radii (k,), owner (k,))
        for j in range(1, 7):
            L, r, own = [], [], []
            for bi, b in enumerate(bodies):
                if b.joint != j:
                    continue
                P = np.asarray(b.placement, float)
                S = np.asarray(b.spheres, float)
                L.append(S[:, :3] @ P[:3, :3].T + P[:3, 3])
                r.append(S[:, 3])
                own += [bi] * len(S)
            if L:
                self._groups.append((j - 1, np.concatenate(L), np.concatenate(r), np.array(own)))
        owner = np.concatenate([g_[3] for g_ in self._groups])
        self._order = np.argsort(owner, kind="stable")
        self._radii = np.concatenate([g_[2] for g_ in self._groups])[self._order]
        self._starts = np.searchsorted(owner[self._order], np.arange(len(bodies)))
        self._R = np.array([b.rotation for b in self.boxes]).reshape(-1, 3, 3)
        self._c = np.array([b.center for b in self.boxes]).reshape(-1, 3)
        self._h = np.array([b.size / 2 for b in self.boxes]).reshape(-1, 3)
        self._cR = np.einsum("kj,kji->ki", self._c, self._R)

    def centers(self, Q) -> np.ndarray:
        """Sphere centres (..., 3, S) [m] in ``base`` (coordinate axis first)."""
        from safety import joint_poses

        F = joint_poses(np.asarray(Q, float), self.robot)
        C = np.concatenate([F[..., j, :3, :3] @ L.T + F[..., j, :3, 3:4] for j, L, _, _ in self._groups], axis=-1)
        return C[..., self._order]  # spheres grouped by body

    def __call__(self, Q) -> np.ndarray:
        """Lower bounds (..., n_bodies, n_boxes) [m] at configurations Q (..., 6)."""
        Q = np.asarray(Q, float)
        if not self.boxes:
            return np.full(Q.shape[:-1] + (len(self.body_names), 0), np.inf)
        C = self.centers(Q)[..., None]  # (..., 3, S, 1)
        sq = inside = None
        for a in range(3):  # box-frame coordinate a of every sphere centre for every box: (..., S, K)
            u = C[..., 0, :, :] * self._R[:, 0, a] + C[..., 1, :, :] * self._R[:, 1, a] \
                + C[..., 2, :, :] * self._R[:, 2, a] - self._cR[:, a]
            u = np.abs(u) - self._h[:, a]
            sq = np.maximum(u, 0.0) ** 2 if sq is None else sq + np.maximum(u, 0.0) ** 2
            inside = u if inside is None else np.maximum(inside, u)
        d = np.sqrt(sq) + np.minimum(inside, 0.0) - self._radii[:, None]  # (..., S, K)
        return np.minimum.reduceat(d, self._starts, axis=-2)


class AdaptProMPBaseline(ProMPBaseline):
    """A ProMP whose conditioned weight mean is adapted away from the scene's obstacles.

    Method (a penalty form of the adaptation of Gomez-Gonzalez et al., "Adaptation and robust learning
    of probabilistic movement primitives", IEEE T-RO 2020, for the mean only):

    1. Condition exactly as :class:`ProMPBaseline` does: N(mu_c, Sigma_c) over the weights. Its mean,
       resampled to 8 waypoints, is the starting point W0 (waypoint 0 = the start).
    2. Search directions: the principal directions of the same conditioning with the start and goal
       observations made exact (std 1e-6 rad; a conditioned covariance does not depend on the observed
       values), Sigma_e = U Lambda U^T; the k largest (k <= ``max_dirs``, eigenvalues >= ``eig_tol``
       times the largest). The adapted weights are ``mu(z) = mu_c + U_k Lambda_k^{1/2} z``: no searched
       direction moves the start or the goal, and 1/2 |z|^2 is the KL divergence
       KL(N(mu(z), Sigma_e) || N(mu_c, Sigma_e)) (a Mahalanobis distance to the conditioned mean).
    3. Minimise  J(z) = 1/2 |z|^2 + rho * sum_{t, b, k} max(0, m_tbk - d_bk(q_t(z)))^2 / margin^2
       where q_t(z) are the configurations of the joint-linear path through the output's 8 waypoints
       (``per_segment`` per segment: the path that ``task.success`` checks), d_bk the
       :class:`BoxClearance` lower bound [m] (covering spheres) of robot body b to box k, the scene's
       obstacles and the table. Margins m_tbk: for an obstacle, ``margin``, ramped linearly over the
       first and last segment from the fixed start's / goal's own clearance (so that a pair the ends
       bring closer, such as chair's screwdriver over the plate at the goal, is not pushed at the ends);
       for the table, min(margin, the clearance the unadapted path already has) (do no harm: avoid's cube
       moves 5 mm above the table by design).
    4. Solver: Levenberg-Marquardt on the k x k normal equations (at most ``max_iter`` iterations); the
       Jacobian is the chain rule through the linear map z -> waypoints -> path and a forward finite
       difference (1e-6 rad) of the clearances in each joint, only at the path configurations where a
       hinge is active (one batched evaluation).

    ``last_info_`` records each call's adaptation (directions, penalty before/after, KL, evaluations).

    Simplified relative to the paper: the covariance is not adapted, the obstacle term is a deterministic
    hinge on the mean path (not a probability of collision under the distribution), and the bodies are
    covering spheres, which are conservative (a lower bound on the true distance, by up to ~10-20 mm for
    the gripper, cube and screwdriver), so the margin is effectively larger than ``margin``. No
    task-specific constraint (avoid's TCP plane) is kept: large adaptations (large KL) may break it.
    With no obstacles (rectangle) it is exactly :class:`ProMPBaseline` (the table term is then off too).
    """

    name = "AdaptProMP"

    def __init__(self, n_weights_per_dim: int = 20, steps: int = 200, via_std: float = 0.005,
                 learning: str = "em", protocol: str = "via", margin: float = 0.01, rho: float = 100.0,
                 max_iter: int = 30, max_dirs: int = 30, eig_tol: float = 1e-6, per_segment: int = 8):
        super().__init__(n_weights_per_dim, steps, via_std, learning, protocol)
        self.margin = _check_pos("margin", margin)
        self.rho = _check_pos("rho", rho)
        self.max_iter = _check_int("max_iter", max_iter, 1)
        self.max_dirs = _check_int("max_dirs", max_dirs, 1)
        self.eig_tol = _check_pos("eig_tol", eig_tol)
        self.per_segment = _check_int("per_segment", per_segment, 1)
        self.last_info_: dict = {}

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(n_weights_per_dim={self.n_weights_per_dim}, via_std={self.via_std}, "
                f"learning={self.learning!r}, protocol={self.protocol!r}, margin={self.margin}, rho={self.rho}, "
                f"max_iter={self.max_iter}, task={self.task!r})")

    def _fit(self, demos) -> AdaptProMPBaseline:
        super()._fit(demos)
        # linear map from one joint's weights (n_w,) to its 8 waypoints: the resampling (8, steps) of the
        # dense mean (steps, n_w) -- both linear; built with the library's own trajectory_from_weights
        nw = self.n_weights_per_dim
        E = np.zeros((6 * nw, nw))
        E[np.arange(nw), np.arange(nw)] = 1.0
        B = np.stack([self.promp_.trajectory_from_weights(self._s.copy(), E[:, k])[:, 0] for k in range(nw)], axis=1)
        self._M = resample_waypoints(np.eye(self.steps)) @ B  # (8, n_w)
        a = np.linspace(0.0, 1.0, self.per_segment, endpoint=False)
        D = np.zeros(((T - 1) * self.per_segment + 1, T))  # dense joint-linear path = D @ waypoints
        for i in range(T - 1):
            rows = slice(i * self.per_segment, (i + 1) * self.per_segment)
            D[rows, i], D[rows, i + 1] = 1.0 - a, a
        D[-1, -1] = 1.0
        self._D = D
        self._phase = D @ np.linspace(0.0, 1.0, T)  # (n,) phase of each path configuration
        return self

    def _waypoints(self, w: np.ndarray) -> np.ndarray:
        """8 waypoints (..., 8, 6) of weight vectors (..., 6 n_w) (dimension-major, as the library)."""
        W = np.asarray(w).reshape(w.shape[:-1] + (6, self.n_weights_per_dim))
        return np.einsum("tk,...jk->...tj", self._M, W)

    def generate_from(self, cond: Conditioning) -> np.ndarray:
        """8 waypoints (8, 6) [rad]: the conditioned ProMP mean, adapted (see the class docstring).

        ``last_info_`` then holds what the adaptation did: adapted (bool), k (directions searched),
        penalty0 / penalty (the obstacle term before / after), kl (1/2 |z|^2), nfev (evaluations).
        """
        with _one_blas_thread():
            return self._generate_from(cond)

    def _generate_from(self, cond: Conditioning) -> np.ndarray:
        from editmp.tasks import get_task

        p = self.conditioned(cond)
        start, goal = np.asarray(cond.start_q, float), np.asarray(cond.goal_q, float)
        W0 = self._waypoints(p.weight_mean)
        W0[0] = start
        boxes = list(cond.obstacles)
        info = {"adapted": False, "k": 0, "penalty0": 0.0, "penalty": 0.0, "kl": 0.0, "nfev": 0}
        self.last_info_ = info
        if not boxes:
            return _finish(W0, start, self.name)
        from safety import TABLE

        clr = self._clearance_for(boxes + [TABLE], get_task(cond.task).tool)
        # margin per path configuration and pair (n, nb, nk). Scene boxes: the full margin, except within
        # the first and last segment, where it ramps linearly from the (fixed) start's / goal's own
        # clearance. Table (last column): no closer than the unadapted path already is, nor than margin.
        d_ends = clr(np.stack([start, goal]))  # (2, nb, nk)
        ramp = np.minimum(1.0, (T - 1) * np.stack([self._phase, 1.0 - self._phase]))[:, :, None, None]  # (2, n, 1, 1)
        m = np.minimum(self.margin, (d_ends[:, None] + (self.margin - d_ends[:, None]) * ramp).min(0))
        m[..., -1] = np.minimum(self.margin, clr(self._D @ W0)[..., -1])
        # search directions: the covariance conditioned with start and goal made exact (it does not depend
        # on the observed values), so that no direction searched moves the start or the goal
        S = self.conditioned(cond, end_std=1e-6).weight_cov
        lam, U = np.linalg.eigh(0.5 * (S + S.T))
        keep = np.argsort(lam)[::-1][: self.max_dirs]
        keep = keep[lam[keep] >= self.eig_tol * lam.max()]
        G = self._waypoints((U[:, keep] * np.sqrt(lam[keep])).T)  # (k, 8, 6): waypoints per unit z
        G[:, 0] = 0.0  # waypoint 0 is the start, exactly
        D = self._D
        Gq = np.einsum("ti,kij->tjk", D, G)  # (n, 6, k): path configurations per unit z
        c = np.sqrt(2.0 * self.rho) / self.margin  # 1/2 |f|^2 = 1/2 |z|^2 + rho sum hinge^2 / margin^2
        h = 1e-6
        info["k"] = len(keep)

        def path(z):
            return D @ (W0 + np.tensordot(z, G, axes=1))

        def obstacle(z):  # residuals f_obs (n, nb, nk), clearances d, path Q
            Q = path(z)
            d = clr(Q)
            return c * np.maximum(m - d, 0.0), d, Q

        def jac_obs(d, Q):  # Jacobian rows (a nb nk, k) of the residuals at the active configurations
            act = np.nonzero((m - d > 0.0).any((1, 2)))[0]  # FD only where some hinge is active
            if not len(act):
                return np.zeros((0, len(keep))), act
            grad = (clr(Q[act][None] + h * np.eye(6)[:, None, :]) - d[act][None]) / h  # (6, a, nb, nk)
            dr = -c * np.where((m[act] - d[act] > 0.0)[None], grad, 0.0)
            return np.einsum("jabk,ajz->abkz", dr, Gq[act]).reshape(-1, len(keep)), act

        # Levenberg-Marquardt on 1/2 |z|^2 + 1/2 |f_obs(z)|^2 (normal equations k x k)
        z = np.zeros(len(keep))
        f, d, Q = obstacle(z)
        cost = pen0 = 0.5 * float((f * f).sum())
        info["penalty0"] = pen0
        if pen0 <= 0.0 or len(keep) == 0:
            return _finish(W0, start, self.name)
        mu, nfev = 1e-3, 1
        for _ in range(self.max_iter):
            Jo, act = jac_obs(d, Q)
            fa = f[act].reshape(-1)
            g = z + Jo.T @ fa
            H = np.eye(len(z)) + Jo.T @ Jo
            improved = False
            while nfev < 4 * self.max_iter:
                z_new = z - np.linalg.solve(H + mu * np.eye(len(z)), g)
                f_new, d_new, Q_new = obstacle(z_new)
                nfev += 1
                cost_new = 0.5 * float(z_new @ z_new + (f_new * f_new).sum())
                if cost_new < cost:
                    z, f, d, Q, improved = z_new, f_new, d_new, Q_new, True
                    done = cost - cost_new < 1e-6 * cost
                    cost, mu = cost_new, max(mu / 3, 1e-9)
                    break
                mu *= 4
            if not improved or done:
                break
        kl = 0.5 * float(z @ z)
        info.update(adapted=True, kl=kl, penalty=cost - kl, nfev=nfev)
        return _finish(W0 + np.tensordot(z, G, axes=1), start, self.name)

    def _clearance_for(self, boxes, tool: str) -> BoxClearance:
        key = (tool, tuple(repr(b.to_dict()) for b in boxes))
        cache = getattr(self, "_clr_cache", None)
        if cache is None or cache[0] != key:
            self._clr_cache = (key, BoxClearance(boxes, tool))
        return self._clr_cache[1]
